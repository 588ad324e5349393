"""The compiled 1 kHz path of the controllers (numba, nopython, ``cache=True``).

What runs every tick, as loops over a few floats instead of about twenty small numpy calls:

- ``imogic_force``, ``imogic_stiffness``, ``imogic_damping``, ``imogic_potential``: the IMOGIC
  law of thesis 2.3.1 and the potential of its Lyapunov function (thesis 2.3.2);
- ``log3``: the rotation vector of a rotation matrix, a line-by-line port of Pinocchio's
  ``log3`` (renormalisation, the Taylor branch near 0 and the axis branch near pi);
- ``cartesian_torque``: the Panda torque law's assembly (``rt_controller.torque_law`` module
  docstring): goal-frame state, IMOGIC force, orientation impedance, the damped null-space
  projection by a 6x6 Cholesky solve, joint damping and compensation.

``rt_controller.imogic`` and ``rt_controller.torque_law``'s numpy code are the reference
implementation; the tests hold these kernels to them within 1e-12 (relative) on random inputs.

Every kernel is compiled for explicit signatures (float64 arrays of any layout: Pinocchio's
rotation views are column-major; joint states also read-only), so it compiles, or loads from numba's on-disk cache, when
this module is imported, and a call with other types is a ``TypeError``, never a compile
inside the loop. ``compile_seconds`` is what the import spent compiling or loading.
"""

from __future__ import annotations

import math
import time

import numba as nb
import numpy as np

_t0 = time.perf_counter()

_f8 = nb.float64
_V, _M, _T = _f8[:], _f8[:, :], _f8[:, :, :]
_R = nb.types.Array(nb.float64, 1, "A", readonly=True)  # joint states: any float64 vector, even np.frombuffer's
_EPS = float(np.finfo(np.float64).eps)
_PREC2 = _EPS ** (1.0 / 3.0)  # Pinocchio's TaylorSeriesExpansion<double>::precision<2>()


@nb.njit(_f8(_T, _M, _V, nb.int64), cache=True, nogil=True)
def _activation(S: np.ndarray, Sxa: np.ndarray, x: np.ndarray, k: int) -> float:
    """``alpha^k = max(0, (S^k x - 2 S^k x^k) . x)`` (thesis 2.3.1); ``Sxa[k] = S^k x^k``."""
    d = S.shape[1]
    a = 0.0
    for i in range(d):
        s = 0.0
        for j in range(d):
            s += S[k, i, j] * x[j]
        a += (s - 2.0 * Sxa[k, i]) * x[i]
    return 0.0 if a < 0.0 else a


@nb.njit(nb.void(_T, _M, _V, _V, _V), cache=True, nogil=True)
def imogic_weights(S: np.ndarray, Sxa: np.ndarray, l: np.ndarray, x: np.ndarray, w: np.ndarray) -> None:
    """``w = [1, omega^1 .. omega^K]`` at ``x``: ``alpha^k = max(0, (S^k x - 2 S^k x^k) . x)``,
    ``omega^k = alpha^k exp(-l^k alpha^k^2 / 4)`` (thesis 2.3.1); ``Sxa[k] = S^k x^k``."""
    n = S.shape[0]
    w[0] = 1.0
    for k in range(1, n):
        a = _activation(S, Sxa, x, k)
        w[k] = a * math.exp(-0.25 * l[k - 1] * a * a)


