"""MuJoCo scenes of the thesis's two insertion tasks, their friction context, reward and success.

``make(task, **options)`` returns an episodic ``InsertionEnv``; ``options`` are the fields of
the task's design dataclass (``Insertion2DDesign`` or ``InsertionPandaDesign``).
"""

from __future__ import annotations

from dataclasses import fields

from sim_backend.env import EpisodeInfo, Insertion2DEnv, InsertionEnv, InsertionPandaEnv, StepResult
from sim_backend.insertion2d import Insertion2DDesign
from sim_backend.insertion_panda import InsertionPandaDesign
from sim_backend.tasks import CONTEXT_RANGE, TASKS, task_spec

_ENVS = {"insertion2d": (Insertion2DEnv, Insertion2DDesign), "insertion_panda": (InsertionPandaEnv, InsertionPandaDesign)}


def make(task: str, **options) -> InsertionEnv:
    """The episodic environment of ``task`` ('insertion2d' or 'insertion_panda')."""
    task_spec(task)
    env_cls, design_cls = _ENVS[task]
    known = {f.name for f in fields(design_cls)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"options: unknown {unknown} for task {task!r}, expected some of {sorted(known)}")
    return env_cls(design_cls(**options))


__all__ = ["CONTEXT_RANGE", "TASKS", "EpisodeInfo", "InsertionEnv", "StepResult", "make", "task_spec"]
