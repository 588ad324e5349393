"""The compact learned parameterisation: what the learner searches, and how it becomes a
stable IMOGIC controller through the transformation of thesis eq. 3.1.

The thesis budget (10 rollouts per iteration) cannot support a Gaussian over every entry of
eq. 3.1 with a mean weight per feature, so the learner searches three numbers per context:

    z = (log k0 / k0_ref,  log s1 / s1_ref,  log l1 / l1_ref)

- ``S^0 = k0 I``: the always-active stiffness, which sets the stiffness near the goal;
- ``S^1 = s1 I`` with its attractor at the goal (``x^1 = 0``) and length scale ``l1``: the
  state-dependent component. Its weight ``omega = alpha exp(-l1 alpha^2 / 4)`` with
  ``alpha = s1 |x|^2`` is zero at the goal and grows with the distance (up to ``alpha ~ sqrt(2 / l1)``),
  so the stiffness ``S_bar = (k0 + omega s1) I`` is high in free space and ``k0`` near the hole
  (thesis Fig. 4.4);
- damping derived: ``D^k = 2 zeta sqrt(m s_k) I`` for each component (``m`` the task's
  effective mass).

``z`` maps to the eq. 3.1 vector ``phi`` (through ``ParamSpace.to_phi`` of the isotropic gains:
diagonal Cholesky entries ``log(s) / 2``, off-diagonals zero), and ``to_theta`` maps that back
through the bijection, so every sample is a globally asymptotically stable controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots import load_robot
from rt_controller.params import ImogicParams, ParamSpace
from sim_backend.tasks import TASKS

NAMES = ("log_k0", "log_s1", "log_l1")


@dataclass(frozen=True)
class ImpedanceFamily:
    """Maps the learned ``z`` (3,) to ``phi`` and ``theta`` for a ``dim``-dimensional state."""

    dim: int
    k0_ref: float
    s1_ref: float
    l1_ref: float
    mass: float
    damping_ratio: float = 1.0

    @property
    def space(self) -> ParamSpace:
        """The eq. 3.1 space (K = 1) the family lives in; its references are 1 N/m, 1 N s/m, 1."""
        return ParamSpace(self.dim, 1)

    @property
    def size(self) -> int:
        """Length of ``z``."""
        return len(NAMES)

    def gains(self, z: ArrayLike) -> tuple[float, float, float]:
        """``(k0, s1, l1)`` of ``z``."""
        z = np.asarray(z, dtype=float)
        if z.shape != (self.size,) or not np.all(np.isfinite(z)):
            raise ValueError(f"z: expected {self.size} finite values {NAMES}, got {z.tolist() if z.ndim else z}")
        return (self.k0_ref * float(np.exp(z[0])), self.s1_ref * float(np.exp(z[1])), self.l1_ref * float(np.exp(z[2])))

    def to_phi(self, z: ArrayLike) -> NDArray[np.float64]:
        """The eq. 3.1 vector ``phi`` of ``z``: the inverse map of the isotropic gains ``z`` names."""
        k0, s1, l1 = self.gains(z)
        eye = np.eye(self.dim)
        damping = 2.0 * self.damping_ratio * np.sqrt(self.mass * np.array([k0, s1]))
        gains = ImogicParams(S=np.stack((k0 * eye, s1 * eye)), D=damping[:, None, None] * eye,
                             x=np.zeros((1, self.dim)), l=[l1])
        return self.space.to_phi(gains)

    def to_theta(self, z: ArrayLike) -> ImogicParams:
        """The stable IMOGIC parameters of ``z``."""
        return self.space.to_theta(self.to_phi(z))


def _family(task: str) -> ImpedanceFamily:
    """The family of ``task`` on its robot: references from the robot file's
    ``[tasks.<task>.family]``, chosen so that z = 0 is a mid-range controller of the task's landscape."""
    poses = load_robot(TASKS[task].robot).task(task)
    ref = poses.family
    return ImpedanceFamily(dim=poses.goal_position.shape[0], k0_ref=ref.k0_ref, s1_ref=ref.s1_ref, l1_ref=ref.l1_ref,
                           mass=ref.mass)


FAMILIES = {task: _family(task) for task in TASKS}


def family_for(task: str) -> ImpedanceFamily:
    """The learned parameterisation of ``task``."""
    try:
        return FAMILIES[task]
    except KeyError:
        raise ValueError(f"task: expected one of {sorted(FAMILIES)}, got {task!r}") from None
