"""Task configuration (the basement floor: imports only ``robots``' field checks). A task is one
file, ``tasks/<name>.toml``: the robot it runs on, the episode, the thesis 4.1 reward, the context,
the simulated scene's design and the hand-tuned baselines. ``load_task(name_or_path)``."""

from tasks.config import (DAMAGED, SCENE_KINDS, TASKS_DIR, ContextSpec, RewardSpec, SceneSpec, SearchSpec, TaskSpec, load_task,
                          shipped_names, shipped_tasks)

__all__ = ["DAMAGED", "SCENE_KINDS", "TASKS_DIR", "ContextSpec", "RewardSpec", "SceneSpec", "SearchSpec", "TaskSpec", "load_task",
           "shipped_names", "shipped_tasks"]
