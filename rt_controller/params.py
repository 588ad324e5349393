"""IMOGIC parameters and the stability-preserving parameter transformation (thesis eq. 3.1).

``theta = ImogicParams(S, D, x, l)`` are the controller's parameters (thesis 2.3.1);
``phi`` is an unconstrained real vector. ``ParamSpace.to_theta`` maps every ``phi`` to a
``theta`` whose ``S^k``, ``D^k`` are symmetric positive definite and whose ``l^k`` are
positive, so every ``phi`` is a globally asymptotically stable controller (thesis 2.3.2);
``ParamSpace.to_phi`` is its exact inverse.

Layout of ``phi`` (thesis 3.1), in this order:

1. for k = 0..K: the ``d(d+1)/2`` Cholesky entries of ``S^k``, then those of ``D^k``,
   each block in the column-major order of eq. 3.1 (diagonal entries through ``exp``);
2. for k = 1..K: the attractor ``x^k`` (``d`` entries);
3. for k = 1..K: ``log l^k``.

Fixed references make ``phi = 0`` a sensible controller without breaking the bijection:
``S^k = s_ref^k * L L^T`` with ``L`` the eq. 3.1 factor of the ``S^k`` block,
``D^k = d_ref^k * L L^T`` likewise, ``x^k = x_scale * phi_x`` and ``l^k = l_ref^k * exp(phi_l)``.
Multiplying by a positive constant is a bijection of the positive-definite cone (and of the
positive reals), so the composed map stays a bijection. With every reference 1 this is
exactly eq. 3.1 and ``phi = 0`` gives ``S = D = I``, ``x = 0``, ``l = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray


def _finite_array(name: str, value: ArrayLike, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``value`` as a float array of ``shape``; a ValueError names the field otherwise."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"{name}: expected finite values, got {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}"
        )
    return arr


@dataclass(frozen=True)
class ImogicParams:
    """The IMOGIC parameters theta (thesis 2.3.1).

    ``S``, ``D``: (K+1, d, d) stiffness and damping, index 0 the always-active system;
    ``x``: (K, d) attractors of components 1..K; ``l``: (K,) length-scale parameters.
    Construction checks shapes and finiteness; positive definiteness is the job of
    ``safety`` (for outside input) and is guaranteed by ``ParamSpace.to_theta``.
    """

    S: NDArray[np.float64]
    D: NDArray[np.float64]
    x: NDArray[np.float64]
    l: NDArray[np.float64]
    S_stacked: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    D_stacked: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    Sx_attractor: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        S = np.asarray(self.S, dtype=float)
        if S.ndim != 3 or S.shape[1] != S.shape[2] or S.shape[0] < 1:
            raise ValueError(f"S: expected shape (K+1, d, d), got {S.shape}")
        n, d = S.shape[0], S.shape[1]
        object.__setattr__(self, "S", _finite_array("S", S, (n, d, d)))
        object.__setattr__(self, "D", _finite_array("D", self.D, (n, d, d)))
        x = np.asarray(self.x, dtype=float)
        if x.size == 0 and n == 1:  # K = 0: JSON turns the (0, d) attractor array into []
            x = x.reshape(0, d)
        object.__setattr__(self, "x", _finite_array("x", x, (n - 1, d)))
        object.__setattr__(self, "l", _finite_array("l", self.l, (n - 1,)))
        # Derived once per parameter set for the 1 kHz path: S^0..S^K and D^0..D^K stacked
        # to ((K+1) d, d), and S^k x^k for k = 0..K (zero for k = 0, whose attractor is the origin).
        object.__setattr__(self, "S_stacked", self.S.reshape(n * d, d))
        object.__setattr__(self, "D_stacked", self.D.reshape(n * d, d))
        attractors = np.vstack((np.zeros((1, d)), self.x))
        object.__setattr__(self, "Sx_attractor", np.einsum("kij,kj->ki", self.S, attractors))

    @property
    def dim(self) -> int:
        """State dimension d."""
        return int(self.S.shape[1])

    @property
    def n_components(self) -> int:
        """Number K of state-dependent components (beyond S^0, D^0)."""
        return int(self.S.shape[0] - 1)

    def to_dict(self) -> dict[str, list]:
        """JSON-ready nested lists."""
        return {"S": self.S.tolist(), "D": self.D.tolist(), "x": self.x.tolist(), "l": self.l.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "ImogicParams":
        """Inverse of ``to_dict``; missing keys are a ValueError naming them."""
        missing = [k for k in ("S", "D", "x", "l") if k not in data]
        if missing:
            raise ValueError(f"ImogicParams: missing fields {missing}, expected S, D, x, l")
        return cls(S=data["S"], D=data["D"], x=data["x"], l=data["l"])


def _per_component(name: str, value: ArrayLike, n: int) -> NDArray[np.float64]:
    """``value`` (a scalar or ``n`` values) as ``n`` positive finite floats."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name}: expected a positive number or {n} positive finite values, got {value!r}")
    return arr


