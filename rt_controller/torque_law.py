"""Torque laws that put the IMOGIC force on a robot.

``CartesianImogicLaw`` (the Panda): operational-space IMOGIC (thesis 2.3.1) on the tool's
translation in the goal frame, a fixed-gain impedance on its orientation, damping in the
Jacobian's null space, and compensation from Pinocchio:

    tau = J^T [R_g f(x, xdot); -k_o R_g log(R_g^T R) - d_o omega] - d_n N dq - d_j dq + h

with ``x = R_g^T (p - p_g)``, ``N = I - J^T (J J^T + lambda^2 I)^-1 J`` and ``h`` the
nonlinear effects ``C(q, dq) dq + g(q)`` (``compensation="nle"``, the default, as franka_ros's
impedance controllers do) or gravity alone (``compensation="gravity"``). With gravity
compensation the closed loop is passive with storage
``1/2 dq^T M dq + V_pot(x) + 1/2 k_o |log(R_g^T R)|^2`` (thesis 2.3.2, with the orientation
spring added): its derivative is ``-xdot^T D_bar xdot - d_o |omega|^2 - d_n dq^T N dq <= 0``.
Compensating the Coriolis term adds ``1/2 dq^T Mdot dq`` to that derivative, which has no
sign; at the speeds of an insertion it is small against the damping, but the guarantee of
thesis 2.3.2 is the gravity-compensated one.

Who adds ``g(q)`` is a property of the backend (``hal.Backend.compensates_gravity``): on MuJoCo and
CAN motors nobody else does, so ``h`` is in the command; under franka_ros2 libfranka adds ``g(q)``
to every command itself, and with ``robot_compensates_gravity`` the law commands ``... + h - g``
(Coriolis only with ``"nle"``, nothing with ``"gravity"``): the torque at the joints, the command
plus the robot's ``g(q)``, is the same closed loop. The joint damping ``d_j`` (per joint) slows the
light wrist joints, which the operational-space force alone accelerates past their speed
limits; like every damping term it only removes energy.

``JointImogicLaw`` (the planar task): IMOGIC directly on joint positions, ``tau = f(q - q_g, dq) + g``.

``torque`` and ``storage`` run the compiled kernels of ``rt_controller.kernels`` (the 1 kHz
path); ``reference_torque`` and ``reference_storage`` are the numpy reference they are tested
against.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

from rt_controller import imogic, kernels
from rt_controller.panda_model import TickKinematics
from rt_controller.params import ImogicParams

Compensation = Literal["nle", "gravity"]


@dataclass(frozen=True)
class Goal:
    """The goal pose of the tool frame: the origin of the IMOGIC state."""

    position: NDArray[np.float64]
    rotation: NDArray[np.float64]

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=float)
        R = np.asarray(self.rotation, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"goal.position: expected 3 finite values, got {self.position!r}")
        if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError(f"goal.rotation: expected a 3x3 rotation matrix, got {self.rotation!r}")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "rotation", R)


@dataclass(frozen=True)
class CartesianGains:
    """Fixed gains of the Panda torque law: orientation stiffness ``k_o`` (N m/rad) and
    damping ``d_o`` (N m s/rad), null-space damping ``d_n`` (N m s/rad), joint damping ``d_j``
    (N m s/rad, seven values) and the damped pseudo-inverse's ``lambda`` (dimensionless)."""

    orientation_stiffness: float = 30.0
    orientation_damping: float = 2.0
    nullspace_damping: float = 0.5
    joint_damping: tuple[float, ...] = (0.0,) * 7
    singularity_damping: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("orientation_stiffness", "orientation_damping", "nullspace_damping", "singularity_damping"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a non-negative finite number, got {value!r}")
        d = np.asarray(self.joint_damping, dtype=float)
        if d.shape != (7,) or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise ValueError(f"joint_damping: expected 7 non-negative finite numbers, got {self.joint_damping!r}")


class CartesianImogicLaw:
    """Operational-space IMOGIC for the Panda's translation (see the module docstring)."""

    def __init__(self, goal: Goal, gains: CartesianGains = CartesianGains(), compensation: Compensation = "nle",
                 robot_compensates_gravity: bool = False) -> None:
        if compensation not in ("nle", "gravity"):
            raise ValueError(f"compensation: expected 'nle' or 'gravity', got {compensation!r}")
        self.goal = goal
        self.gains = gains
        self.compensation = compensation
        self.robot_compensates_gravity = bool(robot_compensates_gravity)
        self._lambda2_eye = gains.singularity_damping**2 * np.eye(6)
        self._joint_damping = np.asarray(gains.joint_damping, dtype=float)
        self._gains = np.array([gains.orientation_stiffness, gains.orientation_damping, gains.nullspace_damping,
                                gains.singularity_damping**2])
        self._weights = np.empty(1)  # the kernels' K+1 component weights, grown to the largest K seen

    def state(self, kin: TickKinematics) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The IMOGIC state ``(x, xdot)``: the tool's position and velocity in the goal frame."""
        Rg_T = self.goal.rotation.T
        return Rg_T @ (kin.position - self.goal.position), Rg_T @ kin.twist[:3]

    def orientation_error(self, kin: TickKinematics) -> NDArray[np.float64]:
        """``log(R_g^T R)``: the tool's rotation from the goal, as a rotation vector in the tool frame."""
        return pin.log3(self.goal.rotation.T @ kin.rotation)

    def wrench(self, theta: ImogicParams, kin: TickKinematics) -> NDArray[np.float64]:
        """The commanded world-frame wrench ``[F; m]`` at the tool frame."""
        x, xdot = self.state(kin)
        F = self.goal.rotation @ imogic.force(theta, x, xdot)
        m = -self.gains.orientation_stiffness * (self.goal.rotation @ self.orientation_error(kin))
        m -= self.gains.orientation_damping * kin.twist[3:]
        return np.concatenate((F, m))

    def _scratch(self, theta: ImogicParams) -> NDArray[np.float64]:
        if self._weights.shape[0] < theta.S.shape[0]:
            self._weights = np.empty(theta.S.shape[0])
        return self._weights

    def torque(self, theta: ImogicParams, kin: TickKinematics, dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint torques to command for ``theta`` at the state summarised by ``kin`` with velocities
        ``dq`` (float64, shape (7,)), without ``g(q)`` where the robot adds it: one call of the
        compiled ``kernels.cartesian_torque``."""
        tau = np.empty(dq.shape[0])
        h = kin.nle if self.compensation == "nle" else kin.gravity
        goal = self.goal
        kernels.cartesian_torque(theta.S, theta.D, theta.Sx_attractor, theta.l, kin.position, kin.rotation,
                                 kin.jacobian, dq, h, kin.gravity, self.robot_compensates_gravity, goal.position,
                                 goal.rotation, self._gains, self._joint_damping, self._scratch(theta), tau)
        return tau

    def reference_torque(self, theta: ImogicParams, kin: TickKinematics, dq: ArrayLike) -> NDArray[np.float64]:
        """``torque`` in numpy: the reference implementation."""
        J = kin.jacobian
        dq = np.asarray(dq, dtype=float)
        _, task_dq, info = lapack.dposv(J @ J.T + self._lambda2_eye, J @ dq)  # Cholesky solve, SPD by the damping
        if info != 0:
            raise np.linalg.LinAlgError(f"J J^T + lambda^2 I: not positive definite (LAPACK info {info})")
        null_dq = dq - J.T @ task_dq
        h = kin.nle if self.compensation == "nle" else kin.gravity
        tau = J.T @ self.wrench(theta, kin) - self.gains.nullspace_damping * null_dq - self._joint_damping * dq + h
        return tau - kin.gravity if self.robot_compensates_gravity else tau

    def storage(self, theta: ImogicParams, kin: TickKinematics) -> float:
        """The potential part of the passivity storage: ``V_pot(x) + 1/2 k_o |log(R_g^T R)|^2`` (compiled)."""
        return kernels.cartesian_storage(theta.S, theta.Sx_attractor, theta.l, kin.position, kin.rotation,
                                         self.goal.position, self.goal.rotation, self.gains.orientation_stiffness)

    def reference_storage(self, theta: ImogicParams, kin: TickKinematics) -> float:
        """``storage`` in numpy: the reference implementation."""
        x, _ = self.state(kin)
        e = self.orientation_error(kin)
        return imogic.potential(theta, x) + 0.5 * self.gains.orientation_stiffness * float(e @ e)


class JointImogicLaw:
    """IMOGIC in joint space: ``tau = f(q - q_goal, dq) + g(q)`` (thesis 2.3.1, 2.3.2)."""

    def __init__(self, goal: ArrayLike) -> None:
        self.goal = np.asarray(goal, dtype=float)
        if self.goal.ndim != 1 or not np.all(np.isfinite(self.goal)):
            raise ValueError(f"goal: expected a finite vector, got {goal!r}")

        self._weights = np.empty(1)

    def torque(self, theta: ImogicParams, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint forces or torques at ``(q, dq)`` (float64, the goal's shape): the compiled
        ``kernels.joint_torque``."""
        if q.shape != self.goal.shape:
            raise ValueError(f"q: expected shape {self.goal.shape}, got {q.shape}")
        if self._weights.shape[0] < theta.S.shape[0]:
            self._weights = np.empty(theta.S.shape[0])
        tau = np.empty(q.shape[0])
        kernels.joint_torque(theta.S, theta.D, theta.Sx_attractor, theta.l, q, self.goal, dq, self._weights, tau)
        return tau

    def reference_torque(self, theta: ImogicParams, q: ArrayLike, dq: ArrayLike,
                         gravity: ArrayLike | None = None) -> NDArray[np.float64]:
        """Joint forces or torques at ``(q, dq)`` in numpy (the reference); ``gravity`` the generalised gravity, if any."""
        q = np.asarray(q, dtype=float)
        if q.shape != self.goal.shape:
            raise ValueError(f"q: expected shape {self.goal.shape}, got {q.shape}")
        tau = imogic.force(theta, q - self.goal, dq)
        return tau if gravity is None else tau + np.asarray(gravity, dtype=float)
