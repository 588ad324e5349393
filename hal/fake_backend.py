"""A scriptable fake backend for fault tests: unit-inertia joints integrated in lockstep, with
faults injected over tick ranges.

Fault kinds (``FAULT_KINDS``), each active over ``start <= tick < stop``:

- stale data the watchdog must catch: ``stale`` (read returns the previous sample),
  ``frozen_seq`` (fresh values, the sequence number stuck), ``seq_backwards`` (the sequence
  number counts down), ``seq_alternating`` (it alternates between two old values),
  ``time_backwards`` (``t`` runs backwards), ``time_frozen`` (``t`` stands still);
- bad values: ``nan_state`` (NaN in q and dq);
- malformed samples: ``t_none``, ``t_nan``, ``short_q`` and ``short_dq`` (one joint missing),
  ``long_q`` (one joint too many), ``q_2d`` (q of shape (1, n)), ``not_a_state`` (read returns a
  dict);
- failures: ``read_error`` (read raises ``error``, default ``TimeoutError``), ``write_error``
  (write raises ``error``, default ``OSError``, before anything is applied), ``slow_write``
  (write sleeps ``delay_s``, for deadline overruns).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.backend import Backend, BackendInfo, JointState

FAULT_KINDS = ("stale", "frozen_seq", "seq_backwards", "seq_alternating", "time_backwards", "time_frozen",
               "nan_state", "t_none", "t_nan", "short_q", "short_dq", "long_q", "q_2d", "not_a_state",
               "read_error", "write_error", "slow_write")


@dataclass(frozen=True)
class Fault:
    """``kind`` active for ticks ``start <= tick < stop``; ``delay_s`` for ``slow_write``; ``error``
    the exception ``read_error`` and ``write_error`` raise (None: TimeoutError, OSError)."""

    kind: str
    start: int
    stop: int
    delay_s: float = 0.0
    error: type[BaseException] | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"kind: expected one of {FAULT_KINDS}, got {self.kind!r}")
        if not 0 <= self.start < self.stop:
            raise ValueError(f"start, stop: expected 0 <= start < stop, got {self.start}, {self.stop}")

    def active(self, tick: int) -> bool:
        """Whether the fault applies at ``tick``."""
        return self.start <= tick < self.stop


class FakeBackend(Backend):
    """``n_joints`` joints with inertia ``inertia`` (kg m^2), semi-implicit Euler at ``period``."""

    def __init__(self, n_joints: int = 7, period: float = 1e-3, inertia: float = 1.0, q0: ArrayLike | None = None,
                 faults: tuple[Fault, ...] = (), position_limit: float = np.pi) -> None:
        super().__init__(BackendInfo(
            name="fake", joint_names=tuple(f"joint{i + 1}" for i in range(n_joints)),
            position_lower=np.full(n_joints, -position_limit), position_upper=np.full(n_joints, position_limit),
            velocity_limit=np.full(n_joints, np.inf), effort_limit=np.full(n_joints, np.inf), period=period,
        ))
        self.inertia = inertia
        self.faults = faults
        self.q = np.zeros(n_joints) if q0 is None else np.asarray(q0, dtype=float).copy()
        self.dq = np.zeros(n_joints)
        self.tau = np.zeros(n_joints)
        self.tick = 0
        self.seq = 0
        self.written: list[NDArray[np.float64]] = []
        self._last_sample: JointState | None = None

    def _faults_now(self) -> set[str]:
        return {f.kind for f in self.faults if f.active(self.tick)}

    def _error(self, kind: str, default: type[BaseException]) -> BaseException | None:
        fault = next((f for f in self.faults if f.kind == kind and f.active(self.tick)), None)
        if fault is None:
            return None
        return (fault.error or default)(f"fake: {kind} at tick {self.tick}")

    def _read(self) -> JointState:
        faults = self._faults_now()
        error = self._error("read_error", TimeoutError)
        if error is not None:
            raise error
        if "stale" in faults and self._last_sample is not None:
            return self._last_sample
        q, dq = self.q.copy(), self.dq.copy()
        if "nan_state" in faults:
            q[0], dq[-1] = np.nan, np.nan
        if "frozen_seq" not in faults:
            self.seq += 1
        seq = self.seq
        if "seq_backwards" in faults:
            seq = 10 * self._seq_base() - self.seq
        elif "seq_alternating" in faults:
            seq = self._seq_base() - 1 - self.tick % 2
        t = self.tick * self.info.period
        if "time_backwards" in faults:
            t = (2 * self._start_of("time_backwards") - self.tick) * self.info.period
        elif "time_frozen" in faults:
            t = self._start_of("time_frozen") * self.info.period
        sample = JointState(t=t, q=q, dq=dq, tau_measured=self.tau.copy(), seq=seq, contact=False)
        self._last_sample = sample
        return self._malformed(sample, faults)

    def _seq_base(self) -> int:
        """The sequence number when the first active fault began (for the seq faults)."""
        return max(1, min(f.start for f in self.faults if f.active(self.tick)))

    def _start_of(self, kind: str) -> int:
        """The first tick of the active fault ``kind``."""
        return next(f.start for f in self.faults if f.kind == kind and f.active(self.tick))

    def _malformed(self, sample: JointState, faults: set[str]):
        n = self.info.n_joints
        if "t_none" in faults:
            return replace(sample, t=None)
        if "t_nan" in faults:
            return replace(sample, t=float("nan"))
        if "short_q" in faults:
            return replace(sample, q=sample.q[: n - 1])
        if "short_dq" in faults:
            return replace(sample, dq=sample.dq[: n - 1])
        if "long_q" in faults:
            return replace(sample, q=np.append(sample.q, 0.0))
        if "q_2d" in faults:
            return replace(sample, q=sample.q[None, :])
        if "not_a_state" in faults:
            return {"t": sample.t, "q": sample.q.tolist(), "dq": sample.dq.tolist()}
        return sample

    def _write(self, tau: NDArray[np.float64]) -> None:
        error = self._error("write_error", OSError)
        if error is None:
            for fault in self.faults:
                if fault.kind == "slow_write" and fault.active(self.tick):
                    time.sleep(fault.delay_s)
            self.tau = tau.copy()
            self.written.append(self.tau)
        # the period passes either way; a refused command leaves the last one applied, as a device does
        self.dq = self.dq + self.info.period * self.tau / self.inertia
        self.q = self.q + self.info.period * self.dq
        self.tick += 1
        if error is not None:
            raise error
