"""The loop's fault contract (issue 8): every fault injected through the fake backend, the
controller or a callback ends in the safety filter's damping-then-zero written through the
backend within the stated ticks; loop faults leave the backend in ERROR with the reason and the
run's statistics with the fault as an event; nothing raises, no non-zero command stays."""

from __future__ import annotations

import numpy as np
import pytest

from hal.backend import Lifecycle
from hal.fake_backend import Fault, FakeBackend
from rt_controller.controllers import JointImogicController
from rt_controller.loop import ControlLoop
from rt_controller.params import ParamSpace
from safety import SafetyFilter, SafetyMode, load_limits

PANDA = load_limits("panda")
READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
SPACE = ParamSpace(7, 1, stiffness_ref=20.0, damping_ref=8.0, length_ref=1.0, attractor_scale=0.05)
START = 100  # the fault begins here; before it the controller commands a non-zero torque


def setup(faults=(), controller_cls=JointImogicController):
    backend = FakeBackend(7, q0=READY, faults=faults)
    backend.configure()
    backend.activate()
    controller = controller_cls(SPACE.to_theta(np.zeros(SPACE.size)), READY + 0.3)
    safety = SafetyFilter(PANDA)
    return backend, controller, safety, ControlLoop(backend, controller, safety)


def assert_safe_within(backend, safety, stats, budget):
    """The command written is zero by ``START + budget`` writes and stays zero."""
    written = np.array(backend.written)
    assert np.abs(written[START - 1]).max() > 0.5  # the fault hit a loaded robot
    zero = np.flatnonzero(~np.abs(written).any(axis=1))
    assert zero.size and zero[0] <= START + budget, f"first zero write at {zero[:1]}, budget {START + budget}"
    assert not np.abs(written[zero[0]:]).any()
    assert safety.mode is SafetyMode.ZERO_TORQUE


LOOP_FAULTS = [  # (fault, event kind): the loop stops, the backend goes to ERROR
    (Fault("read_error", START, 10_000, error=KeyError), "backend_read_error"),
    (Fault("read_error", START, 10_000, error=ZeroDivisionError), "backend_read_error"),
    (Fault("read_error", START, 10_000, error=ValueError), "backend_read_error"),
    (Fault("read_error", START, 10_000), "backend_read_error"),  # TimeoutError
    (Fault("read_error", START, START + 1, error=OSError), "backend_read_error"),  # once only
    (Fault("not_a_state", START, 10_000), "bad_state"),
    (Fault("t_none", START, 10_000), "bad_state"),
    (Fault("t_nan", START, 10_000), "bad_state"),
    (Fault("short_q", START, 10_000), "bad_state"),
    (Fault("short_dq", START, 10_000), "bad_state"),
    (Fault("long_q", START, 10_000), "bad_state"),
    (Fault("q_2d", START, 10_000), "bad_state"),
    (Fault("write_error", START, START + 1), "backend_write_error"),  # OSError once, then writes work
    (Fault("write_error", START, START + 1, error=TimeoutError), "backend_write_error"),
]


@pytest.mark.parametrize("fault, kind", LOOP_FAULTS, ids=lambda v: getattr(v, "kind", "") + str(getattr(v, "error", "") or ""))
def test_a_loop_fault_ends_in_zero_torque_error_and_a_fault_event(fault, kind):
    backend, _, safety, loop = setup(faults=(fault,))
    stats = loop.run(2000)
    assert stats.stopped_by == "fault" and stats.fault["kind"] == kind and stats.fault["zero_command_written"]
    assert stats.ticks - START <= safety.shutdown_ticks
    assert_safe_within(backend, safety, stats, safety.shutdown_ticks)
    assert backend.state is Lifecycle.ERROR and backend.error_reason.startswith(kind)
    event = next(e for e in stats.events if e.kind == kind)
    assert event.values["error"] and len(event.values["error"]) < 200


STALE_FAULTS = ["stale", "frozen_seq", "seq_backwards", "seq_alternating", "time_backwards", "time_frozen"]


@pytest.mark.parametrize("kind", STALE_FAULTS)
def test_stale_data_reaches_zero_torque_through_the_watchdog_and_the_loop_runs_on(kind):
    backend, _, safety, loop = setup(faults=(Fault(kind, START, 10_000),))
    stats = loop.run(START + 600)
    assert stats.stopped_by == "max_ticks" and stats.ticks == START + 600
    assert safety.fault == "stale_state"
    assert_safe_within(backend, safety, stats, PANDA.watchdog_ticks + 1 + safety.shutdown_ticks)


def test_a_write_fault_that_persists_stops_the_loop_with_the_backend_in_error():
    backend, _, safety, loop = setup(faults=(Fault("write_error", START, 10_000),))
    stats = loop.run(2000)
    assert stats.stopped_by == "fault" and not stats.fault["zero_command_written"]
    assert backend.state is Lifecycle.ERROR and "refused a write" in stats.notes[-1]
    assert stats.ticks == START


class Exploding(JointImogicController):
    def torque(self, state):
        if state.seq > START:
            raise np.linalg.LinAlgError("SVD did not converge")
        return super().torque(state)


def test_a_controller_exception_is_a_fault():
    backend, _, safety, loop = setup(controller_cls=Exploding)
    stats = loop.run(2000)
    assert stats.fault["kind"] == "controller_error" and "LinAlgError: SVD did not converge" in stats.fault["error"]
    assert_safe_within(backend, safety, stats, safety.shutdown_ticks)
    assert backend.state is Lifecycle.ERROR


@pytest.mark.parametrize("callback", ["until", "on_command", "on_tick"])
def test_a_callback_exception_is_a_fault(callback):
    backend, _, safety, loop = setup()
    ticks = []

    def boom(*_):
        ticks.append(1)
        if len(ticks) > START:
            raise RuntimeError(f"{callback} broke")
        return False

    stats = loop.run(2000, **{callback: boom})
    assert stats.fault["kind"] == "callback_error" and stats.fault["stage"] == callback
    assert_safe_within(backend, safety, stats, safety.shutdown_ticks + 1)
    assert backend.state is Lifecycle.ERROR


def test_an_interrupt_gets_the_safe_sequence_then_is_raised_again():
    backend, _, safety, loop = setup()

    def interrupt(record):
        if record.tick == START - 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        loop.run(2000, on_tick=interrupt)
    assert_safe_within(backend, safety, None, safety.shutdown_ticks)
    assert backend.state is Lifecycle.ERROR
