"""Where the robot description lives, and the peg it carries.

The Panda's URDF and meshes come from the installed ``example-robot-data`` distribution
(its 6.x wheel puts them under a cmeel prefix and has no Python loader), found through the
distribution's metadata, never through a hard-coded path. Pinocchio (``rt_controller``) and
MuJoCo (``sim_backend``) both load this file and both attach the same ``PegSpec``, so the
controller and the simulator describe the same robot.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from functools import cache
from pathlib import Path

PANDA_URDF_SUFFIX = "robots/panda_description/urdf/panda.urdf"
PANDA_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
PANDA_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
PANDA_FLANGE_FRAME = "panda_link8"


@cache
def panda_urdf_path() -> Path:
    """Absolute path of example-robot-data's ``panda.urdf``."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise FileNotFoundError(
            "example-robot-data: distribution not installed; expected it to provide "
            f"{PANDA_URDF_SUFFIX} (pip install example-robot-data)"
        ) from None
    for f in dist.files or ():
        if str(f).endswith(PANDA_URDF_SUFFIX):
            path = Path(dist.locate_file(f)).resolve()
            if path.is_file():
                return path
    raise FileNotFoundError(f"example-robot-data: no file ending in {PANDA_URDF_SUFFIX} in the installed distribution")


def example_robot_data_root() -> Path:
    """The directory that ``package://example-robot-data/`` URIs in the URDF refer to."""
    return panda_urdf_path().parents[3]


@dataclass(frozen=True)
class PegSpec:
    """A box peg held rigidly at the Panda's flange (``panda_link8``), along its z axis.

    ``half_size`` (m) of the box, ``mass`` (kg, uniform density), ``center_offset`` (m) of the
    box centre from the flange along z. The tool frame the controller regulates is the peg's tip,
    ``tip_offset`` from the flange.
    """

    half_size: tuple[float, float, float] = (0.012, 0.012, 0.04)
    mass: float = 0.05
    center_offset: float = 0.1234

    @property
    def tip_offset(self) -> float:
        """Distance (m) from the flange to the peg's tip along the flange z axis."""
        return self.center_offset + self.half_size[2]

    def inertia_diagonal(self) -> tuple[float, float, float]:
        """Principal moments (kg m^2) of the solid box about its centre."""
        a, b, c = (2.0 * h for h in self.half_size)
        m = self.mass / 12.0
        return (m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b))
