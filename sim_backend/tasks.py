"""The two insertion tasks: scene, episode limits, reward constants and the friction context.

Reward (thesis 4.1), per 1 ms step, as a cost:

    r_t = -(alpha * dist + beta * ||a - b|| * [dist <= eps])

``dist`` (m) is the distance of the peg (Insertion2D: its centre; InsertionPanda: its tip) from
the seated pose; ``a`` the joint forces/torques the controller commands (before the safety
filter cuts them to the limits) and ``b`` MuJoCo's bias forces
(gravity and Coriolis, zero on the planar task), so the torque penalty counts the effort a
controller adds near the hole, not the torque that holds the arm up. An episode ends with
success when the peg is seated: within ``success_tolerance`` of the seated pose both along
the insertion axis and across it; or it is truncated after ``max_steps``. Failing to
seat keeps paying ``alpha * dist`` until the time-out, which outweighs the torque a soft
controller saves; stiffness beyond what the context needs pays ``beta`` near the hole. The
constants were chosen by measurement (``civic landscape``, README): the return-best fixed
stiffness rises with friction and one stiffness for all contexts loses clearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONTEXT_RANGE = (0.3, 1.5)


@dataclass(frozen=True)
class RewardSpec:
    """Constants of the thesis 4.1 reward: ``alpha`` (1/m per step), ``beta`` (1/N per step), ``eps`` (m)."""

    alpha: float
    beta: float
    eps: float


@dataclass(frozen=True)
class TaskSpec:
    """One insertion task: its name, the episode limit, the success tolerance (m), the reward,
    the effective mass (kg) that fixed-gain baselines use for critical damping, the
    hand-tuned fixed stiffness (N/m) per context (``baseline_stiffness``) and the robot it runs
    on unless told otherwise (``robot``: a file ``robots/<robot>.toml``, which holds its poses)."""

    name: str
    robot: str
    max_steps: int
    success_tolerance: float
    reward: RewardSpec
    effective_mass: float
    baseline_contexts: tuple[float, ...]
    baseline_stiffnesses: tuple[float, ...]

    def baseline_stiffness(self, context: float) -> float:
        """The hand-tuned fixed stiffness for ``context``, log-interpolated between tuned contexts."""
        check_context(context)
        return float(np.exp(np.interp(context, self.baseline_contexts, np.log(self.baseline_stiffnesses))))


# Constants (issue 12, measured by `civic landscape` over fixed stiffnesses from 5 N/m to the
# robot's bound, 1.25x apart; docs/results/landscape_*.json): in every context the best episode
# that does not seat returns at least 25 % less than the best that seats, the least seating
# stiffness and the return-best stiffness both rise >= 2x from mu 0.3 to 1.5, and one stiffness
# for all contexts loses >= 10 %. On InsertionPanda eps (20 mm) is below the start's distance
# (45 mm), so the approach is a free-space phase without the effort term; with the earlier
# 50 mm every seating controller paid effort for its whole motion and never seating paid best.
# Baselines ("hand-tuned" fixed gains, thesis Figs. 4.4, 4.5): the return-best grid stiffness
# per context of that landscape.
TASKS: dict[str, TaskSpec] = {
    "insertion2d": TaskSpec(
        name="insertion2d",
        robot="insertion2d",
        max_steps=3000,
        success_tolerance=0.003,
        reward=RewardSpec(alpha=1.0, beta=0.05, eps=0.02),
        effective_mass=1.0,
        baseline_contexts=(0.3, 0.6, 0.9, 1.2, 1.5),
        baseline_stiffnesses=(3231.0, 5049.0, 6311.0, 12326.0, 15407.0),
    ),
    "insertion_panda": TaskSpec(
        name="insertion_panda",
        robot="panda",
        max_steps=3000,
        success_tolerance=0.003,
        reward=RewardSpec(alpha=1.0, beta=0.03, eps=0.02),
        effective_mass=2.0,
        baseline_contexts=(0.3, 0.6, 0.9, 1.2, 1.5),
        baseline_stiffnesses=(1654.0, 3231.0, 4039.0, 4039.0, 4039.0),
    ),
}


def task_spec(task: str) -> TaskSpec:
    """The ``TaskSpec`` named ``task``; an unknown name is a ValueError listing the known ones."""
    try:
        return TASKS[task]
    except KeyError:
        raise ValueError(f"task: expected one of {sorted(TASKS)}, got {task!r}") from None


def check_context(context: float) -> float:
    """``context`` (the friction coefficient) as a float in ``CONTEXT_RANGE``, or a ValueError."""
    try:
        mu = float(context)
    except (TypeError, ValueError):
        raise ValueError(f"context: expected a friction coefficient in {list(CONTEXT_RANGE)}, got {context!r}") from None
    if not (CONTEXT_RANGE[0] <= mu <= CONTEXT_RANGE[1]):
        raise ValueError(f"context: expected a friction coefficient in {list(CONTEXT_RANGE)}, got {context!r}")
    return mu
