"""Two learners on one task compared over seeds (issue 18's criteria): the median training rollouts
to 95 % evaluation success (a seed that never reached it counts as beyond the budget) and the mean
final evaluation return of each, and A - B of both with 95 % bootstrap intervals over seeds
(scipy.stats.bootstrap: BCa for the mean, percentile where BCa has no interval, as when every
seed of each returned the same; percentile for the median, whose values on a grid of
``rollouts`` tie; seeds resampled within each learner). A's return is "at least B's" when its
interval's upper end is not below zero. A median beyond the budget is None (standard JSON, as a
seed's ``rollouts_to_95``), and so is "at most" when neither learner's median reached 95 %."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import DegenerateDataWarning, bootstrap

RESAMPLES = 20_000


def _to_95(summary: dict) -> np.ndarray:
    return np.array([np.inf if r is None else r for r in summary["rollouts_to_95"]], dtype=float)


def learner_row(summary: dict) -> dict:
    """One learner's figures from its summary (``learner.experiment.summarize``'s keys)."""
    to95 = _to_95(summary)
    median = float(np.median(to95))
    return {"seeds": len(summary["final_eval_return"]), "median_rollouts_to_95": median if np.isfinite(median) else None,
            "reached_95": int(np.isfinite(to95).sum()),
            "final_return_mean": float(np.mean(summary["final_eval_return"])),
            "final_success_mean": float(np.mean(summary["final_eval_success"]))}


def compare(a: dict, b: dict, labels: tuple[str, str] = ("creps", "ereps")) -> dict:
    """``a`` against ``b`` (two summaries): each one's row and the differences with their intervals."""
    ra, rb = (np.asarray(s["final_eval_return"], dtype=float) for s in (a, b))
    la, lb = labels
    if min(ra.size, rb.size) < 2:
        raise ValueError(f"compare: expected at least 2 seeds of each learner for an interval, got {ra.size} of "
                         f"{la} and {rb.size} of {lb}")
    def mean_interval(method: str):
        return bootstrap((ra, rb), lambda x, y, axis=-1: np.mean(x, axis=axis) - np.mean(y, axis=axis),
                         n_resamples=RESAMPLES, confidence_level=0.95, method=method, random_state=0).confidence_interval

    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateDataWarning)
        mean_ci = mean_interval("BCa")
    if not np.isfinite([mean_ci.low, mean_ci.high]).all():  # no spread for BCa's jackknife: percentile's
        mean_ci = mean_interval("percentile")
    ta, tb = _to_95(a), _to_95(b)
    ma, mb = float(np.median(ta)), float(np.median(tb))
    both_reached = np.isfinite(ta).all() and np.isfinite(tb).all()
    median_ci = (bootstrap((ta, tb), lambda x, y, axis=-1: np.median(x, axis=axis) - np.median(y, axis=axis),
                           n_resamples=RESAMPLES, confidence_level=0.95, method="percentile",
                           random_state=0).confidence_interval if both_reached else None)
    return {la: learner_row(a), lb: learner_row(b),
            "difference": {"of": f"{la} - {lb}", "final_return_mean": float(ra.mean() - rb.mean()),
                           "ci95": [float(mean_ci.low), float(mean_ci.high)],
                           "return_at_least": bool(mean_ci.high >= 0.0),
                           "median_rollouts_to_95": ma - mb if np.isfinite([ma, mb]).all() else None,
                           "median_ci95": None if median_ci is None else [float(median_ci.low), float(median_ci.high)],
                           "median_at_most": bool(ma <= mb) if np.isfinite([ma, mb]).any() else None}}
