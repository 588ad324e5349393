"""The InsertionPanda scene (thesis 4.1, Fig. 4.1b), built in code with ``mujoco.MjSpec``.

The Panda is example-robot-data's URDF and collision meshes, the same file Pinocchio loads,
so masses and inertias agree; the finger joints are removed (the fingers stay as payload, as
in ``rt_controller.panda_model``), the seven arm joints get torque actuators, and the peg of
``sim_backend.robot_assets.PegSpec`` is fixed at the flange. On a table in front of the robot
sits a 3-D version of the friction-sensitive slot of ``sim_backend.slot``, its insertion axis
vertical. The tool frame's goal is the peg's tip on the slot's floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim_backend.robot_assets import (
    PANDA_ARM_JOINTS,
    PANDA_FINGER_JOINTS,
    PegSpec,
    example_robot_data_root,
    panda_urdf_path,
)
from sim_backend.slot import LOW_FRICTION, SlotDesign, add_slot

PEG_GEOM = "peg"
FLANGE_OFFSET = 0.107  # panda_joint8: link7 -> flange (panda_link8), m
# Tool 20 mm beside and 40 mm above the goal, peg pointing down with its faces aligned to the
# slot walls (damped least-squares IK on the Pinocchio model; tests check the offset).
START_Q = (0.0, -0.211, 0.0, -2.5303, 0.0, 2.3193, 0.0)
START_OFFSET = (0.02, 0.0, 0.04)


@dataclass(frozen=True)
class InsertionPandaDesign:
    """The Panda task: peg, slot (sized to the peg), the slot's position on the table (m) and
    the step (s). ``start_q`` is the joint configuration an episode starts from, above the
    table and laterally away from the slot."""

    peg: PegSpec = field(default_factory=PegSpec)
    slot: SlotDesign | None = None
    slot_position: tuple[float, float, float] = (0.42, 0.0, 0.16)
    start_q: tuple[float, ...] = START_Q
    timestep: float = 1e-3

    @property
    def slot_design(self) -> SlotDesign:
        """The slot, its width matched to the peg unless given."""
        return self.slot or SlotDesign(peg_half=self.peg.half_size[0], depth=0.03, half_thickness=0.03,
                                       wall_stiffness=1000.0, wall_preload=0.003)

    @property
    def goal_position(self) -> np.ndarray:
        """World position of the seated peg's tip: the centre of the slot's floor."""
        return np.asarray(self.slot_position) + np.array([0.0, 0.0, self.slot_design.floor_y])


def _panda_spec() -> mujoco.MjSpec:
    urdf = panda_urdf_path().read_text().replace("package://example-robot-data/robots/panda_description/meshes/", "")
    spec = mujoco.MjSpec.from_string(urdf)
    spec.meshdir = str(example_robot_data_root() / "robots" / "panda_description" / "meshes")
    for equality in list(spec.equalities):  # the URDF's finger mimic joint
        spec.delete(equality)
    for name in PANDA_FINGER_JOINTS:
        spec.delete(spec.joint(name))
    return spec


def build_insertion_panda_spec(design: InsertionPandaDesign = InsertionPandaDesign()) -> mujoco.MjSpec:
    """The InsertionPanda scene as an ``MjSpec``; compile it with ``.compile()``."""
    spec = _panda_spec()
    spec.modelname = "insertion_panda"
    spec.option.timestep = design.timestep
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for name in PANDA_ARM_JOINTS:
        joint = spec.joint(name)
        joint.damping = [0.0, 0.0, 0.0]  # Pinocchio models no joint damping; keep the two models identical
        joint.frictionloss = 0.0
        spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_NONE,
                          gainprm=[1.0] + [0.0] * 9, ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE)

    peg = design.peg
    link7 = spec.body("panda_link7")
    peg_body = link7.add_body(name="peg_body", pos=[0, 0, FLANGE_OFFSET + peg.center_offset])
    peg_body.add_geom(name=PEG_GEOM, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(peg.half_size),
                      rgba=[0.85, 0.45, 0.1, 1], mass=0.0, density=0.0,
                      friction=LOW_FRICTION)
    peg_body.mass = peg.mass
    peg_body.inertia = list(peg.inertia_diagonal())
    peg_body.ipos = [0.0, 0.0, 0.0]
    peg_body.iquat = [1.0, 0.0, 0.0, 0.0]
    peg_body.explicitinertial = True
    peg_body.add_site(name="tool", pos=[0, 0, peg.half_size[2]])

    world = spec.worldbody
    world.add_light(pos=[0.4, -0.6, 1.6], dir=[0, 0.4, -1])
    world.add_camera(name="front", pos=[1.35, -0.9, 0.75], xyaxes=[0.55, 0.83, 0, -0.25, 0.17, 0.95], fovy=40)
    world.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.01], rgba=[0.85, 0.85, 0.82, 1],
                   contype=0, conaffinity=0)
    slot = design.slot_design
    table_top = design.slot_position[2] + slot.floor_y - 0.02
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.4, table_top / 2],
                   pos=[design.slot_position[0], 0, table_top / 2], rgba=[0.7, 0.6, 0.45, 1])
    # slot frame: insertion axis +y -> world +z (a quarter turn about x)
    fixture = world.add_body(name="slot_fixture", pos=list(design.slot_position),
                             quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0])
    add_slot(spec, fixture, slot, closed=True)
    spec.add_exclude(bodyname1="world", bodyname2="slot_fixture")
    spec.add_key(name="start", qpos=list(design.start_q) + [0.0])
    return spec
