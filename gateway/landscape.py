"""The friction landscape of a task: fixed-gain returns over a grid of stiffnesses and contexts.

It answers the two questions the experiment stands on (thesis 4.1): does the least stiffness
that seats the peg grow with friction, and does the return-best stiffness depend on the
context, so that one stiffness for all contexts loses against the best per context? On a task
with a fragile part (``damage_speed``) it also says which stiffnesses break the part, and how
many contexts the best single stiffness seats (issue 18: a task where the part matters for
success). ``damping_ratio`` sets ``D = 2 zeta sqrt(k m)`` (1: critically damped, the default).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.rollout import EpisodeRunner
from robots import load_robot
from rt_controller.controllers import fixed_gain_params
from safety import ParamsRejected, validate_params
from tasks import DAMAGED, TaskSpec, load_task


@dataclass(frozen=True)
class Landscape:
    """Returns and successes of fixed-gain controllers, ``returns[i, j]`` for context ``i`` and stiffness ``j``."""

    task: str
    contexts: list[float]
    stiffnesses: list[float]
    returns: np.ndarray
    success: np.ndarray
    insertion_time: np.ndarray
    damaged: np.ndarray | None = None  # the part broke (gateway.episode), same shape; None: not measured
    damping_ratio: float = 1.0

    def least_successful_stiffness(self) -> list[float | None]:
        """Per context, the smallest grid stiffness that seated the peg (None if none did)."""
        return self._least(self.success)

    def least_damaging_stiffness(self) -> list[float | None]:
        """Per context, the smallest grid stiffness whose episode damaged the part (None if none did)."""
        return [None] * len(self.contexts) if self.damaged is None else self._least(self.damaged)

    def _least(self, hits: np.ndarray) -> list[float | None]:
        """Per context (row of ``hits``), the smallest grid stiffness with a hit (None if none)."""
        return [float(self.stiffnesses[np.flatnonzero(row)[0]]) if row.any() else None for row in hits]

    def most_seating_stiffness(self) -> tuple[float, float]:
        """The grid stiffness that seats the most contexts, and the fraction of contexts it seats
        (the smallest such stiffness on a tie)."""
        share = self.success.mean(axis=0)
        j = int(share.argmax())
        return float(self.stiffnesses[j]), float(share[j])

    def best_stiffness(self) -> list[float]:
        """Per context, the return-maximising grid stiffness."""
        return [float(self.stiffnesses[j]) for j in self.returns.argmax(axis=1)]

    def seating_gap(self) -> list[float | None]:
        """Per context, how much worse the best episode that does not seat returns than the best
        that does, as a fraction of the latter (None if every or no stiffness seats)."""
        out = []
        for row, ok in zip(self.returns, self.success):
            if not ok.any() or ok.all():
                out.append(None)
                continue
            seat, fail = row[ok].max(), row[~ok].max()
            out.append(float((seat - fail) / abs(seat)))
        return out

    def summary(self) -> dict:
        """The figures: least successful and best stiffness per context, the per-context optimum's
        mean return, the best single stiffness's mean return, and the loss of the latter."""
        per_context = float(self.returns.max(axis=1).mean())
        single_idx = int(self.returns.mean(axis=0).argmax())
        single = float(self.returns.mean(axis=0)[single_idx])
        most, share = self.most_seating_stiffness()
        return {
            "task": self.task,
            "contexts": self.contexts,
            "damping_ratio": self.damping_ratio,
            "least_damaging_stiffness": self.least_damaging_stiffness(),
            "most_seating_stiffness": most,
            "most_seating_fraction": share,
            "seating_gap": self.seating_gap(),
            "least_successful_stiffness": self.least_successful_stiffness(),
            "best_stiffness": self.best_stiffness(),
            "best_success": [bool(self.success[i, j]) for i, j in enumerate(self.returns.argmax(axis=1))],
            "mean_return_best_per_context": per_context,
            "best_single_stiffness": float(self.stiffnesses[single_idx]),
            "mean_return_best_single": single,
            "single_loss_fraction": (per_context - single) / abs(per_context),
        }


def check_grid(task: str | TaskSpec, stiffnesses: list[float], mass: float | None = None,
               damping_ratio: float = 1.0) -> None:
    """Every fixed-gain controller of the grid passes the safety layer of the task's robot (so no
    episode is lost to a refusal after the others ran); a ValueError naming the first that fails."""
    spec = load_task(task)
    robot = load_robot(spec.robot)
    limits, dim = robot.limits, robot.task(spec.poses).goal_position.shape[0]
    for k in stiffnesses:
        try:
            validate_params(fixed_gain_params(k, spec.effective_mass if mass is None else mass, dim, damping_ratio),
                            limits, dim)
        except (ParamsRejected, ValueError) as err:
            raise ValueError(f"stiffness {k:.6g} N/m of the grid is refused by the safety layer ({err})") from None


def measure_landscape(task: str | TaskSpec, contexts: list[float], stiffnesses: list[float], mass: float | None = None,
                      progress=None, damping_ratio: float = 1.0) -> Landscape:
    """Run a fixed-gain episode (damping ratio ``damping_ratio``) for every (context, stiffness)
    pair (the grid checked first)."""
    check_grid(task, stiffnesses, mass, damping_ratio)
    runner = EpisodeRunner(task)
    task = runner.task
    mass = runner.backend.env.spec.effective_mass if mass is None else mass
    shape = (len(contexts), len(stiffnesses))
    returns, success, times = np.zeros(shape), np.zeros(shape, dtype=bool), np.full(shape, np.nan)
    damaged = np.zeros(shape, dtype=bool)
    for i, mu in enumerate(contexts):
        for j, k in enumerate(stiffnesses):
            info = runner.run(fixed_gain_params(k, mass, runner.dim, damping_ratio), mu).info
            returns[i, j], success[i, j] = info["return"], info["success"]
            damaged[i, j] = (info["aborted"] or "").startswith(DAMAGED)
            times[i, j] = info["insertion_time_s"] if info["success"] else np.nan
            if progress is not None:
                progress()
    return Landscape(task, list(contexts), list(stiffnesses), returns, success, times, damaged, float(damping_ratio))
