"""What the learner searches: a linear subspace of thesis eq. 3.1's ``phi``, mapped to a stable
IMOGIC controller whose gains lie within the robot's configured bounds by construction.

A family maps the learned vector ``z`` to eq. 3.1's auxiliary vector (K = 1 component)

    phi = phi_ref + B z

and ``phi`` to the controller through ``ParamSpace.to_theta`` (eq. 3.1: every ``S^k``, ``D^k``
symmetric positive definite, ``l^k > 0``) followed by the bound map of every gain matrix

    P  ->  b P (P + b I)^-1      (eigenvalues lambda -> b lambda / (lambda + b) in (0, b))

with ``b`` the robot's ``stiffness_max`` for ``S^k`` and ``damping_max`` for ``D^k``; likewise
``l -> l_min + (l_max - l_min) l / (l + l_max - l_min)`` keeps ``l^k`` within the robot's
``[length_scale_min, length_scale_max]`` and ``x -> r tanh(|x| / r) x / |x|`` keeps the attractor
within ``attractor_distance_max`` ``r`` of the goal. Each is a bijection (of the positive-definite
cone onto the matrices below ``b I``, of the positive reals onto the interval, of space onto the
ball) and ~identity for values well inside the bounds, so the composed map still reaches every
admissible controller, every sample is globally asymptotically stable (thesis 2.3.2) and none
can be refused by the gateway's bounds check (robots/<robot>.toml ``[limits]``).

``phi_ref`` is the initial controller: ``S^0 = k0 I`` (the stiffness near the goal, where the
state-dependent weight vanishes), ``D^0`` critically damped for the task's effective mass,
``S^1 = s1 I`` with its attractor at the goal and length scale ``l1`` (weight
``omega = alpha exp(-l1 alpha^2 / 4)``, ``alpha = x^T S^1 (x - 2 x^1)``: zero at the goal, growing
with the distance, so stiff in free space and ``k0`` near the hole, thesis Fig. 4.4), ``D^1``.

``B`` says what is learned. ``full``: every entry of ``phi`` (2D: 15, Panda: 28; training's
default, ``TrainConfig.family``). ``reduced`` (9 on both tasks; ``family_for``'s default) ties
entries, and keeps every kind of parameter the thesis learns:

- ``S^0``'s Cholesky factor with one off-diagonal entry (anisotropic: the axial and lateral
  stiffness differ and the principal axes may tilt in the plane of the approach);
- the damping ratio ``zeta`` of ``D^0`` and the damping scale of ``D^1`` (learned damping):
  ``D^0 = 2 zeta sqrt(m) (S^0)^(1/2)``, so ``D^0`` has that ratio along every principal axis of
  ``S^0`` whatever the stiffness, and ``zeta = exp(a tanh(z / a))`` stays within ``(1 / r, r)``,
  ``r = damping_ratio_max`` (2.5; ``a = log r``; unbounded, the learner drove ratios to
  0.05-0.2, whose overshoot crashed the 2-D peg into the slot floor and tripped the Panda's
  velocity limit). ``reduced_free_damping``, kept for the ablation, learns a scale of ``D^0``
  that stays put when ``S^0`` moves (softening ``S^0`` overdamps it);
- the scale of ``S^1``, its attractor ``x^1`` in the plane of the approach, and ``l^1``.

Columns of ``B`` are scaled so that a unit of ``z`` is one e-fold of a gain (a Cholesky diagonal
entry moves by 1/2), one ``attractor_scale`` of the attractor, one e-fold of ``l``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from numbers import Real

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots import load_robot
from rt_controller.params import ImogicParams, ParamSpace
from tasks import SearchSpec, TaskSpec, load_task

VARIANTS = ("reduced", "full", "reduced_free_damping")


def bound_gains(P: NDArray, bound: float) -> NDArray[np.float64]:
    """``b P (P + b I)^-1`` of each symmetric positive-definite ``P`` (..., d, d): eigenvalues in (0, b)."""
    lam, V = np.linalg.eigh(P)
    return (V * (bound * lam / (lam + bound))[..., None, :]) @ np.swapaxes(V, -1, -2)


def _bound_length(l: NDArray, low: float, high: float) -> NDArray[np.float64]:
    return low + (high - low) * l / (l + high - low)


def _unbound_length(l: NDArray, low: float, high: float) -> NDArray[np.float64]:
    u = np.asarray(l, dtype=float) - low
    if np.any(u <= 0) or np.any(u >= high - low):
        raise ValueError(f"l: expected values in ({low:g}, {high:g}), got {np.ravel(l).tolist()}")
    return (high - low) * u / (high - low - u)


def _bound_attractor(x: NDArray, radius: float) -> NDArray[np.float64]:
    r = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(r > 0, radius * np.tanh(r / radius) * x / np.where(r > 0, r, 1.0), 0.0)


def _unbound_attractor(x: NDArray, radius: float) -> NDArray[np.float64]:
    r = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(r >= radius):
        raise ValueError(f"x: expected attractors within {radius:g} of the goal, got {np.ravel(x).tolist()}")
    return np.where(r > 0, radius * np.arctanh(r / radius) * x / np.where(r > 0, r, 1.0), 0.0)


def unbound_gains(S: NDArray, bound: float) -> NDArray[np.float64]:
    """The inverse of ``bound_gains``; ``S``'s eigenvalues must lie in (0, b)."""
    lam, V = np.linalg.eigh(S)
    if np.any(lam <= 0) or np.any(lam >= bound):
        raise ValueError(f"gains: expected eigenvalues in (0, {bound:g}), got {lam.ravel().tolist()}")
    return (V * (bound * lam / (bound - lam))[..., None, :]) @ np.swapaxes(V, -1, -2)


