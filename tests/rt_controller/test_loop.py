"""The loop with the scriptable fake backend: every fault reaches the safe mode within the
stated number of ticks, and the loop keeps running."""

from __future__ import annotations

import numpy as np
import pytest

from hal.fake_backend import Fault, FakeBackend
from rt_controller.controllers import JointImogicController
from rt_controller.loop import ControlLoop, RealtimeClock
from rt_controller.params import ImogicParams, ParamSpace
from safety import SafetyFilter, SafetyMode, StabilityMonitor, load_limits

PANDA = load_limits("panda")
READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
SPACE = ParamSpace(7, 1, stiffness_ref=20.0, damping_ref=8.0, length_ref=1.0, attractor_scale=0.05)


def setup(faults=(), goal_offset=0.05, monitor=False):
    backend = FakeBackend(7, q0=READY, faults=faults)
    backend.configure()
    backend.activate()
    controller = JointImogicController(SPACE.to_theta(np.zeros(SPACE.size)), READY + goal_offset)
    safety = SafetyFilter(PANDA)
    loop = ControlLoop(backend, controller, safety, monitor=StabilityMonitor(1e-9) if monitor else None, monitor_every=1)
    return backend, controller, safety, loop


def first_event(stats, kind):
    return next(e for e in stats.events if e.kind == kind)


def test_a_healthy_run_converges_with_no_trips_and_reports_its_statistics():
    backend, controller, safety, loop = setup(monitor=True)
    stats = loop.run(3000)
    assert stats.ticks == 3000 and stats.stopped_by == "max_ticks"
    assert safety.mode is SafetyMode.NORMAL
    assert [e.kind for e in stats.events if e.kind != "torque_rate"] == []
    np.testing.assert_allclose(backend.q, READY + 0.05, atol=2e-3)
    for phase in ("wait_us", "read_us", "compute_us", "write_us"):
        assert set(getattr(stats, phase)) == {"median", "p90", "p99", "max"}
    assert stats.overruns == 0


@pytest.mark.parametrize("kind", ["stale", "frozen_seq"])
def test_no_fresh_state_reaches_damping_within_the_watchdog_ticks_then_zero_torque(kind):
    start = 100
    backend, _, safety, loop = setup(faults=(Fault(kind, start, 10_000),))
    stats = loop.run(start + PANDA.watchdog_ticks + PANDA.damping_ticks + 50)
    damping = first_event(stats, "mode_damping")
    assert damping.values["cause"] == "stale_state"
    assert damping.tick - 1 - start <= PANDA.watchdog_ticks  # the filter counts ticks from 1
    assert first_event(stats, "mode_zero_torque").tick - damping.tick <= PANDA.damping_ticks + 1
    assert stats.ticks == start + PANDA.watchdog_ticks + PANDA.damping_ticks + 50  # the loop kept running
    assert safety.mode is SafetyMode.ZERO_TORQUE
    np.testing.assert_allclose(backend.written[-1], 0.0, atol=PANDA.max_torque_step)


def test_nan_in_state_switches_to_damping_on_the_same_tick():
    backend, _, safety, loop = setup(faults=(Fault("nan_state", 50, 60),))
    stats = loop.run(200)
    assert first_event(stats, "nonfinite_state").tick - 1 == 50
    assert first_event(stats, "mode_damping").tick - 1 == 50
    assert stats.ticks == 200 and all(np.all(np.isfinite(t)) for t in backend.written)


def test_invalid_parameter_set_mid_run_is_rejected_and_the_running_set_stays():
    backend, controller, _, loop = setup()
    running = controller.theta
    bad = ImogicParams(S=-running.S, D=running.D, x=running.x, l=running.l)

    def inject(record):
        if record.tick == 100:
            loop.request_params(bad)
        if record.tick == 200:
            loop.request_params(SPACE.to_theta(np.full(SPACE.size, 0.1)))

    stats = loop.run(400, on_tick=inject)
    assert stats.ticks == 400
    assert len(stats.params_rejected) == 1 and "S[0]: expected positive definite" in stats.params_rejected[0]
    assert stats.params_applied == 1
    assert controller.theta is not running and controller.theta is not bad
    assert first_event(stats, "params_rejected").tick == 101


def test_controller_nan_output_is_caught_by_the_filter():
    backend, controller, safety, loop = setup()
    controller.set_params(ImogicParams(S=controller.theta.S, D=controller.theta.D, x=controller.theta.x,
                                       l=controller.theta.l))
    controller.law.goal[:] = np.nan
    stats = loop.run(50)
    assert first_event(stats, "nonfinite_command").tick == 1
    assert safety.mode is SafetyMode.DAMPING


def test_deadline_overruns_are_counted_on_the_realtime_clock():
    backend = FakeBackend(7, q0=READY, faults=(Fault("slow_write", 20, 23, delay_s=0.005),))
    backend.configure()
    backend.activate()
    controller = JointImogicController(SPACE.to_theta(np.zeros(SPACE.size)), READY)
    loop = ControlLoop(backend, controller, SafetyFilter(PANDA), clock=RealtimeClock())
    stats = loop.run(60)
    assert stats.overruns >= 3  # three 5 ms writes in a 1 ms period each miss at least one deadline
    assert stats.wait_us["max"] > 0


def test_stability_monitor_flags_an_energy_rise_in_free_space():
    monitor = StabilityMonitor(1e-6)
    assert not monitor.update(0.0, 0, 1.0, True)
    assert not monitor.update(0.001, 1, 0.9, True)
    assert monitor.update(0.002, 2, 1.0, True)
    assert not monitor.update(0.003, 3, 5.0, False)  # in contact: not checked
    assert monitor.breaches == 1 and monitor.events[0].kind == "lyapunov_increase"
