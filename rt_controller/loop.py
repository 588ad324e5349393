"""The 1 kHz control loop: one tick is read, control law, safety, write (DESIGN "one tick").

The loop owns the clock and is handed its backend, controller and safety filter; it does not
construct them. Two clocks:

- ``SimulatedClock``: lockstep, no waiting (each write steps the physics); every test uses it.
- ``RealtimeClock``: absolute deadlines on CLOCK_MONOTONIC, missed periods skipped and counted
  as overruns, optional SCHED_FIFO and mlockall.

Garbage collection is frozen for the run. Per tick the loop records the time spent waiting for
the deadline, reading, computing (law and safety) and writing; ``LoopStats`` gives percentiles,
answering where the millisecond went. A new parameter set is handed over with
``request_params``; it is validated by ``safety`` at the next tick boundary, and a rejected set
leaves the running one untouched (the reason is an event).
"""

from __future__ import annotations

import ctypes
import gc
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hal.backend import Backend, JointState
from rt_controller.controllers import Controller
from rt_controller.params import ImogicParams
from safety import ParamsRejected, SafetyEvent, SafetyFilter, StabilityMonitor, validate_params

_MCL_CURRENT, _MCL_FUTURE = 1, 2


class SimulatedClock:
    """Lockstep: the backend's write advances time; the loop never waits."""

    realtime = False

    def start(self, period_s: float) -> None:
        """Begin a run with ``period_s``."""

    def wait_next(self) -> tuple[int, int]:
        """Wait for the next tick: ``(ns waited, periods overrun)``."""
        return 0, 0


class RealtimeClock:
    """Absolute deadlines every period on CLOCK_MONOTONIC; a tick that finds its deadline more
    than one period past skips the missed periods and counts them as overruns. The wait sleeps
    until ``spin_us`` before the deadline and spins the rest, so the tick does not start cold."""

    realtime = True

    def __init__(self, sched_fifo: bool = False, priority: int = 80, lock_memory: bool = False,
                 spin_us: float = 150.0) -> None:
        self.spin_ns = int(spin_us * 1e3)
        self.sched_fifo = sched_fifo
        self.priority = priority
        self.lock_memory = lock_memory
        self.notes: list[str] = []
        self._period = 0
        self._deadline = 0

    def start(self, period_s: float) -> None:
        self._period = int(round(period_s * 1e9))
        if self.sched_fifo:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            except (PermissionError, OSError) as err:
                self.notes.append(f"SCHED_FIFO not set: {err}")
        if self.lock_memory:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                self.notes.append(f"mlockall failed: errno {ctypes.get_errno()}")
        self._deadline = time.clock_gettime_ns(time.CLOCK_MONOTONIC) + self._period

    def wait_next(self) -> tuple[int, int]:
        now = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        overruns = 0
        if now > self._deadline + self._period:
            overruns = (now - self._deadline) // self._period
            self._deadline += overruns * self._period
        remaining = self._deadline - now
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) / 1e9)
        clock = time.clock_gettime_ns
        while clock(time.CLOCK_MONOTONIC) < self._deadline:
            pass
        waited = max(0, clock(time.CLOCK_MONOTONIC) - now)
        self._deadline += self._period
        return waited, int(overruns)


@dataclass(frozen=True)
class TickRecord:
    """What one tick did, for callbacks: the state read, the law's and the safe torque."""

    tick: int
    state: JointState
    tau_law: NDArray[np.float64]
    tau: NDArray[np.float64]


def _percentiles(ns: NDArray) -> dict[str, float]:
    if ns.size == 0:
        return {}
    p50, p90, p99, p100 = np.percentile(ns / 1e3, [50, 90, 99, 100])
    return {"median": float(p50), "p90": float(p90), "p99": float(p99), "max": float(p100)}


@dataclass(frozen=True)
class LoopStats:
    """A run: ticks, why it stopped, per-phase percentiles (us), deadline overruns, safety and
    stability events, parameter sets applied and rejected, clock notes and the backend's own
    statistics (``Backend.statistics``: e.g. the Zenoh backend's state-to-command latency)."""

    ticks: int
    stopped_by: str
    wait_us: dict[str, float]
    read_us: dict[str, float]
    compute_us: dict[str, float]
    write_us: dict[str, float]
    overruns: int
    events: list[SafetyEvent] = field(default_factory=list)
    safety_counts: dict[str, int] = field(default_factory=dict)
    params_applied: int = 0
    params_rejected: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    backend: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {
            "ticks": self.ticks, "stopped_by": self.stopped_by, "wait_us": self.wait_us, "read_us": self.read_us,
            "compute_us": self.compute_us, "write_us": self.write_us, "overruns": self.overruns,
            "events": [e.to_dict() for e in self.events], "safety_counts": self.safety_counts,
            "params_applied": self.params_applied, "params_rejected": self.params_rejected, "notes": self.notes,
            "backend": self.backend,
        }


