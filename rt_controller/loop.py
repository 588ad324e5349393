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

The fault contract of ``ControlLoop.run``: any exception from the backend's ``read`` or
``write``, from the controller, the stability monitor or a callback (``until``, ``on_command``,
``on_tick``, ``on_state``), and any state that is not a well-formed ``JointState`` of the robot's joint count
(``SafetyFilter.state_problem``), is a fault. The loop then hands the fault to the safety filter
(damping now, zero torque after ``damping_ticks``) and keeps ticking that sequence on the clock
through ``write`` while the backend accepts writes, until the command written is zero or
``SafetyFilter.shutdown_ticks`` ticks have passed; it moves the backend to ``ERROR`` with the
reason, stops, and returns ``LoopStats`` with ``stopped_by="fault"``, the fault in ``fault`` and
as an event. It never raises for such a fault, so it never leaves a non-zero command in place by
raising; a ``KeyboardInterrupt`` or ``SystemExit`` gets the same safe sequence and is raised
again after it. Data the backend signals as stale (a ``seq`` that does not strictly increase,
time that does not advance) is the safety filter's watchdog's: damping after
``watchdog_ticks``, then zero torque, while the loop runs on.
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
from safety import ParamsRejected, SafetyEvent, SafetyFilter, SafetyMode, StabilityMonitor, validate_params
from safety.filter import describe

_MCL_CURRENT, _MCL_FUTURE = 1, 2

# The event kind of a loop fault, by the stage of the tick where it happened.
FAULT_KINDS = {"read": "backend_read_error", "write": "backend_write_error", "state": "bad_state",
               "controller": "controller_error", "params": "callback_error", "until": "callback_error",
               "on_command": "callback_error", "monitor": "callback_error", "on_tick": "callback_error",
               "on_state": "callback_error",
               "interrupt": "interrupted"}