@dataclass(frozen=True)
class ParamSpace:
    """The bijection phi <-> theta of thesis eq. 3.1 for ``dim``-dimensional states and
    ``n_components`` = K state-dependent components.

    ``stiffness_ref`` / ``damping_ref`` (scalar or K+1 values, N/m and N s/m in operational
    space), ``length_ref`` (scalar or K values) and ``attractor_scale`` (m) are the fixed
    positive references described in the module docstring.
    """

    dim: int
    n_components: int
    stiffness_ref: ArrayLike = 1.0
    damping_ref: ArrayLike = 1.0
    length_ref: ArrayLike = 1.0
    attractor_scale: float = 1.0
    _s_ref: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _d_ref: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _l_ref: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if int(self.dim) != self.dim or self.dim < 1:
            raise ValueError(f"dim: expected a positive integer, got {self.dim!r}")
        if int(self.n_components) != self.n_components or self.n_components < 0:
            raise ValueError(f"n_components: expected a non-negative integer, got {self.n_components!r}")
        n = self.n_components + 1
        object.__setattr__(self, "_s_ref", _per_component("stiffness_ref", self.stiffness_ref, n))
        object.__setattr__(self, "_d_ref", _per_component("damping_ref", self.damping_ref, n))
        object.__setattr__(self, "_l_ref", _per_component("length_ref", self.length_ref, self.n_components))
        if not (np.isfinite(self.attractor_scale) and self.attractor_scale > 0):
            raise ValueError(f"attractor_scale: expected a positive finite number, got {self.attractor_scale!r}")

    @property
    def n_chol(self) -> int:
        """Entries of one Cholesky block, d(d+1)/2."""
        return self.dim * (self.dim + 1) // 2

    @property
    def size(self) -> int:
        """Length of phi: (K+1) d(d+1) + K (d+1)."""
        return (self.n_components + 1) * 2 * self.n_chol + self.n_components * (self.dim + 1)

    def _tril_indices(self) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Lower-triangle indices in the column-major order of eq. 3.1."""
        cols, rows = np.triu_indices(self.dim)
        return rows, cols

    def _split(self, phi: ArrayLike) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        phi = _finite_array("phi", phi, (self.size,))
        n, c, d, K = self.n_components + 1, self.n_chol, self.dim, self.n_components
        chol = phi[: n * 2 * c].reshape(n, 2, c)
        x = phi[n * 2 * c : n * 2 * c + K * d].reshape(K, d)
        log_l = phi[n * 2 * c + K * d :]
        return chol[:, 0], chol[:, 1], x, log_l

    def _factor(self, blocks: NDArray) -> NDArray:
        """Lower-triangular factors (n, d, d) of eq. 3.1 from (n, d(d+1)/2) blocks."""
        rows, cols = self._tril_indices()
        L = np.zeros((blocks.shape[0], self.dim, self.dim))
        L[:, rows, cols] = blocks
        diag = np.arange(self.dim)
        L[:, diag, diag] = np.exp(L[:, diag, diag])
        return L

    def _unfactor(self, name: str, M: NDArray, ref: NDArray) -> NDArray:
        """Eq. 3.1 blocks (n, d(d+1)/2) of the symmetric positive-definite ``M / ref``."""
        if not np.allclose(M, np.swapaxes(M, 1, 2), rtol=1e-9, atol=1e-12 * max(1.0, np.abs(M).max())):
            raise ValueError(f"{name}: expected symmetric matrices")
        try:
            L = np.linalg.cholesky(M / ref[:, None, None])
        except np.linalg.LinAlgError:
            eig = np.linalg.eigvalsh(M).min(axis=1)
            raise ValueError(f"{name}: expected positive-definite matrices, smallest eigenvalues {eig.tolist()}") from None
        diag = np.arange(self.dim)
        L[:, diag, diag] = np.log(L[:, diag, diag])
        rows, cols = self._tril_indices()
        return L[:, rows, cols]

    def to_theta(self, phi: ArrayLike) -> ImogicParams:
        """theta = f(phi), thesis eq. 3.1: every result is a stable IMOGIC controller."""
        s, dmp, x, log_l = self._split(phi)
        Ls, Ld = self._factor(s), self._factor(dmp)
        S = self._s_ref[:, None, None] * Ls @ np.swapaxes(Ls, 1, 2)
        D = self._d_ref[:, None, None] * Ld @ np.swapaxes(Ld, 1, 2)
        return ImogicParams(S=S, D=D, x=self.attractor_scale * x, l=self._l_ref * np.exp(log_l))

    def to_phi(self, theta: ImogicParams) -> NDArray[np.float64]:
        """phi = f^-1(theta), the exact inverse of ``to_theta``."""
        n, d = self.n_components + 1, self.dim
        if theta.S.shape != (n, d, d):
            raise ValueError(f"theta.S: expected shape {(n, d, d)}, got {theta.S.shape}")
        if np.any(theta.l <= 0):
            raise ValueError(f"theta.l: expected positive values, got {theta.l.tolist()}")
        s = self._unfactor("theta.S", theta.S, self._s_ref)
        dmp = self._unfactor("theta.D", theta.D, self._d_ref)
        chol = np.stack([s, dmp], axis=1).reshape(-1)
        return np.concatenate([chol, (theta.x / self.attractor_scale).reshape(-1), np.log(theta.l / self._l_ref)])
