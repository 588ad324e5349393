"""The IMOGIC law of thesis 2.3.1 and its Lyapunov function (thesis 2.3.2)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from rt_controller import imogic
from rt_controller.params import ParamSpace
from tests.strategies import spaces_and_phis, vectors

REFS = dict(stiffness_ref=100.0, damping_ref=20.0, length_ref=1e-3, attractor_scale=0.1)


def literal_force(theta, x, xdot):
    """Thesis 2.3.1 written out term by term, one component at a time."""
    F = -theta.S[0] @ x - theta.D[0] @ xdot
    for k in range(theta.n_components):
        a = max(0.0, x @ theta.S[k + 1] @ (x - 2 * theta.x[k]))
        w = a * np.exp(-theta.l[k] / 4 * a * a)
        F -= w * (theta.S[k + 1] @ (x - theta.x[k]) + theta.D[k + 1] @ xdot)
    return F


@given(spaces_and_phis(dims=(3,), bound=1.5, **REFS), vectors(3, 0.3), vectors(3, 1.0))
def test_force_is_the_thesis_law(case, x, xdot):
    space, phi = case
    theta = space.to_theta(phi)
    np.testing.assert_allclose(imogic.force(theta, x, xdot), literal_force(theta, x, xdot), rtol=1e-10, atol=1e-9)
    S_bar, D_bar = imogic.stiffness(theta, x), imogic.damping(theta, x)
    np.testing.assert_allclose(imogic.force(theta, x, xdot), imogic.spring_force(theta, x) - D_bar @ xdot, rtol=1e-10, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(S_bar) > 0) and np.all(np.linalg.eigvalsh(0.5 * (D_bar + D_bar.T)) > 0)
    # f = -S_bar (x - x_bar) - D_bar xdot
    np.testing.assert_allclose(-S_bar @ (x - imogic.equilibrium(theta, x)), imogic.spring_force(theta, x), rtol=1e-8, atol=1e-8)


@given(spaces_and_phis(dims=(1, 2, 3), bound=1.5, **REFS), st.integers(0, 2**32 - 1))
def test_spring_force_is_minus_the_gradient_of_the_potential(case, seed):
    space, phi = case
    theta = space.to_theta(phi)
    x = np.random.default_rng(seed).uniform(-0.3, 0.3, space.dim)
    h = 1e-6
    grad = np.array([(imogic.potential(theta, x + h * e) - imogic.potential(theta, x - h * e)) / (2 * h)
                     for e in np.eye(space.dim)])
    F = imogic.spring_force(theta, x)
    np.testing.assert_allclose(F, -grad, rtol=1e-5, atol=1e-5 * (1.0 + np.abs(F).max()))


def test_component_weight_vanishes_where_alpha_is_negative_and_stiffness_varies_otherwise():
    space = ParamSpace(2, 1, stiffness_ref=[100.0, 400.0], length_ref=1e-4, attractor_scale=1.0)
    theta = space.to_theta(np.zeros(space.size))  # S^1 = 400 I, x^1 = 0: alpha = 400 |x|^2
    np.testing.assert_allclose(imogic.stiffness(theta, np.zeros(2)), 100.0 * np.eye(2))
    far = imogic.stiffness(theta, np.array([0.3, 0.0]))
    assert far[0, 0] > 100.0 * 1.01
    a = 400.0 * 0.09
    np.testing.assert_allclose(far[0, 0], 100.0 + 400.0 * a * np.exp(-1e-4 / 4 * a * a))
    theta_shift = space.to_theta(np.r_[np.zeros(space.size - 3), 0.2, 0.0, 0.0])  # x^1 = (0.2, 0)
    _, _, omega = imogic.activations(theta_shift, np.array([0.1, 0.0]))  # x^T S (x - 2 x^1) < 0
    assert omega[0] == 0.0


@settings(max_examples=25)
@given(spaces_and_phis(dims=(2, 3), max_components=3, bound=1.2, **REFS), st.floats(0.5, 5.0), st.integers(0, 2**32 - 1))
def test_lyapunov_function_never_increases_along_free_space_motion_of_a_point_mass(case, mass, seed):
    space, phi = case
    theta = space.to_theta(phi)
    d = space.dim
    rng = np.random.default_rng(seed)
    y0 = np.r_[rng.uniform(-0.3, 0.3, d), rng.uniform(-0.5, 0.5, d)]
    M = mass * np.eye(d)

    def closed_loop(_, y):
        return np.r_[y[d:], imogic.force(theta, y[:d], y[d:]) / mass]

    sol = solve_ivp(closed_loop, (0.0, 2.0), y0, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True)
    assert sol.success
    V = np.array([imogic.lyapunov(theta, y[:d], y[d:], M) for y in sol.sol(np.linspace(0.0, 2.0, 2001)).T])
    assert np.all(np.diff(V) <= 1e-9 * V[0] + 1e-12), f"V rose by {np.diff(V).max():.3e} (V0 {V[0]:.3e})"
    assert V[-1] < V[0]