class _MalformedState(Exception):
    """A backend returned something that is not a well-formed joint state."""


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
    stability events, parameter sets applied and rejected, and clock notes."""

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
    fault: dict | None = None
    backend: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {
            "ticks": self.ticks, "stopped_by": self.stopped_by, "wait_us": self.wait_us, "read_us": self.read_us,
            "compute_us": self.compute_us, "write_us": self.write_us, "overruns": self.overruns,
            "events": [e.to_dict() for e in self.events], "safety_counts": self.safety_counts,
            "params_applied": self.params_applied, "params_rejected": self.params_rejected, "notes": self.notes,
            "fault": self.fault, "backend": self.backend,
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
        ticks have run. ``on_command(tau_law, tau_safe)`` runs before each write, ``on_tick`` after
        it. A fault ends the run as the module docstring's contract says (at most
        ``safety.shutdown_ticks`` more ticks)."""
        if max_ticks < 1:
            raise ValueError(f"max_ticks: expected a positive integer, got {max_ticks}")
        phases = np.zeros((4, max_ticks), dtype=np.int64)  # wait, read, compute, write
        clock_ns = time.perf_counter_ns
        backend, controller, safety, monitor = self.backend, self.controller, self.safety, self.monitor
        overruns = 0
        tick = 0
        stopped_by = "max_ticks"
        failure: tuple[str, BaseException] | None = None
        gc_was_enabled = gc.isenabled()
        if self.clock.realtime:
            gc.collect()
        gc.freeze()
        gc.disable()
        try:
            self.clock.start(backend.info.period)
            while tick < max_ticks:
                stage = "until"
                try:
                    if until is not None and until():
                        stopped_by = "until"
                        break
                    waited, missed = self.clock.wait_next()
                    overruns += missed
                    if self._requested is not None:
                        stage = "params"
                        self._apply_requested()
                    stage = "read"
                    t0 = clock_ns()
                    state = backend.read()
                    t1 = clock_ns()
                    stage = "state"
                    problem = safety.state_problem(state)
                    if problem is not None:
                        raise _MalformedState(problem)
                    stage = "on_state"
                    if on_state is not None and on_state(state):
                        stopped_by = "on_state"
                        break
                    self._tick_t = state.t
                    stage = "controller"
                    tau_law = controller.torque(state)
                    hold = controller.hold_torque()
                    tau = safety.filter(tau_law, state, hold=hold)
                    t2 = clock_ns()
                    stage = "on_command"
                    if on_command is not None:
                        on_command(tau_law, tau)
                    stage = "write"
                    backend.write(tau)
                    t3 = clock_ns()
                    phases[:, tick] = (waited, t1 - t0, t2 - t1, t3 - t2)
                    done = tick
                    tick += 1
                    self._tick = tick
                    stage = "monitor"
                    if monitor is not None and done % self.monitor_every == 0:
                        checkable = state.contact is False and np.array_equal(tau, tau_law)
                        monitor.update(state.t, done, controller.lyapunov(state), checkable)
                    stage = "on_tick"
                    if on_tick is not None:
                        on_tick(TickRecord(done, state, tau_law, tau))
                except Exception as err:
                    failure = (stage, err)
                    break
        except BaseException as err:  # KeyboardInterrupt, SystemExit: the safe sequence, then raised again
            failure = ("interrupt", err)
        finally:
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()
        fault = None
        notes = list(getattr(self.clock, "notes", []))
        measured = tick
        if failure is not None:
            stopped_by = "fault"
            fault, extra = self._shut_down(*failure, notes)
            tick += extra
        events = sorted(self.events + safety.events + (monitor.events if monitor else []), key=lambda e: e.tick)
        stats = LoopStats(
            ticks=tick, stopped_by=stopped_by, wait_us=_percentiles(phases[0, :measured]),
            read_us=_percentiles(phases[1, :measured]), compute_us=_percentiles(phases[2, :measured]),
            write_us=_percentiles(phases[3, :measured]), overruns=overruns, events=events,
            safety_counts=dict(safety.counts), params_applied=self.applied, params_rejected=list(self.rejections),
            notes=notes, fault=fault, backend=self._backend_statistics(notes),
        )
        if failure is not None and not isinstance(failure[1], Exception):
            raise failure[1]
        return stats

    def _backend_statistics(self, notes: list[str]) -> dict:
        try:
            return self.backend.statistics()
        except Exception as err:
            notes.append(f"backend statistics unavailable ({describe(err)})")
            return {}

    def _shut_down(self, stage: str, err: BaseException, notes: list[str]) -> tuple[dict, int]:
        """The fault contract: the filter's damping-then-zero through ``write`` while the backend
        accepts writes, then the backend in ``ERROR``. Returns the fault and the ticks it took."""
        backend, safety, controller = self.backend, self.safety, self.controller
        kind = FAULT_KINDS[stage]
        message = str(err) if isinstance(err, _MalformedState) else describe(err)
        fault = {"kind": kind, "stage": stage, "error": message, "tick": self._tick}
        safety.enter_fault(kind, stage=stage, error=message)
        try:
            hold = controller.hold_torque()
        except Exception:
            hold = None
        ticks = 0
        refused = False
        while ticks < safety.shutdown_ticks:
            if safety.mode is SafetyMode.ZERO_TORQUE and not safety.last_command.any():
                break
            try:
                self.clock.wait_next()
                state = backend.read()
            except Exception:
                state = None
            if state is not None and safety.state_problem(state) is not None:
                state = None
            tau = safety.filter(safety.last_command, state, hold=hold)
            try:
                backend.write(tau)
            except Exception as write_err:
                notes.append(f"shutdown: the backend refused a write after {ticks} ticks "
                             f"({describe(write_err)})")
                refused = True
                break
            ticks += 1
        fault["zero_command_written"] = bool(not refused and safety.mode is SafetyMode.ZERO_TORQUE
                                             and not safety.last_command.any())
        fault["shutdown_ticks"] = ticks
        try:
            backend.error(f"{kind} in {stage}: {message}")
        except Exception as error_err:
            notes.append(f"shutdown: backend.error failed ({describe(error_err)})")
        return fault, ticks
