"""The friction-sensitive slot both insertion scenes share, built into an ``MjSpec`` body.

In the slot's frame the insertion axis is +y and the peg arrives from the +x side. The +x wall
is fixed, with a 45-degree chamfer at the mouth that guides the peg in; the -x wall sits on a
preloaded slide joint (a spring pressing into the slot) and carries a rounded lead-in. A peg
entering pushes the spring wall out, so seating it must overcome
``mu * (preload + stiffness * displacement)`` on both faces: the least stiffness that seats
the peg grows with friction. ``closed=True`` adds fixed walls across z for a 3-D hole.
The seated peg's bottom face rests on the floor at ``y = -peg_half``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

SLOT_GEOMS = ("slot_floor", "slot_fixed_wall", "slot_chamfer", "slot_spring_wall", "slot_lead_in",
              "slot_side_pos", "slot_side_neg")
SPRING_WALL_JOINT = "slot_spring_wall"
GREY = [0.55, 0.55, 0.6, 1.0]
BLUE = [0.3, 0.55, 0.8, 1.0]


@dataclass(frozen=True)
class SlotDesign:
    """Slot geometry (m) around a square peg of half-width ``peg_half``; the spring wall's
    stiffness (N/m), damping (N s/m), preload displacement (m) and mass (kg)."""

    peg_half: float = 0.02
    clearance: float = 0.001
    depth: float = 0.05
    wall_intrusion: float = 0.003
    wall_stiffness: float = 2000.0
    wall_damping: float = 20.0
    wall_preload: float = 0.005
    wall_mass: float = 0.2
    lead_in_radius: float = 0.005
    chamfer_half: float = 0.015
    half_thickness: float = 0.04

    @property
    def floor_y(self) -> float:
        """Height of the slot floor in the slot frame."""
        return -self.peg_half


def add_slot(spec: mujoco.MjSpec, parent: mujoco.MjsBody, design: SlotDesign, closed: bool = False) -> None:
    """Add the slot's geoms (and its spring wall body) to ``parent``, in ``parent``'s frame."""
    w, c, thick = design.peg_half, design.clearance, design.half_thickness
    floor_y = design.floor_y
    half_wall_y = design.depth / 2
    wall_y = floor_y + half_wall_y
    mouth_y = floor_y + design.depth
    box = mujoco.mjtGeom.mjGEOM_BOX

    parent.add_geom(name="slot_floor", type=box, size=[w + c + 0.04, 0.01, thick], pos=[0, floor_y - 0.01, 0], rgba=GREY)
    parent.add_geom(name="slot_fixed_wall", type=box, size=[0.02, half_wall_y, thick], pos=[w + c + 0.02, wall_y, 0], rgba=GREY)
    h = design.chamfer_half
    parent.add_geom(name="slot_chamfer", type=box, size=[h, h, thick], pos=[w + c + h * np.sqrt(2), mouth_y, 0],
                    quat=[np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)], rgba=GREY)
    if closed:
        for name, sign in (("slot_side_pos", 1.0), ("slot_side_neg", -1.0)):
            parent.add_geom(name=name, type=box, size=[w + c + 0.04, half_wall_y, 0.01],
                            pos=[0, wall_y, sign * (w + c + 0.01)], rgba=GREY)

    inner_x = -(w + c - design.wall_intrusion)
    wall = parent.add_body(name="slot_spring_wall_body", pos=[inner_x - 0.02, wall_y, 0])
    wall.add_joint(name=SPRING_WALL_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0],
                   stiffness=design.wall_stiffness, springref=-design.wall_preload, damping=design.wall_damping,
                   limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[0.0, 0.03])
    wall_half_z = w + c if closed else thick
    wall.add_geom(name="slot_spring_wall", type=box, size=[0.02, half_wall_y, wall_half_z], mass=design.wall_mass, rgba=BLUE)
    r = design.lead_in_radius
    wall.add_geom(name="slot_lead_in", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, wall_half_z, 0],
                  pos=[0.02 - r, half_wall_y, 0], mass=0.01, rgba=BLUE)
    spec.add_exclude(bodyname1=parent.name, bodyname2=wall.name)