class ControlLoop:
    """Runs ``controller`` on ``backend`` through ``safety`` on ``clock``.

    ``monitor`` (optional) checks the controller's Lyapunov function every ``monitor_every``
    ticks while the robot is in free space and the filter passed the law's command unchanged.
    """

    def __init__(self, backend: Backend, controller: Controller, safety: SafetyFilter,
                 clock: SimulatedClock | RealtimeClock | None = None, monitor: StabilityMonitor | None = None,
                 monitor_every: int = 10) -> None:
        self.backend = backend
        self.controller = controller
        self.safety = safety
        self.clock = clock or SimulatedClock()
        self.monitor = monitor
        self.monitor_every = monitor_every
        self._requested: ImogicParams | None = None
        self.rejections: list[str] = []
        self.events: list[SafetyEvent] = []
        self.applied = 0
        self._tick_t = 0.0
        self._tick = 0

    def request_params(self, theta: ImogicParams) -> None:
        """Run ``theta`` from the next tick if it passes validation (thread-safe hand-over)."""
        self._requested = theta

    def _apply_requested(self) -> None:
        theta, self._requested = self._requested, None
        try:
            validate_params(theta, self.safety.limits, self.controller.dim)
        except ParamsRejected as err:
            reason = str(err)
            self.rejections.append(reason)
            self.events.append(SafetyEvent(self._tick_t, self._tick, "params_rejected", {"reason": reason}))
            return
        self.controller.set_params(theta)
        self.applied += 1
        if self.monitor is not None:
            self.monitor.reset()

    def run(self, max_ticks: int, until: Callable[[], bool] | None = None,
            on_tick: Callable[[TickRecord], None] | None = None,
            on_command: Callable[[NDArray, NDArray], None] | None = None,
            on_state: Callable[[JointState], bool] | None = None) -> LoopStats:
        """Tick until ``until()`` (asked before each read) or ``on_state(state)`` (asked after each
        read; true stops before anything is commanded for that state) is true, or ``max_ticks``
        ticks have run. ``on_command(tau_law, tau_safe)`` runs before each write, ``on_tick`` after it."""
        if max_ticks < 1:
            raise ValueError(f"max_ticks: expected a positive integer, got {max_ticks}")
        phases = np.zeros((4, max_ticks), dtype=np.int64)  # wait, read, compute, write
        clock_ns = time.perf_counter_ns
        backend, controller, safety, monitor = self.backend, self.controller, self.safety, self.monitor
        overruns = 0
        tick = 0
        stopped_by = "max_ticks"
        gc_was_enabled = gc.isenabled()
        if self.clock.realtime:
            gc.collect()
        gc.freeze()
        gc.disable()
        self.clock.start(backend.info.period)
        try:
            while tick < max_ticks:
                if until is not None and until():
                    stopped_by = "until"
                    break
                waited, missed = self.clock.wait_next()
                overruns += missed
                if self._requested is not None:
                    self._apply_requested()
                t0 = clock_ns()
                try:
                    state: JointState | None = backend.read()
                except (OSError, RuntimeError, TimeoutError):
                    state = None
                t1 = clock_ns()
                if on_state is not None and state is not None and on_state(state):
                    stopped_by = "on_state"
                    break
                if state is not None:
                    self._tick_t = state.t
                    try:
                        tau_law = controller.torque(state)
                    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
                        tau_law = np.full(safety.limits.n_joints, np.nan)
                else:
                    tau_law = safety.last_command
                tau = safety.filter(tau_law, state, hold=controller.hold_torque())
                t2 = clock_ns()
                if on_command is not None:
                    on_command(tau_law, tau)
                backend.write(tau)
                t3 = clock_ns()
                phases[:, tick] = (waited, t1 - t0, t2 - t1, t3 - t2)
                if monitor is not None and state is not None and tick % self.monitor_every == 0:
                    checkable = state.contact is False and np.array_equal(tau, tau_law)
                    monitor.update(state.t, tick, controller.lyapunov(state), checkable)
                if on_tick is not None and state is not None:
                    on_tick(TickRecord(tick, state, tau_law, tau))
                tick += 1
                self._tick = tick
        finally:
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()
        events = sorted(self.events + safety.events + (monitor.events if monitor else []), key=lambda e: e.tick)
        return LoopStats(
            ticks=tick, stopped_by=stopped_by, wait_us=_percentiles(phases[0, :tick]),
            read_us=_percentiles(phases[1, :tick]), compute_us=_percentiles(phases[2, :tick]),
            write_us=_percentiles(phases[3, :tick]), overruns=overruns, events=events,
            safety_counts=dict(safety.counts), params_applied=self.applied, params_rejected=list(self.rejections),
            notes=list(getattr(self.clock, "notes", [])), backend=backend.statistics(),
        )
