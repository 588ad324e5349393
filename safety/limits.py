"""Per-robot safety limits: the ``[limits]`` table of the robot's file (``robots/<name>.toml``,
validated by ``robots.RobotLimits``); nothing in the filter hard-codes a limit."""

from __future__ import annotations

from pathlib import Path

from robots import RobotLimits, load_robot

__all__ = ["RobotLimits", "load_limits"]


def load_limits(robot_or_path: str | Path) -> RobotLimits:
    """Limits of a shipped robot (``'panda'``, ``'insertion2d'``) or of the robot file at a path."""
    return load_robot(robot_or_path).limits
