"""The scene makes friction matter: the least fixed stiffness that seats the peg within the
episode limit, from the thesis's lateral start, grows with friction by at least 2x from
mu = 0.3 to 1.5 (measured through the loop and the safety layer)."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.rollout import EpisodeRunner
from rt_controller.controllers import fixed_gain_params


def least_successful(runner: EpisodeRunner, mu: float, grid: np.ndarray) -> float:
    """Bisection over a monotone success boundary on the grid (checked at its two ends)."""
    mass = runner.backend.env.spec.effective_mass

    def seats(i: int) -> bool:
        return runner.run(fixed_gain_params(float(grid[i]), mass, runner.dim), mu).info["success"]

    lo, hi = 0, len(grid) - 1
    assert not seats(lo) and seats(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if seats(mid) else (mid, hi)
    return float(grid[hi])


@pytest.mark.parametrize("task, grid", [
    ("insertion2d", 200 * 1.25 ** np.arange(16)),
    ("insertion_panda", 50 * 1.25 ** np.arange(20)),
])
def test_least_successful_stiffness_grows_with_friction(task, grid):
    runner = EpisodeRunner(task)
    low, high = least_successful(runner, 0.3, grid), least_successful(runner, 1.5, grid)
    assert high >= 2.0 * low, (low, high)