@dataclass(frozen=True)
class ImpedanceFamily:
    """``z`` (``size``,) -> ``phi`` -> bounded stable ``ImogicParams``; ``names`` label ``z``."""

    space: ParamSpace
    phi_ref: NDArray[np.float64]
    basis: NDArray[np.float64]
    names: tuple[str, ...]
    stiffness_max: float
    damping_max: float
    length_min: float
    length_max: float
    attractor_max: float
    mass: float
    variant: str = "reduced"
    ratio_index: int | None = None
    ratio_limit: float = 1.0
    _basis_pinv: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_basis_pinv", np.linalg.pinv(self.basis))

    @property
    def dim(self) -> int:
        """State dimension."""
        return self.space.dim

    @property
    def size(self) -> int:
        """Length of ``z``."""
        return self.basis.shape[1]

    def _check(self, z: ArrayLike) -> NDArray[np.float64]:
        z = np.asarray(z, dtype=float)
        if z.shape != (self.size,) or not np.all(np.isfinite(z)):
            raise ValueError(f"z: expected {self.size} finite values {self.names}, got shape {z.shape}")
        return z

    def to_phi(self, z: ArrayLike) -> NDArray[np.float64]:
        """Eq. 3.1's ``phi = phi_ref + B z`` (a family with a damping ratio sets ``D^0`` in ``to_theta``)."""
        return self.phi_ref + self.basis @ self._check(z)

    def damping_ratio(self, z: ArrayLike) -> float:
        """``D^0``'s damping ratio of ``z`` in a family that learns it: ``exp(a tanh(z_r / a))``,
        ``a = ratio_limit``, so within ``(exp(-a), exp(a))``."""
        return float(np.exp(self.ratio_limit * np.tanh(self._check(z)[self.ratio_index] / self.ratio_limit)))

    def to_theta(self, z: ArrayLike) -> ImogicParams:
        """The stable, bounded IMOGIC parameters of ``z``; with a learned damping ratio ``zeta``,
        ``D^0 = 2 zeta sqrt(m) (S^0)^(1/2)``: that ratio along every principal axis of ``S^0``."""
        theta = self._bound(self.space.to_theta(self.to_phi(z)))
        if self.ratio_index is None:
            return theta
        lam, V = np.linalg.eigh(theta.S[0])
        D = theta.D.copy()
        D[0] = (V * (2.0 * self.damping_ratio(z) * np.sqrt(self.mass * lam))) @ V.T
        return replace(theta, D=D)

    def _bound(self, raw: ImogicParams) -> ImogicParams:
        return ImogicParams(S=bound_gains(raw.S, self.stiffness_max), D=bound_gains(raw.D, self.damping_max),
                            x=_bound_attractor(raw.x, self.attractor_max),
                            l=_bound_length(raw.l, self.length_min, self.length_max))

    def _unbound(self, theta: ImogicParams) -> ImogicParams:
        return ImogicParams(S=unbound_gains(theta.S, self.stiffness_max), D=unbound_gains(theta.D, self.damping_max),
                            x=_unbound_attractor(theta.x, self.attractor_max),
                            l=_unbound_length(theta.l, self.length_min, self.length_max))

    def to_z(self, theta: ImogicParams) -> NDArray[np.float64]:
        """The ``z`` whose controller is ``theta`` (exact when ``theta`` lies in the family's subspace)."""
        z = self._basis_pinv @ (self.space.to_phi(self._unbound(theta)) - self.phi_ref)
        if self.ratio_index is not None:  # B has no D^0 rows then: the ratio is read off D^0 and S^0
            lam, V = np.linalg.eigh(theta.S[0])
            zeta = np.mean(np.einsum("ji,jk,ki->i", V, theta.D[0], V) / (2.0 * np.sqrt(self.mass * lam)))
            bounded = np.log(zeta) / self.ratio_limit
            if not -1.0 < bounded < 1.0:
                raise ValueError(f"theta: D^0's damping ratio {zeta:.3g} is outside the family's "
                                 f"({np.exp(-self.ratio_limit):.2f}, {np.exp(self.ratio_limit):.2f})")
            z[self.ratio_index] = self.ratio_limit * np.arctanh(bounded)
        return z

    def gains(self, z: ArrayLike) -> tuple[float, float, float]:
        """``(k0, s1, l1)`` of ``z``: the largest eigenvalues of ``S^0`` and ``S^1`` (N/m) and ``l^1``."""
        theta = self.to_theta(z)
        return (float(np.linalg.eigvalsh(theta.S[0])[-1]), float(np.linalg.eigvalsh(theta.S[1])[-1]), float(theta.l[0]))

    def summary(self, z: ArrayLike) -> dict:
        """Readable gains of ``z``: eigenvalues of ``S^0`` (N/m), ``S^0`` itself, the damping ratio
        of ``D^0`` against ``S^0`` along its axes, ``s1`` (largest eigenvalue of ``S^1``), ``d1``, ``x1``, ``l1``."""
        theta = self.to_theta(z)
        lam, V = np.linalg.eigh(theta.S[0])
        d_axes = np.einsum("ji,jk,ki->i", V, theta.D[0], V)
        mass = self.mass
        return {"k0_eig": lam.tolist(), "S0": theta.S[0].tolist(),
                "zeta0": (d_axes / (2.0 * np.sqrt(mass * lam))).tolist(),
                "s1": float(np.linalg.eigvalsh(theta.S[1])[-1]), "d1": float(np.linalg.eigvalsh(theta.D[1])[-1]),
                "x1": theta.x[0].tolist(), "l1": float(theta.l[0])}


