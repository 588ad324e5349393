"""The parameter transformation of thesis eq. 3.1: every phi is a stable controller, and
``to_phi`` is the exact inverse of ``to_theta``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_controller.params import ImogicParams, ParamSpace
from tests.strategies import spaces_and_phis


@given(spaces_and_phis())
def test_every_phi_gives_symmetric_positive_definite_gains_and_positive_lengths(case):
    space, phi = case
    theta = space.to_theta(phi)
    K, d = space.n_components, space.dim
    assert theta.S.shape == (K + 1, d, d) and theta.D.shape == (K + 1, d, d)
    assert theta.x.shape == (K, d) and theta.l.shape == (K,)
    for M in (theta.S, theta.D):
        np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), rtol=0, atol=1e-12 * np.abs(M).max())
        assert np.all(np.linalg.eigvalsh(M) > 0)
    assert np.all(theta.l > 0)


@given(spaces_and_phis(stiffness_ref=[300.0], damping_ref=40.0, length_ref=0.5, attractor_scale=0.1,
                       dims=(3,), max_components=0)
       | spaces_and_phis())
def test_to_phi_inverts_to_theta(case):
    space, phi = case
    np.testing.assert_allclose(space.to_phi(space.to_theta(phi)), phi, rtol=1e-9, atol=1e-9)


@given(st.integers(1, 3), st.integers(0, 3), st.integers(0, 2**32 - 1))
def test_to_theta_inverts_to_phi_for_any_positive_definite_theta(dim, K, seed):
    rng = np.random.default_rng(seed)
    space = ParamSpace(dim, K, stiffness_ref=200.0, damping_ref=30.0, length_ref=2.0, attractor_scale=0.05)
    A = rng.normal(size=(2, K + 1, dim, dim))
    pd = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(dim)
    theta = ImogicParams(S=100.0 * pd[0], D=10.0 * pd[1], x=rng.normal(size=(K, dim)), l=rng.uniform(0.1, 10.0, K))
    back = space.to_theta(space.to_phi(theta))
    for name in ("S", "D", "x", "l"):
        np.testing.assert_allclose(getattr(back, name), getattr(theta, name), rtol=1e-9, atol=1e-9)


def test_eq_3_1_layout_and_zero_is_the_reference_controller():
    space = ParamSpace(3, 1, stiffness_ref=[400.0, 100.0], damping_ref=40.0, length_ref=3.0, attractor_scale=0.1)
    assert space.size == 2 * 2 * 6 + 1 * 4
    theta = space.to_theta(np.zeros(space.size))
    np.testing.assert_allclose(theta.S, [400.0 * np.eye(3), 100.0 * np.eye(3)])
    np.testing.assert_allclose(theta.D, [40.0 * np.eye(3)] * 2)
    np.testing.assert_allclose(theta.x, np.zeros((1, 3)))
    np.testing.assert_allclose(theta.l, [3.0])
    # eq. 3.1: entries s1..s6 fill the lower triangle column by column, diagonals through exp
    phi = np.zeros(space.size)
    phi[:6] = [np.log(2.0), 0.5, -0.25, 0.0, 0.75, np.log(3.0)]
    L = np.array([[2.0, 0, 0], [0.5, 1.0, 0], [-0.25, 0.75, 3.0]])
    np.testing.assert_allclose(space.to_theta(phi).S[0], 400.0 * L @ L.T)


@pytest.mark.parametrize("bad, message", [
    (np.zeros(27), "phi: expected shape (28,), got (27,)"),
    (np.full(28, np.nan), "phi: expected finite values, got nan at index (0,)"),
    (np.r_[np.zeros(27), np.inf], "phi: expected finite values, got inf at index (27,)"),
])
def test_malformed_phi_is_a_value_error_naming_expected_and_actual(bad, message):
    with pytest.raises(ValueError) as err:
        ParamSpace(3, 1).to_theta(bad)
    assert message in str(err.value)


def test_to_phi_rejects_indefinite_and_asymmetric_matrices():
    space = ParamSpace(2, 0)
    eye = np.eye(2)[None]
    with pytest.raises(ValueError, match="theta.S: expected positive-definite"):
        space.to_phi(ImogicParams(S=np.array([[[1.0, 0], [0, -1.0]]]), D=eye, x=np.zeros((0, 2)), l=np.zeros(0)))
    with pytest.raises(ValueError, match="theta.D: expected symmetric"):
        space.to_phi(ImogicParams(S=eye, D=np.array([[[1.0, 0.5], [0, 1.0]]]), x=np.zeros((0, 2)), l=np.zeros(0)))


def test_bad_references_and_shapes_are_named():
    with pytest.raises(ValueError, match="stiffness_ref"):
        ParamSpace(3, 1, stiffness_ref=[1.0, -1.0])
    with pytest.raises(ValueError, match="length_ref"):
        ParamSpace(3, 2, length_ref=[1.0])
    with pytest.raises(ValueError, match=r"x: expected shape \(1, 2\), got \(2, 2\)"):
        ImogicParams(S=np.ones((2, 2, 2)), D=np.ones((2, 2, 2)), x=np.zeros((2, 2)), l=np.ones(1))
    with pytest.raises(ValueError, match="missing fields"):
        ImogicParams.from_dict({"S": [[[1.0]]]})
