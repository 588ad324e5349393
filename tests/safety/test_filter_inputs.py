"""The filter never raises: every input of the wrong shape or type is a fault that puts it in its
safe mode, naming what was wrong, and its output stays finite, of the robot's shape, within the
torque and rate limits (issue 8: the filter's list of crashes and silent passes)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from hal.backend import JointState
from safety import SafetyFilter, SafetyMode, load_limits

PANDA = load_limits("panda")
PLANAR = load_limits("insertion2d")
READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])


def state(seq, q=READY, dq=np.zeros(7), t=None, n=7) -> JointState:
    return JointState(t=seq * 1e-3 if t is None else t, q=q, dq=dq, tau_measured=np.zeros(n), seq=seq)


def assert_safe(f: SafetyFilter, out, last) -> None:
    lim = f.limits
    assert isinstance(out, np.ndarray) and out.shape == (lim.n_joints,) and out.dtype == float
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= lim.torque_limit + 1e-12)
    assert np.all(np.abs(out - last) <= lim.max_torque_step + 1e-12)


@pytest.mark.parametrize("field, value", [
    ("q", np.zeros(6)), ("q", np.zeros(8)), ("dq", np.zeros(3)), ("q", np.zeros((1, 7))), ("dq", np.zeros((7, 7))),
    ("t", None), ("t", "0.001"), ("t", float("nan")), ("t", float("inf")), ("t", True), ("seq", 1.5), ("seq", None),
    ("q", ["a"] * 7), ("q", [True] * 7), ("dq", [[1.0], [2.0, 3.0]]), ("q", None),
])
def test_a_malformed_state_is_a_fault_naming_its_field(field, value):
    f = SafetyFilter(PANDA)
    fields = dict(t=1e-3, q=READY, dq=np.zeros(7), tau_measured=np.zeros(7), seq=1)
    fields[field] = value
    out = f.filter(np.zeros(7), JointState(**fields))
    assert_safe(f, out, np.zeros(7))
    assert f.mode is SafetyMode.DAMPING and f.fault == "bad_state"
    assert f.events[0].values["problem"].startswith(f"state.{field}:")


@pytest.mark.parametrize("thing", [42, "state", {"t": 0.0, "q": READY}, object()])
def test_something_that_is_not_a_state_is_a_fault(thing):
    f = SafetyFilter(PANDA)
    assert_safe(f, f.filter(np.zeros(7), thing), np.zeros(7))
    assert f.fault == "bad_state" and "expected a joint state" in f.events[0].values["problem"]


@pytest.mark.parametrize("tau", ["abc", ["1", "2", "3", "4", "5", "6", "7"], None, {"a": 1}, [True] * 7,
                                 np.zeros(6), np.zeros((1, 7)), [[1.0, 2.0], [3.0]], object()])
def test_a_command_that_is_not_7_numbers_is_a_fault(tau):
    f = SafetyFilter(PANDA)
    out = f.filter(tau, state(1))
    assert_safe(f, out, np.zeros(7))
    assert f.fault == "bad_command" and f.events[0].values["problem"].startswith("tau:")


def test_a_one_element_state_on_the_planar_robot_is_not_broadcast():
    f = SafetyFilter(PLANAR)
    f.filter(np.zeros(2), JointState(t=1e-3, q=np.zeros(1), dq=np.zeros(1), tau_measured=np.zeros(1), seq=1))
    assert f.mode is SafetyMode.DAMPING and f.fault == "bad_state"
    assert "expected shape (2,), got (1,)" in f.events[0].values["problem"]


@pytest.mark.parametrize("hold", [np.zeros((2, 7)), np.zeros(3), "hold", np.full(7, np.nan)])
def test_a_bad_hold_is_a_fault_and_the_output_keeps_its_shape(hold):
    f = SafetyFilter(PANDA)
    out = f.filter(np.zeros(7), state(1, dq=np.full(7, 0.1)), hold=hold)
    assert_safe(f, out, np.zeros(7))
    assert f.fault == "bad_hold"
    f.reset(hold)  # nor does reset: the last command becomes zero, and that is a fault too
    assert f.fault == "bad_hold" and np.array_equal(f.last_command, np.zeros(7))


def test_2d_states_in_damping_mode_give_a_command_of_the_robots_shape():
    f = SafetyFilter(PANDA)
    f.filter(np.full(7, np.nan), state(1))  # into damping
    out = f.filter(np.zeros(7), state(2, q=np.zeros((7, 7)), dq=np.ones((7, 7))))
    assert out.shape == (7,) and f.fault == "nonfinite_command"


@pytest.mark.parametrize("name, seqs, times", [
    ("seq runs backwards", list(range(100, 0, -1)), [i * 1e-3 for i in range(1, 101)]),
    ("seq alternates between two stale values", [5, 6] * 50, [i * 1e-3 for i in range(1, 101)]),
    ("time runs backwards", list(range(1, 101)), [0.1 - i * 1e-3 for i in range(100)]),
    ("time stands still", list(range(1, 101)), [0.05] * 100),
])
def test_the_watchdog_treats_non_increasing_seq_or_time_as_stale(name, seqs, times):
    f = SafetyFilter(PANDA)
    for seq, t in zip(seqs, times):
        f.filter(np.zeros(7), state(seq, t=t))
        if f.mode is not SafetyMode.NORMAL:
            break
    assert f.fault == "stale_state", name
    assert f.events[0].tick <= PANDA.watchdog_ticks + 2, name  # the first two samples can look fresh


def test_reset_starts_the_watchdog_again():
    f = SafetyFilter(PANDA)
    for seq in range(1, 30):
        f.filter(np.zeros(7), state(seq))
    f.reset(np.zeros(7))
    for seq in range(1, 30):  # a new episode: time and seq start over
        f.filter(np.zeros(7), state(seq))
    assert f.mode is SafetyMode.NORMAL and not f.events


finite = st.floats(-1e3, 1e3)
anything = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=5), st.just(object()),
    st.lists(st.floats(), max_size=9), st.lists(st.one_of(st.floats(), st.text(max_size=2), st.none()), max_size=9),
    arrays(np.float64, array_shapes(max_dims=3, max_side=8), elements=st.floats()),
    arrays(st.sampled_from([np.int64, np.bool_, np.float32, np.complex128]), st.sampled_from([(7,), (2,), (7, 1)])),
    arrays(np.float64, 7, elements=st.floats()), arrays(np.float64, 7, elements=finite),
)
states = st.one_of(
    st.builds(JointState, t=st.one_of(st.floats(0, 1), anything), q=st.one_of(st.just(READY), anything),
              dq=st.one_of(arrays(np.float64, 7, elements=finite), anything), tau_measured=anything,
              seq=st.one_of(st.integers(-5, 50), anything)),
    anything,
)


@settings(max_examples=300)
@given(st.lists(st.tuples(anything, states, anything), min_size=1, max_size=30),
       arrays(np.float64, 7, elements=st.floats(-200, 200)))
def test_whatever_goes_in_nothing_raises_and_the_limits_hold(ticks, reset_hold):
    f = SafetyFilter(PANDA)
    f.reset(reset_hold)
    last = f.last_command
    for tau, st_, hold in ticks:
        out = f.filter(tau, st_, hold=hold)
        assert_safe(f, out, last)
        last = out
