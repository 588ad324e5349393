"""Offscreen pictures of the scenes (MuJoCo's renderer; on a machine with no GPU set
``MUJOCO_GL=osmesa``, which ``scripts/system-deps.sh`` makes available, or ``egl``).

MuJoCo fixes its OpenGL platform when it is imported, from ``MUJOCO_GL``; ``python -m
sim_backend.render TASK PATH CONTEXT`` renders in a fresh interpreter, so a caller can try one
platform after another (``civic render`` does: its ``MUJOCO_GL`` first, then ``egl`` and ``osmesa``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco
import numpy as np


def render_frame(model: mujoco.MjModel, data: mujoco.MjData, camera: str = "front", width: int = 640,
                 height: int = 480, renderer_cache=None) -> np.ndarray:
    """An RGB image (height, width, 3) of ``data`` from ``camera``."""
    renderer = getattr(renderer_cache, "_renderer", None)
    if renderer is None:
        renderer = mujoco.Renderer(model, height=height, width=width)
        if renderer_cache is not None:
            renderer_cache._renderer = renderer
    renderer.update_scene(data, camera=camera)
    image = renderer.render()
    if renderer_cache is None:
        renderer.close()
    return image


def save_scene_picture(task: str, path: str | Path, context: float = 0.9) -> Path:
    """Render ``task`` at its start pose to a PNG at ``path``."""
    import matplotlib.image

    import sim_backend

    env = sim_backend.make(task)
    env.reset(context)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(path, render_frame(env.model, env.data))
    return path


if __name__ == "__main__":
    save_scene_picture(sys.argv[1], sys.argv[2], float(sys.argv[3]))
