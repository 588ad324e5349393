"""Validation of a parameter set before the loop uses it (thesis 2.3.2 conditions plus bounds).

``S^0`` and ``D^0`` must be symmetric positive definite, ``S^k`` and ``D^k`` (k >= 1) symmetric
positive semi-definite, ``l^k > 0``; shapes consistent, everything real and finite (booleans and
strings are not numbers), and within the robot's configured bounds (``RobotLimits``): at most
``max_components`` components K (counted before any matrix is examined), every eigenvalue at
most ``stiffness_max`` / ``damping_max`` (every entry first: a symmetric positive semi-definite
matrix has no entry larger than its largest eigenvalue, so absurd entries are refused before an
eigen-solver sees them), ``l^k`` in ``[length_scale_min, length_scale_max]`` and every attractor
within ``attractor_distance_max`` of the goal. A rejected set raises ``ParamsRejected`` naming
the field, the value and what was expected; the caller keeps the running set.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safety.filter import cut
from safety.limits import RobotLimits


class ParamsRejected(ValueError):
    """A parameter set failed validation; the message says which field and why."""


def _field(theta: Any, name: str) -> np.ndarray:
    value = theta.get(name) if isinstance(theta, dict) else getattr(theta, name, None)
    if value is None:
        raise ParamsRejected(f"{name}: missing; expected fields S, D, x, l")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise ParamsRejected(f"{name}: expected numbers, got {cut(value)}") from None
    if arr.dtype.kind not in "fiu":
        raise ParamsRejected(f"{name}: expected real numbers, got {arr.dtype} values ({cut(value)})")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise ParamsRejected(f"{name}: expected finite values, got {arr[~np.isfinite(arr)][0]}")
    return arr


def validate_params(theta: Any, limits: RobotLimits, dim: int, n_components: int | None = None,
                    symmetry_tol: float = 1e-9) -> None:
    """Check ``theta`` (an object or dict with ``S``, ``D``, ``x``, ``l``) against the stability
    conditions of thesis 2.3.2 and ``limits``; raises ``ParamsRejected``."""
    S, D, x, l = (_field(theta, name) for name in ("S", "D", "x", "l"))
    K = S.shape[0] - 1 if S.ndim == 3 else -1
    if S.ndim != 3 or S.shape[1:] != (dim, dim) or K < 0:
        raise ParamsRejected(f"S: expected shape (K+1, {dim}, {dim}), got {S.shape}")
    if K == 0 and x.size == 0:  # JSON turns the (0, d) attractor array into []
        x = x.reshape(0, dim)
    if n_components is not None and K != n_components:
        raise ParamsRejected(f"S: expected {n_components + 1} matrices (K = {n_components}), got {K + 1}")
    if K > limits.max_components:
        raise ParamsRejected(f"S: expected at most {limits.max_components + 1} matrices "
                             f"(K <= {limits.max_components} for {limits.name}), got {K + 1}")
    for name, arr, shape in (("D", D, (K + 1, dim, dim)), ("x", x, (K, dim)), ("l", l, (K,))):
        if arr.shape != shape:
            raise ParamsRejected(f"{name}: expected shape {shape}, got {arr.shape}")
    for name, stack, bound in (("S", S, limits.stiffness_max), ("D", D, limits.damping_max)):
        big = np.flatnonzero(np.abs(stack).max(axis=(1, 2)) > bound)
        if big.size:
            k = int(big[0])
            raise ParamsRejected(f"{name}[{k}]: expected eigenvalues at most {bound:g}, "
                                 f"an entry is {stack[k].flat[np.abs(stack[k]).argmax()]:.6g}")
        asym = np.abs(stack - np.swapaxes(stack, 1, 2)).max(axis=(1, 2))
        scale = np.maximum(1.0, np.abs(stack).max(axis=(1, 2)))
        bad = np.flatnonzero(asym > symmetry_tol * scale)
        if bad.size:
            k = int(bad[0])
            raise ParamsRejected(f"{name}[{k}]: expected a symmetric matrix, asymmetry {asym[k]:.3g}")
        try:
            eig = np.linalg.eigvalsh(stack)
        except np.linalg.LinAlgError as err:
            raise ParamsRejected(f"{name}: eigenvalues not computable ({err})") from None
        if eig[0, 0] <= 0:
            raise ParamsRejected(f"{name}[0]: expected positive definite, smallest eigenvalue {eig[0, 0]:.6g}")
        psd_bad = np.flatnonzero(eig[1:, 0] < -1e-9 * scale[1:])
        if psd_bad.size:
            k = int(psd_bad[0]) + 1
            raise ParamsRejected(f"{name}[{k}]: expected positive semi-definite, smallest eigenvalue {eig[k, 0]:.6g}")
        too_big = np.flatnonzero(eig[:, -1] > bound)
        if too_big.size:
            k = int(too_big[0])
            raise ParamsRejected(f"{name}[{k}]: expected eigenvalues at most {bound:g}, largest {eig[k, -1]:.6g}")
    bad_l = np.flatnonzero((l < limits.length_scale_min) | (l > limits.length_scale_max))
    if bad_l.size:
        k = int(bad_l[0])
        raise ParamsRejected(f"l[{k}]: expected a value in [{limits.length_scale_min:g}, {limits.length_scale_max:g}], "
                             f"got {l[k]:.6g}")
    with np.errstate(over="ignore"):
        far = np.flatnonzero(np.linalg.norm(x, axis=1) > limits.attractor_distance_max) if K else np.zeros(0, int)
    if far.size:
        k = int(far[0])
        raise ParamsRejected(f"x[{k}]: expected an attractor within {limits.attractor_distance_max:g} of the goal, "
                             f"got {cut(x[k].tolist())}")
