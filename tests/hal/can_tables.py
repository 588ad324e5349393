"""Test helpers: the Panda's ``[backends.can]`` table (``robots/panda.toml``) as a mutable copy,
and the Panda with a changed table."""

from __future__ import annotations

import copy
import dataclasses

from robots import RobotConfig, load_robot


def panda_can(**changes) -> dict:
    """A deep copy of the Panda's CAN table with top-level ``changes``."""
    table = copy.deepcopy(dict(load_robot("panda").backends["can"]))
    table.update(changes)
    return table


def panda_robot(table: dict | None = None) -> RobotConfig:
    """The Panda, its ``backends.can`` replaced by ``table`` (default: as shipped)."""
    robot = load_robot("panda")
    if table is None:
        return robot
    return dataclasses.replace(robot, backends={**robot.backends, "can": table})
