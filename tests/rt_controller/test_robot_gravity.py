"""The robot compensates gravity (``hal.Backend.compensates_gravity``): every place that puts g(q)
into a command leaves it out, for random states, and the episode's effort and the safety filter's
decisions come out the same as when civic compensates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.episode import PinocchioMeasure
from gateway.homing import JointImpedanceTracker
from gateway.teach import GravityCompensation, ToolFrame
from hal.backend import JointState
from robots import load_robot
from rt_controller.controllers import CartesianImogicController
from rt_controller.panda_model import PANDA_READY_Q, PandaModel
from rt_controller.params import ParamSpace
from rt_controller.torque_law import CartesianImogicLaw, Goal
from safety import SafetyFilter, SafetyMode
from tests.strategies import vectors

ROBOT = load_robot("panda")
SPACE = ParamSpace(3, 2, stiffness_ref=[300.0, 100.0, 100.0], damping_ref=[30.0, 5.0, 5.0], length_ref=1e-3,
                   attractor_scale=0.05)


@pytest.fixture(scope="module")
def model() -> PandaModel:
    return PandaModel()


def _state(model: PandaModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(model.lower, model.upper), rng.normal(size=7) * 0.5


def _goal(model: PandaModel) -> Goal:
    pose = model.tool_pose(PANDA_READY_Q)
    return Goal(pose.translation + np.array([0.06, -0.04, -0.08]), pose.rotation)


@settings(max_examples=25, deadline=None)
@given(vectors(SPACE.size, 1.5), st.integers(0, 2**32 - 1), st.sampled_from(["nle", "gravity"]))
def test_the_law_with_the_robot_compensating_is_the_law_minus_gravity(model, phi, seed, compensation):
    theta = SPACE.to_theta(phi)
    q, dq = _state(model, seed)
    kin = model.update(q, dq)
    civic = CartesianImogicLaw(_goal(model), compensation=compensation)
    robot = CartesianImogicLaw(_goal(model), compensation=compensation, robot_compensates_gravity=True)
    tau = civic.torque(theta, kin, dq)
    tau_robot = robot.torque(theta, kin, dq)
    assert np.abs(kin.gravity).max() > 1.0  # g(q) is not negligible here: the test can fail
    np.testing.assert_allclose(tau_robot, tau - kin.gravity, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tau_robot, robot.reference_torque(theta, kin, dq), rtol=1e-12, atol=1e-9)
    if compensation == "nle":  # Coriolis only: what is left of h is nle - g
        bare = CartesianImogicLaw(_goal(model), compensation="gravity", robot_compensates_gravity=True)
        np.testing.assert_allclose(tau_robot - bare.torque(theta, kin, dq), kin.nle - kin.gravity, atol=1e-9)


def test_controller_hold_is_zero_when_the_robot_compensates(model):
    theta = SPACE.to_theta(np.zeros(SPACE.size))
    q, dq = _state(model, 3)
    state = JointState(0.0, q, dq, np.zeros(7), 1)
    civic = CartesianImogicController(theta, _goal(model), model)
    robot = CartesianImogicController(theta, _goal(model), model, robot_compensates_gravity=True)
    civic.torque(state)
    np.testing.assert_array_equal(civic.hold_torque(), model.gravity(q))
    robot.torque(state)
    np.testing.assert_array_equal(robot.hold_torque(), np.zeros(7))


@pytest.mark.parametrize("seed", range(4))
def test_homing_feed_forward_and_teaching_leave_gravity_out(model, seed):
    q, dq = _state(model, seed)
    state = JointState(0.3, q, dq, np.zeros(7), 1)
    civic, robot = JointImpedanceTracker(ROBOT, model), JointImpedanceTracker(ROBOT, model, True)
    for tracker in (civic, robot):
        tracker.hold(np.asarray(ROBOT.task("insertion_panda").start_q))
    g = model.gravity(q)
    np.testing.assert_allclose(robot.torque(state), civic.torque(state) - g, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(civic.hold_torque(), g)
    np.testing.assert_array_equal(robot.hold_torque(), np.zeros(7))
    tool = ToolFrame(model, 7)
    np.testing.assert_allclose(GravityCompensation(tool, 7).torque(state), g, atol=1e-12)
    np.testing.assert_array_equal(GravityCompensation(tool, 7, True).torque(state), np.zeros(7))


@pytest.mark.parametrize("seed", range(4))
def test_the_effort_is_the_same_number_whichever_side_compensates(model, seed):
    """Thesis 4.1's ||a - b||: the command a (civic compensates) and a - g (the robot adds g) are
    the same joint torque, and are charged the same effort."""
    q, dq = _state(model, seed)
    a = np.random.default_rng(seed + 10).normal(size=7) * 5.0 + model.bias(q, dq)
    civic, robot = PinocchioMeasure(model), PinocchioMeasure(model, robot_compensates_gravity=True)
    g = model.gravity(q)
    effort = np.linalg.norm(a - civic.bias(q, dq))
    assert effort == pytest.approx(np.linalg.norm((a - g) - robot.bias(q, dq)), rel=1e-12)
    assert np.linalg.norm(a - g - civic.bias(q, dq)) > effort + 1.0  # charging the other bias would differ
    np.testing.assert_array_equal(robot.hold(q), np.zeros(7))
    np.testing.assert_allclose(civic.hold(q), g, atol=1e-12)
    model.update(q, dq)  # the tick's own terms (the cached path) give the same Coriolis part
    np.testing.assert_allclose(model.bias(q, dq, gravity=False), robot.bias(q.copy(), dq.copy()), atol=1e-12)
    np.testing.assert_allclose(model.bias(q, dq, gravity=False), model.bias(q, dq) - g, atol=1e-12)


def test_the_filter_decides_on_the_joint_torque_the_robot_will_exert(model):
    """A run of commands through the torque limit, the rate limit and into damping then zero torque:
    filtering ``tau - g`` for a robot that adds ``g`` gives ``filter(tau) - g`` of a robot that adds
    nothing (the same joint torque), except that zero torque commands zero (the robot holds itself)."""
    rng = np.random.default_rng(5)
    limits = ROBOT.limits
    q0 = np.asarray(ROBOT.task("insertion_panda").start_q)
    plain = SafetyFilter(limits)
    robot = SafetyFilter(limits, robot_torque=model.gravity)
    plain.reset(model.gravity(q0))
    robot.reset(np.zeros(7))
    n_ticks = limits.damping_ticks + 80
    for tick in range(1, n_ticks):
        q = q0 + 0.01 * np.sin(0.05 * (tick - 1)) * np.arange(1, 8) / 7  # the run starts where the reset held
        dq = 0.5 * np.cos(0.05 * tick + np.arange(7))
        if tick == 120:
            dq = dq + 3.0  # over the speed limit: damping, then zero torque
        state = JointState(tick * 1e-3, q, dq, np.zeros(7), tick)
        g = model.gravity(q)
        tau = g + rng.normal(size=7) * (40.0 if tick < 60 else 2.0)  # saturating, then small
        out_plain = plain.filter(tau, state, hold=g)
        out_robot = robot.filter(tau - g, state, hold=np.zeros(7))
        assert robot.mode is plain.mode
        if robot.mode is SafetyMode.ZERO_TORQUE:
            assert np.abs(out_robot).max() <= np.abs(robot.last_command).max() + 1e-12
            break
        np.testing.assert_allclose(out_robot, out_plain - g, rtol=0, atol=1e-9)
    assert robot.mode is SafetyMode.DAMPING or robot.mode is SafetyMode.ZERO_TORQUE
    assert plain.counts == robot.counts and plain.counts["torque_limit"] > 0 and plain.counts["torque_rate"] > 0
    for _ in range(limits.damping_ticks + 200):
        robot.filter(np.zeros(7), None, hold=np.zeros(7))
    assert robot.mode is SafetyMode.ZERO_TORQUE
    np.testing.assert_array_equal(robot.last_command, np.zeros(7))  # zero: the robot holds itself up
