"""The IMOGIC control law (thesis 2.3.1; Khansari, Kronander, Billard 2014) and its
Lyapunov function (thesis 2.3.2), vectorised over the K components.

States are expressed in the goal frame: the goal is the origin. With
``alpha^k(x) = max(0, x^T S^k (x - 2 x^k))``, ``beta^k(x) = exp(-l^k alpha^k(x)^2 / 4)`` and
``omega^k = alpha^k beta^k``:

    f(x, xdot) = -S^0 x - D^0 xdot - sum_k omega^k(x) [S^k (x - x^k) + D^k xdot]
               = -S_bar(x) (x - x_bar(x)) - D_bar(x) xdot

    V(x, xdot) = 1/2 x^T S^0 x + sum_k (1 - beta^k(x)) / l^k + 1/2 xdot^T M xdot

The spring part of ``f`` is minus the gradient of the potential part of ``V``, since
``d/dx (1 - beta^k)/l^k = omega^k S^k (x - x^k)``. Internally the weight of component 0
is 1 and components are stacked, so every function is a few array operations.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_controller.params import ImogicParams


def _terms(theta: ImogicParams, x: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """``Sx`` (K+1, d) rows ``S^k x``; ``alpha``, ``beta`` (K,); ``weights`` (K+1,) = ``[1, omega^1..omega^K]``.

    ``x^T S^k (x - 2 x^k) = (S^k x - 2 S^k x^k) . x`` uses the symmetry of ``S^k``.
    """
    Sx = (theta.S_stacked @ x).reshape(-1, x.shape[0])
    alpha = np.maximum((Sx[1:] - 2.0 * theta.Sx_attractor[1:]) @ x, 0.0)
    beta = np.exp(-0.25 * theta.l * alpha * alpha)
    return Sx, alpha, beta, np.concatenate(((1.0,), alpha * beta))


def activations(theta: ImogicParams, x: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """``(alpha, beta, omega)`` of the K components at ``x`` (thesis 2.3.1), each shape (K,)."""
    _, alpha, beta, weights = _terms(theta, np.asarray(x, dtype=float))
    return alpha, beta, weights[1:]


def force(theta: ImogicParams, x: ArrayLike, xdot: ArrayLike) -> NDArray[np.float64]:
    """``f(x, xdot)`` of thesis 2.3.1: the commanded force (or torque) in the goal frame."""
    x = np.asarray(x, dtype=float)
    Sx, _, _, weights = _terms(theta, x)
    Dxdot = (theta.D_stacked @ np.asarray(xdot, dtype=float)).reshape(Sx.shape)
    return -(weights @ (Sx - theta.Sx_attractor + Dxdot))


def spring_force(theta: ImogicParams, x: ArrayLike) -> NDArray[np.float64]:
    """The position-dependent part of ``f``: ``-S^0 x - sum_k omega^k S^k (x - x^k)``."""
    Sx, _, _, weights = _terms(theta, np.asarray(x, dtype=float))
    return -(weights @ (Sx - theta.Sx_attractor))


def stiffness(theta: ImogicParams, x: ArrayLike) -> NDArray[np.float64]:
    """The state-varying stiffness ``S_bar(x) = S^0 + sum_k omega^k(x) S^k`` (thesis 2.3.1, Fig. 4.4)."""
    _, _, _, weights = _terms(theta, np.asarray(x, dtype=float))
    return np.tensordot(weights, theta.S, axes=1)


def damping(theta: ImogicParams, x: ArrayLike) -> NDArray[np.float64]:
    """The state-varying damping ``D_bar(x) = D^0 + sum_k omega^k(x) D^k`` (thesis 2.3.1)."""
    _, _, _, weights = _terms(theta, np.asarray(x, dtype=float))
    return np.tensordot(weights, theta.D, axes=1)


def equilibrium(theta: ImogicParams, x: ArrayLike) -> NDArray[np.float64]:
    """The state-varying spring rest point ``x_bar(x)``, from ``S_bar (x - x_bar) = -spring_force``."""
    x = np.asarray(x, dtype=float)
    return x + np.linalg.solve(stiffness(theta, x), spring_force(theta, x))


def potential(theta: ImogicParams, x: ArrayLike) -> float:
    """The potential part of V: ``1/2 x^T S^0 x + sum_k (1 - beta^k(x)) / l^k`` (thesis 2.3.2);
    ``1 - beta^k = -expm1(-l^k alpha^k^2 / 4)``, exact where ``beta^k`` rounds to 1."""
    x = np.asarray(x, dtype=float)
    Sx, alpha, _, _ = _terms(theta, x)
    return float(0.5 * Sx[0] @ x + np.sum(-np.expm1(-0.25 * theta.l * alpha * alpha) / theta.l))


def lyapunov(theta: ImogicParams, x: ArrayLike, xdot: ArrayLike, M: ArrayLike) -> float:
    """``V(x, xdot)`` of thesis 2.3.2, with ``M`` the mass matrix in the coordinates of ``x``."""
    xdot = np.asarray(xdot, dtype=float)
    return potential(theta, x) + float(0.5 * xdot @ np.asarray(M, dtype=float) @ xdot)
