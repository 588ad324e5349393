"""The safety filter applied to every command on every path: ``filter(tau, state) -> tau_safe``.

Per tick, in order:

1. watchdog: no fresh state (the sequence number did not advance) for ``watchdog_ticks`` ticks,
   or NaN/inf in the state, is a fault;
2. a NaN/inf command is a fault;
3. joint positions inside the soft zone of a limit, joint speeds above their limit, or the
   tool outside the workspace box switch to the damping mode;
4. in the damping mode the command is ``hold - K_d dq`` (``hold`` the gravity torque if the
   caller gives it); a fault stays in damping for ``damping_ticks`` ticks, then commands zero
   torque; modes are latched until ``recover()``;
5. the command is brought within the per-joint torque limits by scaling its part beyond
   ``hold`` as a whole (a saturated wrench keeps its direction), then to the torque-rate limit
   against the last command sent: a change larger than one rate step on any joint is scaled
   down as a whole, so a ramping command keeps its direction (clipping each joint on its own
   lets the light wrist joints take the load first and spin up).

So the output is always finite, within the torque limits and within one rate step of the last
output, whatever the input. Every trip is a ``SafetyEvent`` (on its first tick; the counts
keep the ticks).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety.events import SafetyEvent, SafetyMode
from safety.limits import RobotLimits


class JointState(Protocol):
    """What the filter reads of a state sample (``hal.JointState`` satisfies it)."""

    t: float
    q: NDArray[np.float64]
    dq: NDArray[np.float64]
    seq: int


class SafetyFilter:
    """Enforces ``limits`` on commands; ``tool_position(q)`` (optional) feeds the workspace check."""

    def __init__(self, limits: RobotLimits, tool_position: Callable[[NDArray], NDArray] | None = None) -> None:
        self.limits = limits
        self.tool_position = tool_position
        self.events: list[SafetyEvent] = []
        self.counts: Counter[str] = Counter()
        n = limits.n_joints
        self._soft_lower = limits.position_lower + limits.position_soft_zone
        self._soft_upper = limits.position_upper - limits.position_soft_zone
        self._zero = np.zeros(n)
        self._active_trips: set[str] = set()
        self.reset(np.zeros(n))

    # -- state ----------------------------------------------------------------------------
    def reset(self, hold_torque: ArrayLike) -> None:
        """Start a run: the last command is ``hold_torque`` (what the robot holds now), mode NORMAL."""
        hold = np.nan_to_num(np.asarray(hold_torque, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
        if hold.shape != (self.limits.n_joints,):
            raise ValueError(f"hold_torque: expected shape ({self.limits.n_joints},), got {hold.shape}")
        self._last = np.clip(hold, -self.limits.torque_limit, self.limits.torque_limit)
        self.mode = SafetyMode.NORMAL
        self.fault: str | None = None
        self._fault_ticks = 0
        self._last_seq: int | None = None
        self._stale = 0
        self._tick = 0
        self._last_t = 0.0
        self._active_trips.clear()

    def recover(self) -> None:
        """Leave a latched damping or zero-torque mode (the operator's or gateway's decision)."""
        self.mode = SafetyMode.NORMAL
        self.fault = None
        self._fault_ticks = 0
        self._stale = 0
        self._active_trips.clear()

    def stop(self, source: str) -> None:
        """An external stop (an e-stop, an operator): the damping mode, then zero torque after the
        configured ticks, latched until ``recover()``. Safe to call from another thread: it takes
        effect at the next ``filter`` call."""
        self._enter(SafetyMode.DAMPING, "estop", fault=True, source=source)

    @property
    def last_command(self) -> NDArray[np.float64]:
        """The last command sent."""
        return self._last.copy()

    # -- events ---------------------------------------------------------------------------
    def _trip(self, kind: str, **values) -> None:
        self.counts[kind] += 1
        if kind not in self._active_trips:
            self._active_trips.add(kind)
            self.events.append(SafetyEvent(self._last_t, self._tick, kind, values))

    def _clear(self, kind: str) -> None:
        self._active_trips.discard(kind)

    def _enter(self, mode: SafetyMode, kind: str, fault: bool, **values) -> None:
        self._trip(kind, **values)
        if fault and self.fault is None:
            self.fault = kind
            self._fault_ticks = 0
        if self.mode is SafetyMode.NORMAL:
            self.mode = mode
            self.events.append(SafetyEvent(self._last_t, self._tick, f"mode_{mode.value}", {"cause": kind}))

    # -- the filter -----------------------------------------------------------------------
    def _check_state(self, state: JointState | None) -> tuple[NDArray, NDArray] | None:
        lim = self.limits
        fresh = state is not None and state.seq != self._last_seq
        self._stale = 0 if fresh else self._stale + 1
        if state is not None:
            self._last_seq = state.seq
            self._last_t = float(state.t)
        if self._stale >= lim.watchdog_ticks:
            self._enter(SafetyMode.DAMPING, "stale_state", fault=True, stale_ticks=self._stale)
        if state is None:
            return None
        q, dq = np.asarray(state.q, dtype=float), np.asarray(state.dq, dtype=float)
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            self._enter(SafetyMode.DAMPING, "nonfinite_state", fault=True, q=q.tolist(), dq=dq.tolist())
            return np.nan_to_num(q), np.nan_to_num(dq, nan=0.0, posinf=0.0, neginf=0.0)
        outside = (q < self._soft_lower) | (q > self._soft_upper)
        if outside.any():
            self._enter(SafetyMode.DAMPING, "position_limit", fault=False, joints=np.flatnonzero(outside).tolist(),
                        q=q[outside].tolist())
        fast = np.abs(dq) > lim.velocity_limit
        if fast.any():
            self._enter(SafetyMode.DAMPING, "velocity_limit", fault=False, joints=np.flatnonzero(fast).tolist(),
                        dq=dq[fast].tolist())
        if self.tool_position is not None and lim.workspace_lower is not None:
            p = np.asarray(self.tool_position(q), dtype=float)
            if (p < lim.workspace_lower).any() or (p > lim.workspace_upper).any():
                self._enter(SafetyMode.DAMPING, "workspace", fault=False, position=p.tolist())
        return q, dq

    def _saturate(self, target: NDArray, hold: NDArray) -> NDArray:
        """``target`` within the torque limits: the part beyond ``hold`` is scaled as a whole
        (keeping the commanded wrench's direction), then each joint is clipped as a backstop."""
        limit = self.limits.torque_limit
        if (np.abs(target) <= limit).all():
            return target
        hold = np.clip(hold, -limit, limit)
        extra = target - hold
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(extra > 0, (limit - hold) / extra, np.where(extra < 0, (-limit - hold) / extra, np.inf))
        scale = float(np.clip(np.min(room), 0.0, 1.0))
        return np.clip(hold + scale * extra, -limit, limit)

    def filter(self, tau: ArrayLike, state: JointState | None, hold: ArrayLike | None = None) -> NDArray[np.float64]:
        """The safe command for controller output ``tau`` at ``state`` (None: no fresh state this tick)."""
        lim = self.limits
        self._tick += 1
        checked = self._check_state(state)
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (lim.n_joints,):
            self._enter(SafetyMode.DAMPING, "bad_command_shape", fault=True, shape=list(tau.shape))
            tau = np.zeros(lim.n_joints)
        elif not np.isfinite(tau).all():
            self._enter(SafetyMode.DAMPING, "nonfinite_command", fault=True, tau=tau.tolist())
        hold_arr = self._zero if hold is None else np.asarray(hold, dtype=float)
        if not np.isfinite(hold_arr).all():
            hold_arr = np.nan_to_num(hold_arr, nan=0.0, posinf=0.0, neginf=0.0)

        if self.fault is not None:
            self._fault_ticks += 1
            if self._fault_ticks > lim.damping_ticks and self.mode is not SafetyMode.ZERO_TORQUE:
                self.mode = SafetyMode.ZERO_TORQUE
                self.events.append(SafetyEvent(self._last_t, self._tick, "mode_zero_torque", {"cause": self.fault}))
        if self.mode is SafetyMode.DAMPING:
            dq = checked[1] if checked is not None else np.zeros(lim.n_joints)
            with np.errstate(over="ignore", invalid="ignore"):  # absurd speeds saturate at the clip below
                target = np.nan_to_num(hold_arr - lim.damping_mode_gain * dq)
        elif self.mode is SafetyMode.ZERO_TORQUE:
            target = np.zeros(lim.n_joints)
        else:
            target = tau

        clipped = self._saturate(target, hold_arr)
        if clipped is not target:
            over = np.flatnonzero(clipped != target)
            self._trip("torque_limit", joints=over.tolist(), tau=target[over].tolist())
        else:
            self._clear("torque_limit")
        step = lim.max_torque_step
        delta = clipped - self._last
        largest = float(np.abs(delta).max())
        if largest > step:
            # scale the whole change, so the command keeps its direction while it ramps
            limited = self._last + delta * (step / largest)
            self._trip("torque_rate", max_delta=largest)
        else:
            limited = clipped
            self._clear("torque_rate")
        self._last = limited
        return limited.copy()
