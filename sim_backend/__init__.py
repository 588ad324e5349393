"""MuJoCo scenes of the thesis's two insertion tasks, their friction context, reward and success.

``make(task, robot=None, **options)`` returns an episodic ``InsertionEnv`` of ``task`` on
``robot`` (a ``robots.RobotConfig``, a robot's name or file; default the task's robot);
``options`` override fields of the task's design dataclass (``Insertion2DDesign`` or
``InsertionPandaDesign``), which is read from the robot file.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from robots import RobotConfig, load_robot
from sim_backend.env import EpisodeInfo, Insertion2DEnv, InsertionEnv, InsertionPandaEnv, StepResult
from sim_backend.insertion2d import Insertion2DDesign
from sim_backend.insertion_panda import InsertionPandaDesign
from sim_backend.tasks import CONTEXT_RANGE, TASKS, task_spec

_ENVS = {"insertion2d": (Insertion2DEnv, Insertion2DDesign), "insertion_panda": (InsertionPandaEnv, InsertionPandaDesign)}


def make(task: str, robot: RobotConfig | str | Path | None = None, **options) -> InsertionEnv:
    """The episodic environment of ``task`` ('insertion2d' or 'insertion_panda') on ``robot``."""
    spec = task_spec(task)
    env_cls, design_cls = _ENVS[task]
    known = {f.name for f in fields(design_cls)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"options: unknown {unknown} for task {task!r}, expected some of {sorted(known)}")
    if not isinstance(robot, RobotConfig):
        robot = load_robot(spec.robot if robot is None else robot)
    return env_cls(design_cls.from_robot(robot, task, **options))


__all__ = ["CONTEXT_RANGE", "TASKS", "EpisodeInfo", "InsertionEnv", "StepResult", "make", "task_spec"]