def _chol_index(dim: int, row: int, col: int) -> int:
    """Position of the factor's entry (row, col) in an eq. 3.1 Cholesky block (column-major lower triangle)."""
    cols, rows = np.triu_indices(dim)
    return int(np.flatnonzero((rows == row) & (cols == col))[0])


def _basis(space: ParamSpace, ref: SearchSpec, variant: str) -> tuple[NDArray, tuple[str, ...]]:
    """``B`` and the names of ``z``'s entries (see the module docstring)."""
    d, c = space.dim, space.n_chol
    blocks = {"S0": 0, "D0": c, "S1": 2 * c, "D1": 3 * c}
    x_at, l_at = 4 * c, 4 * c + d
    diag = [_chol_index(d, i, i) for i in range(d)]
    lat, ax = ref.approach_axes
    columns: list[tuple[str, dict[int, float]]] = []
    if variant == "full":
        cols, rows = np.triu_indices(d)
        for block, start in blocks.items():
            for j, (r, cc) in enumerate(zip(rows, cols)):
                kind = "log" if r == cc else "off"
                columns.append((f"{block}_{kind}{r}{cc}", {start + j: 0.5}))
        columns += [(f"x1_{i}", {x_at + i: 1.0}) for i in range(d)]
    elif variant in ("reduced", "reduced_free_damping"):
        lateral = [i for i in range(d) if i != ax]
        columns.append(("S0_log_lateral", {blocks["S0"] + diag[i]: 0.5 for i in lateral}))
        columns.append(("S0_log_axial", {blocks["S0"] + diag[ax]: 0.5}))
        columns.append(("S0_tilt", {blocks["S0"] + _chol_index(d, max(lat, ax), min(lat, ax)): 0.5}))
        # reduced: D0's entry is its damping ratio, applied in to_theta (no D^0 rows in B)
        columns.append(("D0_log_scale", {} if variant == "reduced" else {blocks["D0"] + i: 0.5 for i in diag}))
        for block in ("S1", "D1"):
            columns.append((f"{block}_log_scale", {blocks[block] + i: 0.5 for i in diag}))
        columns += [(f"x1_{i}", {x_at + i: 1.0}) for i in (lat, ax)]
    else:
        raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    columns.append(("log_l1", {l_at: 1.0}))
    B = np.zeros((space.size, len(columns)))
    for j, (_, entries) in enumerate(columns):
        for i, value in entries.items():
            B[i, j] = value
    return B, tuple(name for name, _ in columns)


