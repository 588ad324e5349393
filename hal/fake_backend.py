"""A scriptable fake backend for fault tests: unit-inertia joints integrated in lockstep, with
faults injected over tick ranges.

Fault kinds: ``stale`` (read returns the previous sample), ``frozen_seq`` (fresh values, the
sequence number stuck), ``nan_state`` (NaN in q and dq), ``read_error`` (read raises
``TimeoutError``) and ``slow_write`` (write sleeps ``delay_s``, for deadline overruns).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.backend import Backend, BackendInfo, JointState

FAULT_KINDS = ("stale", "frozen_seq", "nan_state", "read_error", "slow_write")


@dataclass(frozen=True)
class Fault:
    """``kind`` active for ticks ``start <= tick < stop``; ``delay_s`` for ``slow_write``."""

    kind: str
    start: int
    stop: int
    delay_s: float = 0.0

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

    def _read(self) -> JointState:
        faults = self._faults_now()
        if "read_error" in faults:
            raise TimeoutError(f"fake: no state at tick {self.tick}")
        if "stale" in faults and self._last_sample is not None:
            return self._last_sample
        q, dq = self.q.copy(), self.dq.copy()
        if "nan_state" in faults:
            q[0], dq[-1] = np.nan, np.nan
        if "frozen_seq" not in faults:
            self.seq += 1
        sample = JointState(t=self.tick * self.info.period, q=q, dq=dq, tau_measured=self.tau.copy(), seq=self.seq,
                            contact=False)
        self._last_sample = sample
        return sample

    def _write(self, tau: NDArray[np.float64]) -> None:
        for fault in self.faults:
            if fault.kind == "slow_write" and fault.active(self.tick):
                time.sleep(fault.delay_s)
        self.tau = tau.copy()
        self.written.append(self.tau)
        self.dq = self.dq + self.info.period * tau / self.inertia
        self.q = self.q + self.info.period * self.dq
        self.tick += 1
