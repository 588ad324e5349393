"""The compiled safety arithmetic equals its numpy reference (1e-12 relative) on random inputs,
NaN, infinities and 1e308 included."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safety import filter_kernel as fk
from safety import load_limits

PANDA = load_limits("panda")
SOFT_LOWER = PANDA.position_lower + PANDA.position_soft_zone
SOFT_UPPER = PANDA.position_upper - PANDA.position_soft_zone

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
finite = st.floats(-1e308, 1e308, allow_nan=False)
moderate = st.floats(-500.0, 500.0, allow_nan=False)
ZERO = np.zeros(7)


def assert_close(actual, expected, floor=0.0):
    """Equal where not finite, within 1e-12 of the larger of ``expected``'s and ``floor``'s scale:
    a value computed as ``(x + offset) - offset`` is only known to ``offset``'s rounding."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert np.array_equal(np.isnan(actual), np.isnan(expected))
    scale = max(float(np.abs(expected[np.isfinite(expected)]).max(initial=0.0)), floor, np.finfo(float).tiny)
    both = np.isfinite(expected)
    assert np.array_equal(actual[~both], expected[~both])
    assert np.abs(actual[both] - expected[both]).max(initial=0.0) <= 1e-12 * scale


@given(arrays(np.float64, 7, elements=any_float), arrays(np.float64, 7, elements=any_float))
def test_check_state_equals_the_reference(q, dq):
    args = (q, dq, SOFT_LOWER, SOFT_UPPER, PANDA.velocity_limit)
    assert fk.check_state(*args) == fk.reference_check_state(*args)
    assert fk.all_finite(q) == bool(np.isfinite(q).all())


def compiled_equals_reference(mode, tau, hold, dq, offset, last_offset, last):
    """Run the compiled and the reference command kernel on one input, assert they agree
    (flags equal, values close), and return the compiled one's flags and (target, clipped, out)."""
    results = []
    for kernel in (fk.command, fk.reference_command):
        target, clipped, out = np.empty(7), np.empty(7), np.empty(7)
        flags, largest = kernel(mode, tau, hold, dq, PANDA.damping_mode_gain, PANDA.torque_limit, offset,
                                last_offset, last, PANDA.max_torque_step, target, clipped, out)
        results.append((flags, largest, target, clipped, out))
    (f1, l1, *arrays1), (f2, l2, *arrays2) = results
    offsets = float(np.abs(np.concatenate([offset, last_offset])).max())
    assert f1 == f2
    assert_close(l1, l2, offsets)
    for a, b in zip(arrays1, arrays2):
        assert_close(a, b, offsets)
    return f1, arrays1


@given(st.sampled_from([fk.NORMAL, fk.DAMPING, fk.ZERO_TORQUE]), st.one_of(
    arrays(np.float64, 7, elements=finite), arrays(np.float64, 7, elements=moderate)),
    arrays(np.float64, 7, elements=any_float), st.one_of(arrays(np.float64, 7, elements=finite),
                                                         arrays(np.float64, 7, elements=moderate)),
    arrays(np.float64, 7, elements=st.floats(-87.0, 87.0)))
def test_command_equals_the_reference(mode, tau, hold, dq, last):
    """``tau`` and ``dq`` finite: the filter switches a non-finite command to damping and zeroes a
    non-finite state's speeds before the kernel sees them."""
    _, arrays1 = compiled_equals_reference(mode, tau, hold, dq, ZERO, ZERO, last)
    assert np.all(np.abs(arrays1[2] - last) <= PANDA.max_torque_step * (1 + 1e-12))


@given(st.sampled_from([fk.NORMAL, fk.DAMPING, fk.ZERO_TORQUE]), arrays(np.float64, 7, elements=moderate),
       arrays(np.float64, 7, elements=moderate), arrays(np.float64, 7, elements=st.floats(-5.0, 5.0)),
       arrays(np.float64, 7, elements=st.floats(-87.0, 87.0)), arrays(np.float64, 7, elements=st.floats(-40.0, 40.0)),
       arrays(np.float64, 7, elements=st.floats(-0.1, 0.1)))
@example(mode=fk.NORMAL, tau=np.full(7, 6.6e-46), hold=ZERO, dq=ZERO, last=ZERO, offset=np.ones(7), change=ZERO)
def test_command_with_the_robots_own_torque_equals_the_reference(mode, tau, hold, dq, last, offset, change):
    """A robot that adds ``offset`` (its g(q)) to the command: both limits on command + offset, the
    change from ``last`` (sent with ``offset - change`` added) on the joint torque too; zero torque
    commands zero."""
    last_offset = offset - change
    f1, arrays1 = compiled_equals_reference(mode, tau, hold, dq, offset, last_offset, last)
    joint, last_joint = (arrays1[2], last) if mode == fk.ZERO_TORQUE else (arrays1[2] + offset, last + last_offset)
    assert np.all(np.abs(joint - last_joint) <= PANDA.max_torque_step * (1 + 1e-12))
    if not f1 & fk.CMD_TORQUE_RATE:
        assert np.all(np.abs(joint) <= PANDA.torque_limit * (1 + 1e-12))
