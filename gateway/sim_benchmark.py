"""``civic bench sim``: environment steps per second with the IMOGIC controller in the loop,
beside raw ``mj_step`` on the same scene in the same process."""

from __future__ import annotations

import gc
import time

import mujoco
import numpy as np

from gateway.rollout import EpisodeRunner
from rt_controller.controllers import fixed_gain_params


def time_raw_steps(model: mujoco.MjModel, data: mujoco.MjData, steps: int) -> float:
    """Raw ``mj_step`` calls per second on ``model`` from ``data``'s state, zero controls."""
    data.ctrl[:] = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return steps / (time.perf_counter() - t0)


def run_sim_benchmark(task: str, steps: int = 3000, repeats: int = 3) -> dict:
    """Median over ``repeats`` of steps/s for raw physics and for full episodes through the loop."""
    if steps < 100:
        raise ValueError(f"steps: expected at least 100, got {steps}")
    runner = EpisodeRunner(task)
    env = runner.backend.env
    theta = fixed_gain_params(env.spec.baseline_stiffness(0.9), env.spec.effective_mass, runner.dim)
    raw, loop = [], []
    gc.collect()
    for _ in range(repeats):
        env.reset(0.9)
        raw.append(time_raw_steps(env.model, env.data, steps))
        done = 0
        t0 = time.perf_counter()
        while done < steps:
            done += runner.run(theta, 0.9).info["steps"]
        loop.append(done / (time.perf_counter() - t0))
    raw_median, loop_median = float(np.median(raw)), float(np.median(loop))
    return {"benchmark": "sim", "task": task, "steps": steps, "repeats": repeats,
            "raw_steps_per_s": raw_median, "loop_steps_per_s": loop_median, "ratio": loop_median / raw_median}
