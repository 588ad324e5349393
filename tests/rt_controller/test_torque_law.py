"""The Panda torque law: the goal is an equilibrium, and under gravity compensation the
closed loop, integrated with Pinocchio's forward dynamics (ABA), never gains energy."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from rt_controller import imogic
from rt_controller.panda_model import PANDA_READY_Q, PandaModel
from rt_controller.params import ParamSpace
from rt_controller.torque_law import CartesianGains, CartesianImogicLaw, Goal, JointImogicLaw
from tests.strategies import vectors

SPACE = ParamSpace(3, 2, stiffness_ref=[300.0, 100.0, 100.0], damping_ref=[30.0, 5.0, 5.0], length_ref=1e-3,
                   attractor_scale=0.05)


@pytest.fixture(scope="module")
def model() -> PandaModel:
    return PandaModel()


def goal_near_ready(model: PandaModel) -> Goal:
    pose = model.tool_pose(PANDA_READY_Q)
    return Goal(pose.translation + np.array([0.06, -0.04, -0.08]), pose.rotation)


def test_at_rest_at_the_goal_the_law_only_compensates(model):
    pose = model.tool_pose(PANDA_READY_Q)
    law = CartesianImogicLaw(Goal(pose.translation, pose.rotation))
    theta = SPACE.to_theta(np.random.default_rng(0).normal(size=SPACE.size))
    kin = model.update(PANDA_READY_Q, np.zeros(7))
    np.testing.assert_allclose(law.torque(theta, kin, np.zeros(7)), kin.gravity, atol=1e-9)


def test_translation_force_is_the_imogic_force_rotated_out_of_the_goal_frame(model):
    pose = model.tool_pose(PANDA_READY_Q)
    Rg = pin.rpy.rpyToMatrix(0.1, -0.2, 0.3) @ pose.rotation
    law = CartesianImogicLaw(Goal(pose.translation + 0.05, Rg))
    theta = SPACE.to_theta(np.random.default_rng(1).normal(size=SPACE.size))
    dq = np.random.default_rng(2).normal(size=7) * 0.2
    kin = model.update(PANDA_READY_Q, dq)
    x, xdot = law.state(kin)
    np.testing.assert_allclose(x, Rg.T @ (kin.position - law.goal.position))
    np.testing.assert_allclose(law.wrench(theta, kin)[:3], Rg @ imogic.force(theta, x, xdot))


def total_energy(model, law, theta, y):
    q, dq = y[:7], y[7:]
    return model.kinetic_energy(q, dq) + law.storage(theta, model.update(q, dq))


@settings(max_examples=8)
@given(vectors(SPACE.size, 1.0), st.integers(0, 2**32 - 1))
def test_energy_never_increases_under_gravity_compensation(model, phi, seed):
    theta = SPACE.to_theta(phi)
    law = CartesianImogicLaw(goal_near_ready(model), CartesianGains(), compensation="gravity")
    rng = np.random.default_rng(seed)
    y0 = np.r_[PANDA_READY_Q + rng.uniform(-0.2, 0.2, 7), rng.uniform(-0.3, 0.3, 7)]

    def closed_loop(_, y):
        q, dq = y[:7], y[7:]
        return np.r_[dq, model.forward_dynamics(q, dq, law.torque(theta, model.update(q, dq), dq))]

    sol = solve_ivp(closed_loop, (0.0, 1.0), y0, method="DOP853", rtol=1e-9, atol=1e-11, dense_output=True)
    assert sol.success
    E = np.array([total_energy(model, law, theta, y) for y in sol.sol(np.linspace(0.0, 1.0, 1001)).T])
    assert np.all(np.diff(E) <= 1e-7 * E[0]), f"energy rose by {np.diff(E).max():.3e} J (E0 {E[0]:.3e} J)"
    assert E[-1] < E[0]


def test_joint_space_law_is_imogic_on_joint_errors():
    space = ParamSpace(2, 1, stiffness_ref=500.0, damping_ref=40.0, attractor_scale=0.05)
    theta = space.to_theta(np.linspace(-0.5, 0.5, space.size))
    law = JointImogicLaw([0.1, -0.2])
    q, dq = np.array([0.3, 0.1]), np.array([0.2, -0.1])
    np.testing.assert_allclose(law.torque(theta, q, dq), imogic.force(theta, q - [0.1, -0.2], dq))
    np.testing.assert_allclose(law.reference_torque(theta, q, dq, gravity=[0.0, 9.81]),
                               imogic.force(theta, q - [0.1, -0.2], dq) + [0, 9.81])
    with pytest.raises(ValueError, match=r"q: expected shape \(2,\)"):
        law.torque(theta, np.zeros(3), dq)


def test_goal_and_gains_validate():
    with pytest.raises(ValueError, match="goal.rotation"):
        Goal(np.zeros(3), 2 * np.eye(3))
    with pytest.raises(ValueError, match="orientation_stiffness"):
        CartesianGains(orientation_stiffness=float("nan"))
    with pytest.raises(ValueError, match="compensation"):
        CartesianImogicLaw(Goal(np.zeros(3), np.eye(3)), compensation="none")
