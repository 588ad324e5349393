"""The safety filter applied to every command on every path: ``filter(tau, state) -> tau_safe``.

Per tick, in order:

1. input check: ``tau``, ``state`` and ``hold`` of the wrong type or shape (anything but real
   numbers in arrays of ``(n_joints,)``; a state whose ``t`` is not a finite number or whose
   ``seq`` is not an integer) is a fault naming the field (``bad_command``, ``bad_state``,
   ``bad_hold``), never an exception and never broadcast;
2. watchdog: a state is fresh only if its ``seq`` is above every ``seq`` seen since ``reset`` and
   its ``t`` later than every ``t`` seen (a sequence number that runs backwards or alternates,
   time that stands still or runs backwards are stale); no fresh state for ``watchdog_ticks``
   ticks is a fault, as is NaN/inf in the state;
3. a NaN/inf command is a fault;
4. joint positions inside the soft zone of a limit, joint speeds above their limit, or the
   tool outside the workspace box switch to the damping mode;
5. in the damping mode the command is ``hold - K_d dq`` (``hold`` the gravity torque if the
   caller gives it); a fault stays in damping for ``damping_ticks`` ticks, then commands zero
   torque; modes are latched until ``recover()``;
6. the command is brought within the per-joint torque limits by scaling its part beyond
   ``hold`` as a whole (a saturated wrench keeps its direction), then to the torque-rate limit
   against the last command sent: a change larger than one rate step on any joint is scaled
   down as a whole, so a ramping command keeps its direction (clipping each joint on its own
   lets the light wrist joints take the load first and spin up).

A robot that adds a torque of its own to every command (``robot_torque(q)``: a Panda under
franka_ros2 adds its gravity torque ``g(q)``, libfranka's ``tau_c = tau_d + g``) is filtered on the
joint torque it will exert, the command plus ``robot_torque(q)``: the torque limit and the
torque-rate limit (against the last command plus the robot's torque then) bound that sum, and
``hold`` is the command's part (zero for such a robot), so the filter takes the same decisions,
in the same physical terms, as for a robot that adds nothing and is commanded the sum. Only the
zero-torque mode stays on the command: it commands zero, and the robot holds itself up. (The
command's own change then differs from the sum's by the change of ``robot_torque`` in one tick;
libfranka checks the rate of ``tau_d``, and franka_hardware rate-limits it again against the
robot's echo, ``docs/deploy.md``.)

Steps 1-5 turn whatever came in into well-formed float arrays and a mode; the per-tick
arithmetic (the limit checks of steps 2 and 4, the mode's target and step 6) runs in the
compiled kernels of ``safety.filter_kernel``, whose numpy reference (``bound_command``) the
tests hold them to; Python is left with the events. So the output is always finite, of
shape ``(n_joints,)``, within the torque limits and within one rate step of the last output,
whatever the input, and ``filter`` never raises. Every trip is a ``SafetyEvent`` (on its first
tick; the counts keep the ticks). Call ``reset`` at the start of every run: the watchdog's
memory of ``seq`` and ``t`` starts again there.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety import filter_kernel as fk
from safety.events import SafetyEvent, SafetyMode
from safety.limits import RobotLimits

_NUMERIC_KINDS = "fiu"  # float, signed and unsigned integer dtypes; bool, str, object are not numbers


class JointState(Protocol):
    """What the filter reads of a state sample (``hal.JointState`` satisfies it)."""

    t: float
    q: NDArray[np.float64]
    dq: NDArray[np.float64]
    seq: int


def shorten(text: str, limit: int = 160) -> str:
    """``text`` cut to ``limit`` characters (ending in ``...`` when cut)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def cut(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for error messages and events."""
    try:
        text = repr(value)
    except Exception:  # a hostile __repr__ must not turn a refusal into a crash
        text = f"<{type(value).__name__}>"
    return shorten(text, limit)


def describe(err: BaseException, limit: int = 160) -> str:
    """``"ExceptionType: message"``, cut to ``limit`` characters."""
    try:
        message = str(err)
    except Exception:
        message = ""
    return shorten(f"{type(err).__name__}: {message}", limit)


def _vector(value: Any, n: int) -> tuple[NDArray[np.float64] | None, str]:
    """``value`` as a float array of shape ``(n,)``, or ``(None, what was wrong)``; never broadcasts."""
    if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.shape == (n,):
        return value, ""
    try:
        arr = np.asarray(value)
    except Exception as err:  # ragged sequences, objects numpy refuses
        return None, f"expected {n} numbers, got {cut(value)} ({type(err).__name__})"
    if arr.dtype.kind not in _NUMERIC_KINDS:
        return None, f"expected {n} numbers, got dtype {arr.dtype} ({cut(value)})"
    if arr.shape != (n,):
        return None, f"expected shape ({n},), got {arr.shape}"
    return arr.astype(float), ""


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


_MODE_CODES = {SafetyMode.NORMAL: fk.NORMAL, SafetyMode.DAMPING: fk.DAMPING, SafetyMode.ZERO_TORQUE: fk.ZERO_TORQUE}


class SafetyFilter:
    """Enforces ``limits`` on commands; ``tool_position(q)`` (optional) feeds the workspace check;
    ``robot_torque(q)`` (optional) is the torque the robot adds to every command itself (module
    docstring: the torque limits bound the command plus it)."""

    def __init__(self, limits: RobotLimits, tool_position: Callable[[NDArray], NDArray] | None = None,
                 robot_torque: Callable[[NDArray], NDArray] | None = None) -> None:
        self.limits = limits
        self.tool_position = tool_position
        self.robot_torque = robot_torque
        self.events: list[SafetyEvent] = []
        self.counts: Counter[str] = Counter()
        n = self._n = limits.n_joints
        self._soft_lower = limits.position_lower + limits.position_soft_zone
        self._soft_upper = limits.position_upper - limits.position_soft_zone
        self._zero = np.zeros(n)
        self._target, self._clipped = np.empty(n), np.empty(n)  # the kernel's per-tick buffers
        self._offset = np.zeros(n)  # robot_torque at the last usable state
        self._sent_offset: NDArray[np.float64] | None = None  # robot_torque with the last command sent
        self._active_trips: set[str] = set()
        self._parsed_for: Any = None
        self._parsed: tuple[str | None, NDArray | None, NDArray | None] = (None, None, None)
        self.reset(np.zeros(n))

    @property
    def shutdown_ticks(self) -> int:
        """Ticks from a fault to a zero command at most: the damping ticks, the switch, then the
        rate-limited ramp from the largest torque to zero."""
        lim = self.limits
        return lim.damping_ticks + 1 + int(math.ceil(float(lim.torque_limit.max()) / lim.max_torque_step)) + 1

    # -- state ----------------------------------------------------------------------------
    def reset(self, hold_torque: ArrayLike) -> None:
        """Start a run: the last command is ``hold_torque`` (what the robot holds now), mode
        NORMAL, the watchdog's memory cleared. A ``hold_torque`` of the wrong shape or type makes
        the last command zero and is a ``bad_hold`` fault, as is one with NaN or inf."""
        n = self.limits.n_joints
        hold, problem = _vector(hold_torque, n)
        if hold is not None and not np.isfinite(hold).all():
            hold, problem = None, "non-finite values"
        self._last = self._zero.copy() if hold is None else np.clip(hold, -self.limits.torque_limit,
                                                                     self.limits.torque_limit)
        self._sent_offset = None  # the robot's torque now: taken from the first state of the run
        self.mode = SafetyMode.NORMAL
        self.fault: str | None = None
        self._fault_ticks = 0
        self._last_seq: int | None = None
        self._last_stamp: float | None = None
        self._stale = 0
        self._tick = 0
        self._last_t = 0.0
        self._active_trips.clear()
        if hold is None:
            self._enter(SafetyMode.DAMPING, "bad_hold", fault=True, field="hold_torque", problem=problem)

    def recover(self) -> None:
        """Leave a latched damping or zero-torque mode (the operator's or gateway's decision)."""
        self.mode = SafetyMode.NORMAL
        self.fault = None
        self._fault_ticks = 0
        self._stale = 0
        self._active_trips.clear()

    def trip(self, cause: str, **values) -> None:
        """Enter the damping mode from the next command on, as a fault (zero torque after
        ``damping_ticks``): an e-stop, the gateway's decision or a loop fault (a backend, controller
        or callback failed); ``values`` go in the event; latched until ``recover()``."""
        self._enter(SafetyMode.DAMPING, cause, fault=True, **values)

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

    # -- input checks ---------------------------------------------------------------------
    def state_problem(self, state: Any) -> str | None:
        """What makes ``state`` not a well-formed sample of this robot (None if it is one): it
        must have ``t`` (a finite real number), ``q`` and ``dq`` (real arrays of shape
        ``(n_joints,)``) and ``seq`` (an integer). Values may be NaN: that is the watchdog's
        ``nonfinite_state``, not a malformed sample."""
        return self._parse_state(state)[0]

    def _parse_state(self, state: Any) -> tuple[str | None, NDArray | None, NDArray | None]:
        if state is self._parsed_for:  # the loop checked this very sample a moment ago
            return self._parsed
        parsed = self._parse_new_state(state)
        self._parsed_for, self._parsed = state, parsed
        return parsed

    def _parse_new_state(self, state: Any) -> tuple[str | None, NDArray | None, NDArray | None]:
        n = self._n
        try:
            t, q, dq, seq = state.t, state.q, state.dq, state.seq
        except Exception:
            return f"state: expected a joint state (t, q, dq, seq), got {type(state).__name__}", None, None
        if not _is_real(t) or not math.isfinite(t):
            return f"state.t: expected a finite number of seconds, got {cut(t)}", None, None
        if not isinstance(seq, (int, np.integer)) or isinstance(seq, (bool, np.bool_)):
            return f"state.seq: expected an integer, got {cut(seq)}", None, None
        q_arr, problem = _vector(q, n)
        if q_arr is None:
            return f"state.q: {problem}", None, None
        dq_arr, problem = _vector(dq, n)
        if dq_arr is None:
            return f"state.dq: {problem}", None, None
        return None, q_arr, dq_arr

    def _check_state(self, state: Any) -> tuple[NDArray, NDArray] | None:
        """Validation, watchdog and limit checks of step 1, 2 and 4; the state's (q, dq) if usable."""
        lim = self.limits
        parsed = None
        fresh = False
        if state is not None:
            problem, q, dq = self._parse_state(state)
            if problem is not None:
                self._enter(SafetyMode.DAMPING, "bad_state", fault=True, problem=problem)
            else:
                seq, t = int(state.seq), float(state.t)
                fresh = (self._last_seq is None or seq > self._last_seq) and (self._last_stamp is None or t > self._last_stamp)
                if fresh:
                    self._last_seq, self._last_stamp = seq, t
                    self._last_t = t
                parsed = (q, dq)
        self._stale = 0 if fresh else self._stale + 1
        if self._stale >= lim.watchdog_ticks:
            self._enter(SafetyMode.DAMPING, "stale_state", fault=True, stale_ticks=self._stale,
                        last_seq=self._last_seq, last_t=self._last_stamp)
        if parsed is None:
            return None
        q, dq = parsed
        flags = fk.check_state(q, dq, self._soft_lower, self._soft_upper, lim.velocity_limit)
        if flags & fk.STATE_NONFINITE:
            self._enter(SafetyMode.DAMPING, "nonfinite_state", fault=True, q=q.tolist(), dq=dq.tolist())
            return np.nan_to_num(q), np.nan_to_num(dq, nan=0.0, posinf=0.0, neginf=0.0)
        if flags & fk.STATE_POSITION:
            outside = (q < self._soft_lower) | (q > self._soft_upper)
            self._enter(SafetyMode.DAMPING, "position_limit", fault=False, joints=np.flatnonzero(outside).tolist(),
                        q=q[outside].tolist())
        if flags & fk.STATE_VELOCITY:
            fast = np.abs(dq) > lim.velocity_limit
            self._enter(SafetyMode.DAMPING, "velocity_limit", fault=False, joints=np.flatnonzero(fast).tolist(),
                        dq=dq[fast].tolist())
        if self.tool_position is not None and lim.workspace_lower is not None:
            self._check_workspace(q)
        return q, dq

    def _check_workspace(self, q: NDArray) -> None:
        lim = self.limits
        try:
            p, problem = _vector(self.tool_position(q), 3)
        except Exception as err:  # the model's forward kinematics failed: no position, no motion
            p, problem = None, describe(err)
        if p is None or not np.isfinite(p).all():
            self._enter(SafetyMode.DAMPING, "tool_position_failed", fault=True,
                        problem=problem or f"non-finite position {cut(p.tolist())}")
        elif (p < lim.workspace_lower).any() or (p > lim.workspace_upper).any():
            self._enter(SafetyMode.DAMPING, "workspace", fault=False, position=p.tolist())

    def _check_command(self, tau: Any) -> NDArray[np.float64]:
        n = self._n
        arr, problem = _vector(tau, n)
        if arr is None:
            self._enter(SafetyMode.DAMPING, "bad_command", fault=True, problem=f"tau: {problem}")
            return self._zero
        if not fk.all_finite(arr):
            self._enter(SafetyMode.DAMPING, "nonfinite_command", fault=True, tau=arr.tolist())
        return arr

    def _check_hold(self, hold: Any) -> NDArray[np.float64]:
        if hold is None:
            return self._zero
        arr, problem = _vector(hold, self._n)
        if arr is None:
            self._enter(SafetyMode.DAMPING, "bad_hold", fault=True, field="hold", problem=problem)
            return self._zero
        if not fk.all_finite(arr):
            self._enter(SafetyMode.DAMPING, "bad_hold", fault=True, field="hold", problem="non-finite values")
            return self._zero
        return arr

    def _robot_offset(self, checked: tuple[NDArray, NDArray] | None) -> NDArray[np.float64]:
        """``robot_torque`` at the state's ``q`` (at the last usable state's when this tick has none);
        one that raises or is not ``n`` finite numbers is a ``bad_robot_torque`` fault, the last kept."""
        if checked is None:
            return self._offset
        try:
            arr, problem = _vector(self.robot_torque(checked[0]), self._n)
        except Exception as err:
            arr, problem = None, describe(err)
        if arr is not None and not fk.all_finite(arr):
            arr, problem = None, "non-finite values"
        if arr is None:
            self._enter(SafetyMode.DAMPING, "bad_robot_torque", fault=True, problem=problem)
            return self._offset
        self._offset = arr
        return arr

    # -- the filter -----------------------------------------------------------------------
    def filter(self, tau: ArrayLike, state: JointState | None, hold: ArrayLike | None = None) -> NDArray[np.float64]:
        """The safe command for controller output ``tau`` at ``state`` (None: no fresh state this
        tick), ``hold`` the torque that holds the robot (the damping mode's centre); never raises."""
        lim = self.limits
        self._tick += 1
        checked = self._check_state(state)
        tau_arr = self._check_command(tau)
        hold_arr = self._check_hold(hold)

        if self.fault is not None:
            self._fault_ticks += 1
            if self._fault_ticks > lim.damping_ticks and self.mode is not SafetyMode.ZERO_TORQUE:
                self.mode = SafetyMode.ZERO_TORQUE
                self.events.append(SafetyEvent(self._last_t, self._tick, "mode_zero_torque", {"cause": self.fault}))
        dq = checked[1] if checked is not None else self._zero
        out = np.empty(self._n)
        off = sent = self._zero  # the robot's own torque now and with the last command (module docstring)
        if self.robot_torque is not None:
            off = self._robot_offset(checked)
            sent = off if self._sent_offset is None else self._sent_offset
            self._sent_offset = off
        flags, largest = fk.command(_MODE_CODES[self.mode], tau_arr, hold_arr, dq, lim.damping_mode_gain,
                                    lim.torque_limit, off, sent, self._last, lim.max_torque_step, self._target,
                                    self._clipped, out)
        if flags & fk.CMD_TORQUE_LIMIT:
            over = np.flatnonzero(self._clipped != self._target)
            self._trip("torque_limit", joints=over.tolist(), tau=self._target[over].tolist())
        else:
            self._clear("torque_limit")
        if flags & fk.CMD_TORQUE_RATE:
            self._trip("torque_rate", max_delta=largest)
        else:
            self._clear("torque_rate")
        self._last = out
        return out.copy()
