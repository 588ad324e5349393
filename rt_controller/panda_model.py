"""The Franka Panda's rigid-body model (Pinocchio), with the peg's tip as tool frame.

Built from the robot file's model (``robots/panda.toml``: example-robot-data's ``panda.urdf``);
its locked joints (the fingers) are fixed at zero (their links stay as payload), the peg is
appended to the flange's joint at the flange, and the frame ``civic_tool`` marks the peg's tip.
``PandaModel.update`` computes,
once per tick, everything the torque law needs (thesis eq. 2.5 terms and the Jacobian).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from robots import ModelSpec, load_robot

TOOL_FRAME = "civic_tool"
PANDA_READY_Q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785398163])


@dataclass(frozen=True)
class TickKinematics:
    """Model terms at one ``(q, dq)``, world frame.

    ``position`` (3,) and ``rotation`` (3, 3) of the tool frame; ``twist`` (6,) its linear and
    angular velocity; ``jacobian`` (6, 7) mapping dq to that twist (LOCAL_WORLD_ALIGNED);
    ``mass`` (7, 7) the joint-space mass matrix M(q); ``nle`` (7,) C(q, dq) dq + g(q);
    ``gravity`` (7,) g(q).
    """

    position: NDArray[np.float64]
    rotation: NDArray[np.float64]
    twist: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    mass: NDArray[np.float64]
    nle: NDArray[np.float64]
    gravity: NDArray[np.float64]


class PandaModel:
    """Pinocchio model of a URDF robot carrying its peg (``spec``: the robot file's ``[model]``;
    default the Panda's)."""

    def __init__(self, spec: ModelSpec | None = None) -> None:
        spec = spec or load_robot("panda").model
        peg = spec.tool
        full = pin.buildModelFromUrdf(str(spec.urdf_path()))
        locked = [full.getJointId(name) for name in spec.locked_joints]
        model = pin.buildReducedModel(full, locked, pin.neutral(full))
        if not model.existFrame(spec.flange_frame):
            raise ValueError(f"model.flange_frame: expected a frame of {spec.urdf_file}, got {spec.flange_frame!r}")
        flange = model.frames[model.getFrameId(spec.flange_frame)]
        joint = flange.parentJoint
        peg_placement = flange.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, peg.center_offset]))
        inertia = pin.Inertia(peg.mass, np.zeros(3), np.diag(peg.inertia_diagonal()))
        model.appendBodyToJoint(joint, inertia, peg_placement)
        tip = flange.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, peg.tip_offset]))
        self.tool_frame_id = model.addFrame(pin.Frame(TOOL_FRAME, joint, flange.parentFrame, tip, pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()
        self.peg = peg
        self.nq = model.nq
        self.lower = model.lowerPositionLimit.copy()
        self.upper = model.upperPositionLimit.copy()
        self.velocity_limit = model.velocityLimit.copy()
        self.effort_limit = model.effortLimit.copy()
        self._upper_triangle = np.triu(np.ones((self.nq, self.nq), dtype=bool))

    def _check(self, name: str, value: ArrayLike) -> NDArray[np.float64]:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (self.nq,):
            raise ValueError(f"{name}: expected shape ({self.nq},), got {arr.shape}")
        return arr

    def update(self, q: ArrayLike, dq: ArrayLike) -> TickKinematics:
        """All model terms at ``(q, dq)``: one ``computeAllTerms`` plus the tool frame."""
        q = self._check("q", q)
        dq = self._check("dq", dq)
        model, data = self.model, self.data
        pin.computeAllTerms(model, data, q, dq)
        pin.updateFramePlacement(model, data, self.tool_frame_id)
        J = pin.getFrameJacobian(model, data, self.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
        M = np.where(self._upper_triangle, data.M, data.M.T)  # computeAllTerms fills the upper triangle
        g = pin.computeGeneralizedGravity(model, data, q)
        pose = data.oMf[self.tool_frame_id]
        return TickKinematics(
            position=pose.translation.copy(),
            rotation=pose.rotation.copy(),
            twist=J @ dq,
            jacobian=J,
            mass=M,
            nle=data.nle.copy(),
            gravity=g.copy(),
        )

    def tool_pose(self, q: ArrayLike) -> pin.SE3:
        """Forward kinematics of the tool frame at ``q``."""
        q = self._check("q", q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tool_frame_id].copy()

    def forward_dynamics(self, q: ArrayLike, dq: ArrayLike, tau: ArrayLike) -> NDArray[np.float64]:
        """Joint accelerations under ``tau`` (articulated-body algorithm)."""
        return pin.aba(self.model, self.data, self._check("q", q), self._check("dq", dq), self._check("tau", tau)).copy()

    def kinetic_energy(self, q: ArrayLike, dq: ArrayLike) -> float:
        """``1/2 dq^T M(q) dq``."""
        return float(pin.computeKineticEnergy(self.model, self.data, self._check("q", q), self._check("dq", dq)))
