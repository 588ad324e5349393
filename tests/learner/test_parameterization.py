"""The compact learned family lands in the eq. 3.1 space: every z is a stable controller."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given

from learner.parameterization import FAMILIES, family_for
from rt_controller import imogic
from safety import load_limits, validate_params
from tests.strategies import vectors


@pytest.mark.parametrize("task", sorted(FAMILIES))
@given(z=vectors(3, 4.0))
def test_every_z_is_a_positive_definite_isotropic_controller(task, z):
    family = family_for(task)
    theta = family.to_theta(z)
    k0, s1, l1 = family.gains(z)
    np.testing.assert_allclose(theta.S[0], k0 * np.eye(family.dim), rtol=1e-9)
    np.testing.assert_allclose(theta.S[1], s1 * np.eye(family.dim), rtol=1e-9)
    np.testing.assert_allclose(theta.D[0], 2 * np.sqrt(family.mass * k0) * np.eye(family.dim), rtol=1e-9)
    np.testing.assert_allclose(theta.l, [l1], rtol=1e-9)
    np.testing.assert_allclose(theta.x, 0.0, atol=0)
    np.testing.assert_allclose(family.space.to_phi(theta), family.to_phi(z), rtol=1e-9, atol=1e-9)


def test_stiffness_is_k0_at_the_goal_and_higher_away_from_it():
    family = family_for("insertion2d")
    theta = family.to_theta(np.zeros(3))
    assert imogic.stiffness(theta, np.zeros(2))[0, 0] == pytest.approx(3000.0)
    assert imogic.stiffness(theta, np.array([0.08, 0.25]))[0, 0] > 2 * 3000.0


def test_reference_controllers_pass_the_gateway_validation():
    for task, robot in (("insertion2d", "insertion2d"), ("insertion_panda", "panda")):
        family = family_for(task)
        validate_params(family.to_theta(np.zeros(3)), load_limits(robot), family.dim)
    with pytest.raises(ValueError, match="z: expected 3 finite values"):
        family.to_theta(np.zeros(2))