@nb.njit(nb.void(_T, _T, _M, _V, _V, _V, _V, _V), cache=True, nogil=True)
def imogic_force(S: np.ndarray, D: np.ndarray, Sxa: np.ndarray, l: np.ndarray, x: np.ndarray,
                 xdot: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    """``out = f(x, xdot) = -sum_k w_k [S^k x - S^k x^k + D^k xdot]`` (thesis 2.3.1); ``w`` (K+1,) scratch."""
    imogic_weights(S, Sxa, l, x, w)
    n, d = S.shape[0], S.shape[1]
    for i in range(d):
        f = 0.0
        for k in range(n):
            s = -Sxa[k, i]
            for j in range(d):
                s += S[k, i, j] * x[j] + D[k, i, j] * xdot[j]
            f += w[k] * s
        out[i] = -f


@nb.njit(nb.void(_T, _V, _M), cache=True, nogil=True)
def _blend(A: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    """``out = sum_k w_k A^k``."""
    n, d = A.shape[0], A.shape[1]
    for i in range(d):
        for j in range(d):
            s = 0.0
            for k in range(n):
                s += w[k] * A[k, i, j]
            out[i, j] = s


@nb.njit(nb.void(_T, _M, _V, _V, _V, _M), cache=True, nogil=True)
def imogic_stiffness(S: np.ndarray, Sxa: np.ndarray, l: np.ndarray, x: np.ndarray, w: np.ndarray,
                     out: np.ndarray) -> None:
    """``out = S_bar(x) = sum_k w_k S^k`` (thesis 2.3.1, Fig. 4.4); ``w`` (K+1,) scratch."""
    imogic_weights(S, Sxa, l, x, w)
    _blend(S, w, out)


@nb.njit(nb.void(_T, _T, _M, _V, _V, _V, _M), cache=True, nogil=True)
def imogic_damping(S: np.ndarray, D: np.ndarray, Sxa: np.ndarray, l: np.ndarray, x: np.ndarray,
                   w: np.ndarray, out: np.ndarray) -> None:
    """``out = D_bar(x) = sum_k w_k D^k`` (thesis 2.3.1); ``w`` (K+1,) scratch."""
    imogic_weights(S, Sxa, l, x, w)
    _blend(D, w, out)


@nb.njit(_f8(_T, _M, _V, _V), cache=True, nogil=True)
def imogic_potential(S: np.ndarray, Sxa: np.ndarray, l: np.ndarray, x: np.ndarray) -> float:
    """``1/2 x^T S^0 x + sum_k (1 - beta^k(x)) / l^k`` (thesis 2.3.2), by ``expm1``."""
    n, d = S.shape[0], S.shape[1]
    v = 0.0
    for i in range(d):
        s = 0.0
        for j in range(d):
            s += S[0, i, j] * x[j]
        v += 0.5 * s * x[i]
    for k in range(1, n):
        a = _activation(S, Sxa, x, k)
        v -= math.expm1(-0.25 * l[k - 1] * a * a) / l[k - 1]  # 1 - beta^k, exact where beta^k rounds to 1
    return v


@nb.njit(nb.void(_M, _V), cache=True, nogil=True)
def log3(R: np.ndarray, out: np.ndarray) -> None:
    """``out = log(R)``, the rotation vector of ``R``: Pinocchio's ``log3_impl::run``, ported."""
    # renormalize_rotation_matrix: columns 0 and 1 normalised, then re-orthogonalised by cross products
    n0 = math.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2 + R[2, 0] ** 2)
    n1 = math.sqrt(R[0, 1] ** 2 + R[1, 1] ** 2 + R[2, 1] ** 2)
    a0, a1, a2 = R[0, 0] / n0, R[1, 0] / n0, R[2, 0] / n0
    b0, b1, b2 = R[0, 1] / n1, R[1, 1] / n1, R[2, 1] / n1
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    a0, a1, a2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    Rn = np.empty((3, 3))
    Rn[0, 0], Rn[1, 0], Rn[2, 0] = a0, a1, a2
    Rn[0, 1], Rn[1, 1], Rn[2, 1] = b0, b1, b2
    Rn[0, 2], Rn[1, 2], Rn[2, 2] = c0, c1, c2
    tr = Rn[0, 0] + Rn[1, 1] + Rn[2, 2]
    cos_value = (tr - 1.0) / 2.0
    if cos_value >= -1.0 + _PREC2:
        acos_expansion = math.sqrt(2.0 * (1.0 - cos_value) + _EPS * _EPS)
        if tr <= 3.0 - _PREC2:
            theta = math.acos(cos_value) if tr >= -1.0 + _PREC2 else math.pi - acos_expansion
        else:
            theta = acos_expansion
        u0 = 0.5 * (Rn[2, 1] - Rn[1, 2])
        u1 = 0.5 * (Rn[0, 2] - Rn[2, 0])
        u2 = 0.5 * (Rn[1, 0] - Rn[0, 1])
        if theta >= _PREC2:
            t = theta / math.sin(theta)
        else:
            sq = u0 * u0 + u1 * u1 + u2 * u2
            t = 1.0 + sq / 6.0 + sq * sq * 3.0 / 40.0
        out[0], out[1], out[2] = t * u0, t * u1, t * u2
        return
    # near pi: the axis from the largest of 2 R_ii - tr + 1 (Pinocchio's compute_theta_axis)
    v0, v1, v2 = 2.0 * Rn[0, 0] - tr + 1.0, 2.0 * Rn[1, 1] - tr + 1.0, 2.0 * Rn[2, 2] - tr + 1.0
    if v0 >= v1:
        i0 = 0 if v0 >= v2 else 2
    else:
        i0 = 1 if v1 >= v2 else 2
    val = (v0, v1, v2)[i0]
    i1, i2 = (i0 + 1) % 3, (i0 + 2) % 3
    s = math.sqrt(val + _EPS + _EPS * _EPS) * (1.0 if Rn[i2, i1] >= Rn[i1, i2] else -1.0)
    axis = np.empty(3)
    axis[i0] = s / 2.0
    axis[i1] = 1.0 / (2.0 * s) * (Rn[i1, i0] + Rn[i0, i1])
    axis[i2] = 1.0 / (2.0 * s) * (Rn[i2, i0] + Rn[i0, i2])
    w = 1.0 / (2.0 * s) * (Rn[i2, i1] - Rn[i1, i2])
    norm = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    angle = 2.0 * math.atan2(norm, w)
    for k in range(3):
        out[k] = angle * axis[k] / norm


@nb.njit(nb.void(_T, _T, _M, _V, _V, _M, _M, _R, _V, _V, nb.boolean, _V, _M, _V, _V, _V, _V), cache=True, nogil=True)
def cartesian_torque(S: np.ndarray, D: np.ndarray, Sxa: np.ndarray, l: np.ndarray, position: np.ndarray,
                     rotation: np.ndarray, J: np.ndarray, dq: np.ndarray, h: np.ndarray, g: np.ndarray,
                     robot_gravity: bool, goal_p: np.ndarray, goal_R: np.ndarray, gains: np.ndarray,
                     joint_damping: np.ndarray, scratch: np.ndarray, tau: np.ndarray) -> None:
    """``tau = J^T [R_g f(x, xdot); -k_o R_g log(R_g^T R) - d_o omega] - d_n N dq - d_j dq + h [- g]``
    (``rt_controller.torque_law``), ``N dq = dq - J^T (J J^T + lambda^2 I)^-1 J dq``.

    ``gains = [k_o, d_o, d_n, lambda^2]``; ``h`` the compensation the closed loop needs (nle or
    gravity); ``g`` the gravity torque g(q), subtracted when ``robot_gravity`` (the robot adds it to
    every command itself, ``hal.Backend.compensates_gravity``: then civic's share of ``h`` is the
    Coriolis term ``nle - g``, or nothing); ``scratch`` at least K+1 floats; ``tau`` (nv,) the output.
    """
    nv = J.shape[1]
    twist = np.empty(6)
    for r in range(6):
        s = 0.0
        for c in range(nv):
            s += J[r, c] * dq[c]
        twist[r] = s
    x, xdot, f = np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        sx, sv = 0.0, 0.0
        for j in range(3):
            sx += goal_R[j, i] * (position[j] - goal_p[j])
            sv += goal_R[j, i] * twist[j]
        x[i], xdot[i] = sx, sv
    imogic_force(S, D, Sxa, l, x, xdot, scratch, f)
    Rerr = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += goal_R[k, i] * rotation[k, j]
            Rerr[i, j] = s
    e = np.empty(3)
    log3(Rerr, e)
    k_o, d_o, d_n, lambda2 = gains[0], gains[1], gains[2], gains[3]
    wrench = np.empty(6)
    for i in range(3):
        sf, se = 0.0, 0.0
        for j in range(3):
            sf += goal_R[i, j] * f[j]
            se += goal_R[i, j] * e[j]
        wrench[i] = sf
        wrench[3 + i] = -k_o * se - d_o * twist[3 + i]
    # (J J^T + lambda^2 I) y = J dq by Cholesky (SPD by the damping), y overwrites twist's copy
    A = np.empty((6, 6))
    for r in range(6):
        for c in range(r + 1):
            s = 0.0
            for k in range(nv):
                s += J[r, k] * J[c, k]
            A[r, c] = s
        A[r, r] += lambda2
    L = np.zeros((6, 6))
    for r in range(6):
        for c in range(r + 1):
            s = A[r, c]
            for k in range(c):
                s -= L[r, k] * L[c, k]
            if r == c:
                if not s > 0.0:
                    raise ValueError("J J^T + lambda^2 I: not positive definite")
                L[r, r] = math.sqrt(s)
            else:
                L[r, c] = s / L[c, c]
    y = np.empty(6)
    for r in range(6):
        s = twist[r]
        for k in range(r):
            s -= L[r, k] * y[k]
        y[r] = s / L[r, r]
    for r in range(5, -1, -1):
        s = y[r]
        for k in range(r + 1, 6):
            s -= L[k, r] * y[k]
        y[r] = s / L[r, r]
    for c in range(nv):
        jw, jy = 0.0, 0.0
        for r in range(6):
            jw += J[r, c] * wrench[r]
            jy += J[r, c] * y[r]
        tau[c] = jw - d_n * (dq[c] - jy) - joint_damping[c] * dq[c] + h[c]
        if robot_gravity:
            tau[c] -= g[c]


@nb.njit(nb.void(_T, _T, _M, _V, _R, _V, _R, _V, _V), cache=True, nogil=True)
def joint_torque(S: np.ndarray, D: np.ndarray, Sxa: np.ndarray, l: np.ndarray, q: np.ndarray, goal: np.ndarray,
                 dq: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    """``out = f(q - goal, dq)``: IMOGIC on the joints (``rt_controller.torque_law.JointImogicLaw``)."""
    x, v = np.empty(q.shape[0]), np.empty(q.shape[0])
    for i in range(q.shape[0]):
        x[i] = q[i] - goal[i]
        v[i] = dq[i]
    imogic_force(S, D, Sxa, l, x, v, w, out)


@nb.njit(_f8(_M, _R), cache=True, nogil=True)
def upper_quadratic(M: np.ndarray, v: np.ndarray) -> float:
    """``v^T M v`` for the symmetric ``M`` of which only the upper triangle is filled
    (Pinocchio's ``computeAllTerms`` mass matrix)."""
    s = 0.0
    for i in range(v.shape[0]):
        s += M[i, i] * v[i] * v[i]
        for j in range(i + 1, v.shape[0]):
            s += 2.0 * M[i, j] * v[i] * v[j]
    return s


@nb.njit(_f8(_T, _M, _V, _V, _M, _V, _M, _f8), cache=True, nogil=True)
def cartesian_storage(S: np.ndarray, Sxa: np.ndarray, l: np.ndarray, position: np.ndarray, rotation: np.ndarray,
                      goal_p: np.ndarray, goal_R: np.ndarray, k_o: float) -> float:
    """The potential part of the Panda law's storage, ``V_pot(x) + 1/2 k_o |log(R_g^T R)|^2``
    (thesis 2.3.2 with the orientation spring), ``x = R_g^T (p - p_g)``."""
    x = np.empty(3)
    Rerr = np.empty((3, 3))
    for i in range(3):
        s = 0.0
        for j in range(3):
            s += goal_R[j, i] * (position[j] - goal_p[j])
        x[i] = s
        for j in range(3):
            r = 0.0
            for k in range(3):
                r += goal_R[k, i] * rotation[k, j]
            Rerr[i, j] = r
    e = np.empty(3)
    log3(Rerr, e)
    return imogic_potential(S, Sxa, l, x) + 0.5 * k_o * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2])


@nb.njit(_f8(_T, _M, _V, _V, _V), cache=True, nogil=True)
def imogic_stiffness_norm(S: np.ndarray, Sxa: np.ndarray, l: np.ndarray, x: np.ndarray, w: np.ndarray) -> float:
    """``||S_bar(x)||_2``, the largest eigenvalue of the symmetric positive-definite stiffness
    (thesis Fig. 4.4's trace); ``w`` (K+1,) scratch."""
    d = S.shape[1]
    S_bar = np.empty((d, d))
    imogic_stiffness(S, Sxa, l, x, w, S_bar)
    return np.abs(np.linalg.eigvalsh(S_bar)).max()


compile_seconds = time.perf_counter() - _t0
