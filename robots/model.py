"""What a robot is made of (the ``[model]`` table of its robot file): its description and the
peg it carries.

``kind = "urdf"``: a URDF shipped by an installed distribution (example-robot-data's Panda; its
6.x wheel puts the files under a cmeel prefix and has no Python loader), found through the
distribution's metadata, never through a hard-coded path. Pinocchio (``rt_controller``) and
MuJoCo (``sim_backend``) both load this file and attach the same ``PegSpec``, so the controller
and the simulator describe the same robot.
``kind = "point"``: the joints are the tool's position (the planar peg of Insertion2D, two
slide joints), so forward kinematics is the identity.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from functools import cache
from pathlib import Path

MODEL_KINDS = ("urdf", "point")


@dataclass(frozen=True)
class PegSpec:
    """A box peg held rigidly by the robot: ``half_size`` (m) of the box, ``mass`` (kg, uniform
    density), ``center_offset`` (m) of the box centre from the flange along its z axis. The tool
    frame the controller regulates is the peg's tip, ``tip_offset`` from the flange."""

    half_size: tuple[float, float, float]
    mass: float
    center_offset: float = 0.0

    @property
    def tip_offset(self) -> float:
        """Distance (m) from the flange to the peg's tip along the flange z axis."""
        return self.center_offset + self.half_size[2]

    def inertia_diagonal(self) -> tuple[float, float, float]:
        """Principal moments (kg m^2) of the solid box about its centre."""
        a, b, c = (2.0 * h for h in self.half_size)
        m = self.mass / 12.0
        return (m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b))


@cache
def _distribution_file(distribution: str, suffix: str) -> Path:
    try:
        dist = importlib.metadata.distribution(distribution)
    except importlib.metadata.PackageNotFoundError:
        raise FileNotFoundError(f"{distribution}: distribution not installed; expected it to provide {suffix} "
                                f"(pip install {distribution})") from None
    for f in dist.files or ():
        if str(f).endswith(suffix):
            path = Path(dist.locate_file(f)).resolve()
            if path.is_file():
                return path
    raise FileNotFoundError(f"{distribution}: no file ending in {suffix} in the installed distribution")


@dataclass(frozen=True)
class ModelSpec:
    """The robot's description: ``kind`` ("urdf" or "point"); for a URDF the distribution that
    ships it and the file's path inside it (``urdf_distribution``, ``urdf_file``), the joints
    locked at zero (``locked_joints``: the Panda's fingers stay as payload), the ``flange_frame``
    the peg is fixed to; and the ``tool`` (the peg)."""

    kind: str
    tool: PegSpec
    urdf_distribution: str = ""
    urdf_file: str = ""
    locked_joints: tuple[str, ...] = ()
    flange_frame: str = ""

    def urdf_path(self) -> Path:
        """Absolute path of the URDF file (``kind == "urdf"``)."""
        if self.kind != "urdf":
            raise ValueError(f"model.kind: a {self.kind!r} model has no URDF")
        return _distribution_file(self.urdf_distribution, self.urdf_file)

    def package_root(self) -> Path:
        """The directory the URDF's ``package://<distribution>/`` URIs refer to."""
        path = self.urdf_path()
        return path.parents[len(Path(self.urdf_file).parts) - 1]
