"""The Panda model: example-robot-data's URDF through Pinocchio, with the peg's tip as tool."""

from __future__ import annotations

import numpy as np
import pytest

from rt_controller.panda_model import PANDA_READY_Q, PandaModel
from robots import load_robot


@pytest.fixture(scope="module")
def model() -> PandaModel:
    return PandaModel()


def random_q(model: PandaModel, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(model.lower + 0.1, model.upper - 0.1)


def test_urdf_is_found_through_the_installed_distribution():
    path = load_robot("panda").model.urdf_path()
    assert path.is_file() and path.name == "panda.urdf" and "example-robot-data" in str(path)


def test_the_model_is_the_seven_joint_panda_with_its_documented_limits(model):
    assert model.nq == 7
    np.testing.assert_allclose(model.effort_limit, [87, 87, 87, 87, 12, 12, 12])
    np.testing.assert_allclose(model.velocity_limit, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(model.lower[[0, 3, 5]], [-2.8973, -3.0718, -0.0175])


def test_tool_frame_is_the_peg_tip_below_the_flange(model):
    kin = model.update(np.zeros(7), np.zeros(7))
    flange_z = 0.333 + 0.316 + 0.384 - 0.107  # arm stretched upright, flange pointing down from link 7
    assert kin.position[2] == pytest.approx(flange_z - model.peg.tip_offset, abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_jacobian_matches_finite_differences_of_forward_kinematics(model, seed):
    rng = np.random.default_rng(seed)
    q, dq = random_q(model, rng), rng.normal(size=7)
    kin = model.update(q, dq)
    h = 1e-7
    p_plus, p_minus = model.tool_pose(q + h * dq), model.tool_pose(q - h * dq)
    np.testing.assert_allclose(kin.twist[:3], (p_plus.translation - p_minus.translation) / (2 * h), atol=1e-6)
    dR = (p_plus.rotation - p_minus.rotation) / (2 * h) @ kin.rotation.T
    np.testing.assert_allclose(kin.twist[3:], [dR[2, 1], dR[0, 2], dR[1, 0]], atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_dynamics_terms_are_consistent(model, seed):
    rng = np.random.default_rng(seed)
    q = random_q(model, rng)
    kin0 = model.update(q, np.zeros(7))
    np.testing.assert_allclose(kin0.mass, kin0.mass.T, atol=1e-12)
    assert np.linalg.eigvalsh(kin0.mass).min() > 0
    np.testing.assert_allclose(kin0.nle, kin0.gravity, atol=1e-10)
    dq = rng.normal(size=7)
    tau = rng.normal(size=7)
    kin = model.update(q, dq)
    np.testing.assert_allclose(kin.mass @ model.forward_dynamics(q, dq, tau) + kin.nle, tau, atol=1e-8)
    assert model.kinetic_energy(q, dq) == pytest.approx(0.5 * dq @ kin.mass @ dq)


def test_wrong_shapes_are_named(model):
    with pytest.raises(ValueError, match=r"dq: expected shape \(7,\), got \(6,\)"):
        model.update(PANDA_READY_Q, np.zeros(6))