def family_for(task: str | TaskSpec, variant: str = "full", k0: float | None = None) -> ImpedanceFamily:
    """The learned family of ``task`` (a name, a task file or a ``TaskSpec``: its ``[search]``) on its
    robot (the references of ``z = 0`` in the robot file's ``[tasks.<poses>.family]``); ``variant``
    one of ``VARIANTS`` (training's default, ``full``, is every entry of eq. 3.1's phi); ``k0``
    (N/m) replaces the reference stiffness near the goal of the initial controller (a cold start
    is a small ``k0``)."""
    spec = load_task(task)
    scales = spec.search
    robot = load_robot(spec.robot)
    limits, ref = robot.limits, robot.task(spec.poses).family
    dim = robot.task(spec.poses).goal_position.shape[0]
    if max(scales.approach_axes) >= dim:
        raise ValueError(f"{spec.path}: search.approach_axes: expected axes of the {dim}-D goal frame, "
                         f"got {list(scales.approach_axes)}")
    k0 = ref.k0_ref if k0 is None else k0
    if isinstance(k0, bool) or not isinstance(k0, Real) or not 0 < k0 < limits.stiffness_max:  # "500", true: no
        raise ValueError(f"k0: expected a stiffness in (0, {limits.stiffness_max:g}) N/m, got {k0!r:.40}")
    k0 = float(k0)
    space = ParamSpace(dim, 1, stiffness_ref=(ref.k0_ref, ref.s1_ref),
                       damping_ref=(2.0 * np.sqrt(ref.mass * ref.k0_ref), scales.d1), length_ref=ref.l1_ref,
                       attractor_scale=scales.attractor_scale)
    eye = np.eye(dim)
    initial = ImogicParams(S=np.stack((k0 * eye, ref.s1_ref * eye)),
                           D=np.stack((2.0 * np.sqrt(ref.mass * k0) * eye, scales.d1 * eye)),
                           x=np.zeros((1, dim)), l=[ref.l1_ref])
    basis, names = _basis(space, scales, variant)
    family = ImpedanceFamily(space=space, phi_ref=np.zeros(space.size), basis=basis, names=names,
                             stiffness_max=limits.stiffness_max, damping_max=limits.damping_max,
                             length_min=limits.length_scale_min, length_max=limits.length_scale_max,
                             attractor_max=limits.attractor_distance_max, mass=ref.mass, variant=variant)
    if variant == "reduced":
        if 2.0 * scales.damping_ratio_max * np.sqrt(ref.mass * limits.stiffness_max) >= limits.damping_max:
            raise ValueError(f"damping_ratio_max: {scales.damping_ratio_max:g} times critical damping at stiffness_max "
                             f"exceeds damping_max {limits.damping_max:g} of {robot.name}")
        family = replace(family, ratio_index=names.index("D0_log_scale"), ratio_limit=float(np.log(scales.damping_ratio_max)))
    return replace(family, phi_ref=space.to_phi(family._unbound(initial)))
