"""The safety filter: whatever goes in, what comes out is finite, within the torque limits and
within one rate step of the last command; trips switch modes and are reported."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hal.backend import JointState
from safety import SafetyFilter, SafetyMode, load_limits

PANDA = load_limits("panda")
READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
commands = arrays(np.float64, 7, elements=any_float)


def state(seq: int, q=READY, dq=np.zeros(7)) -> JointState:
    return JointState(t=seq * 1e-3, q=np.asarray(q, float), dq=np.asarray(dq, float), tau_measured=np.zeros(7), seq=seq)


@given(st.lists(commands, min_size=1, max_size=40), arrays(np.float64, 7, elements=st.floats(-200, 200)))
def test_output_never_exceeds_torque_and_rate_limits(sequence, hold):
    f = SafetyFilter(PANDA)
    f.reset(hold)
    last = f.last_command
    assert np.all(np.abs(last) <= PANDA.torque_limit)
    for i, tau in enumerate(sequence):
        out = f.filter(tau, state(i + 1))
        assert np.all(np.isfinite(out))
        assert np.all(np.abs(out) <= PANDA.torque_limit + 1e-12)
        assert np.all(np.abs(out - last) <= PANDA.max_torque_step + 1e-12)
        last = out


@given(st.lists(commands, min_size=1, max_size=20),
       st.lists(arrays(np.float64, 7, elements=any_float), min_size=1, max_size=20))
def test_garbage_states_never_break_the_limits(taus, qs):
    f = SafetyFilter(PANDA)
    last = f.last_command
    for i, (tau, q) in enumerate(zip(taus, qs)):
        out = f.filter(tau, state(i + 1, q=q, dq=q))
        assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= PANDA.torque_limit)
        assert np.all(np.abs(out - last) <= PANDA.max_torque_step + 1e-12)
        last = out


def test_in_limits_command_passes_unchanged_once_ramped():
    f = SafetyFilter(PANDA)
    tau = np.array([10.0, -20.0, 5.0, 30.0, 1.0, -2.0, 0.5])
    f.reset(tau - 0.5)
    out = f.filter(tau, state(1))
    np.testing.assert_array_equal(out, tau)
    assert f.mode is SafetyMode.NORMAL and not f.events


def test_nan_command_switches_to_damping_then_zero_torque():
    f = SafetyFilter(PANDA)
    f.filter(np.full(7, np.nan), state(1, dq=np.full(7, 0.1)))
    assert f.mode is SafetyMode.DAMPING and f.fault == "nonfinite_command"
    for seq in range(2, PANDA.damping_ticks + 3):
        f.filter(np.zeros(7), state(seq))
    assert f.mode is SafetyMode.ZERO_TORQUE
    kinds = [e.kind for e in f.events]
    assert kinds[:2] == ["nonfinite_command", "mode_damping"] and "mode_zero_torque" in kinds


def test_damping_mode_opposes_velocity_around_the_hold_torque():
    f = SafetyFilter(PANDA)
    dq = np.array([0.5, -0.5, 0.2, 0.0, 0.1, 0.0, -0.1])
    hold = np.array([0.0, -20.0, 0.0, 20.0, 0.0, 2.0, 0.0])
    f.reset(hold)
    f.filter(np.full(7, np.nan), state(1, dq=dq), hold=hold)
    for seq in range(2, 50):
        out = f.filter(np.zeros(7), state(seq, dq=dq), hold=hold)
    np.testing.assert_allclose(out, hold - PANDA.damping_mode_gain * dq)


@pytest.mark.parametrize("kind, q, dq", [
    ("position_limit", np.r_[2.87, READY[1:]], np.zeros(7)),  # inside the 0.05 rad soft zone of 2.8973
    ("velocity_limit", READY, np.array([0, 0, 0, 0, 0, 3.0, 0])),
])
def test_limit_violations_enter_damping_and_are_reported(kind, q, dq):
    f = SafetyFilter(PANDA)
    f.filter(np.zeros(7), state(1, q=q, dq=dq))
    assert f.mode is SafetyMode.DAMPING
    assert f.events[0].kind == kind and f.fault is None
    f.recover()
    assert f.mode is SafetyMode.NORMAL


def test_workspace_box_uses_the_tool_position():
    f = SafetyFilter(PANDA, tool_position=lambda q: np.array([1.2, 0.0, 0.3]))
    f.filter(np.zeros(7), state(1))
    assert f.mode is SafetyMode.DAMPING and f.events[0].kind == "workspace"


def test_watchdog_trips_after_the_configured_stale_ticks():
    f = SafetyFilter(PANDA)
    f.filter(np.zeros(7), state(1))
    for i in range(PANDA.watchdog_ticks - 1):
        f.filter(np.zeros(7), state(1))
        assert f.mode is SafetyMode.NORMAL, i
    f.filter(np.zeros(7), state(1))
    assert f.mode is SafetyMode.DAMPING and f.fault == "stale_state"
