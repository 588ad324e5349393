"""Robot configuration (the basement floor: imports no civic package). A robot is one file,
``robots/<name>.toml``: model (URDF plus the peg), joint names, limits, homing gains, start and
goal pose per task, and each backend's raw settings. ``load_robot(name_or_path)``."""

from robots.config import ROBOTS_DIR, FamilyReference, HomingSpec, RobotConfig, TaskConfig, load_robot
from robots.limits import RobotLimits
from robots.model import ModelSpec, PegSpec

__all__ = ["ROBOTS_DIR", "FamilyReference", "HomingSpec", "ModelSpec", "PegSpec", "RobotConfig", "RobotLimits",
           "TaskConfig", "load_robot"]
