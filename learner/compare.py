"""Two learners on one task compared over seeds (issue 18's criteria): the median training rollouts
to 95 % evaluation success (a seed that never reached it counts as beyond the budget) and the mean
final evaluation return of each, and A - B of both with 95 % bootstrap intervals over seeds
(scipy.stats.bootstrap: BCa for the mean, percentile where BCa has no interval, as when every
seed of each returned the same; percentile for the median, whose values on a grid of
``rollouts`` tie; seeds resampled within each learner). A's return is "at least B's" when its
interval's upper end is not below zero. A median beyond the budget is None (standard JSON, as a
seed's ``rollouts_to_95``), and so is "at most" when neither learner's median reached 95 %.
``specialist_gap``: a generalist's median return at one friction against the specialists' there
(issue 18, item 2), with its percentile bootstrap interval over both sets of seeds."""

from __future__ import annotations

import math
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


def _returns(summary: dict, label: str) -> np.ndarray:
    """``summary``'s final returns: finite numbers, with one of each other figure per seed; a
    ValueError naming ``label`` and the field otherwise."""
    returns = summary.get("final_eval_return")
    if not (isinstance(returns, list) and all(isinstance(r, (int, float)) and not isinstance(r, bool)
                                              and math.isfinite(r) for r in returns)):
        raise ValueError(f"compare: {label}.final_eval_return: expected finite returns, got {returns!r:.80}")
    for key in ("rollouts_to_95", "final_eval_success"):
        value = summary.get(key)
        if not isinstance(value, list) or len(value) != len(returns):
            raise ValueError(f"compare: {label}.{key}: expected one per seed ({len(returns)}), got "
                             f"{len(value) if isinstance(value, list) else repr(value)[:40]}")
    return np.asarray(returns, dtype=float)


def compare(a: dict, b: dict, labels: tuple[str, str] = ("creps", "ereps")) -> dict:
    """``a`` against ``b`` (two summaries): each one's row and the differences with their intervals.
    The labels name the rows, so they must differ from each other and from ``difference``."""
    la, lb = labels
    if la == lb or "difference" in labels or "" in labels:
        raise ValueError(f"compare: labels: expected two distinct non-empty labels other than 'difference', "
                         f"got {la!r:.40} and {lb!r:.40}")
    ra, rb = _returns(a, la), _returns(b, lb)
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


WITHIN = 0.05  # issue 18, item 2: a generalist within 5 % of the specialists' median return


def specialist_gap(generalist: list[float], specialists: list[float]) -> dict:
    """How much worse the generalist's median return is than the specialists' median, as a fraction
    of the specialists' median's magnitude (positive: worse), with a 95 % percentile bootstrap interval
    (the seeds of each resampled on their own). ``within_5_percent`` is the criterion on the medians
    themselves; ``decided`` says whether the interval lies on one side of it (False: the seeds cannot
    tell whether the generalist is within 5 %). Specialists whose median is 0, or is 0 in so many
    resamples that an end of the interval is unbounded, are a ValueError."""
    g, s = (np.asarray(x, dtype=float) for x in (generalist, specialists))
    if min(g.size, s.size) < 2 or not (np.isfinite(g).all() and np.isfinite(s).all()):
        raise ValueError(f"specialist_gap: expected at least 2 finite returns of each, got {g.size} of the generalist "
                         f"{g.tolist()!s:.80} and {s.size} of the specialists {s.tolist()!s:.80}")
    if np.median(s) == 0.0:
        raise ValueError("specialist_gap: the specialists' median return is 0; a gap in % of it is undefined")

    def gap(x, y, axis=-1):
        reference = np.median(y, axis=axis)
        return (reference - np.median(x, axis=axis)) / np.abs(reference)

    with np.errstate(divide="ignore", invalid="ignore"):  # a resample whose specialists' median is 0
        interval = bootstrap((g, s), gap, n_resamples=RESAMPLES, confidence_level=0.95, method="percentile",
                             random_state=0).confidence_interval
    low, high = float(interval.low), float(interval.high)
    if not math.isfinite(low) or not math.isfinite(high):
        raise ValueError(f"specialist_gap: the specialists' returns {s.tolist()!s:.80} have a median of 0 in too many "
                         f"resamples for a 95 % interval of the gap in % of it; expected returns whose medians keep "
                         f"off 0")
    return {"gap": float(gap(g, s)), "gap_ci95": [low, high], "within_5_percent": bool(gap(g, s) <= WITHIN),
            "decided": bool(high <= WITHIN or low > WITHIN)}
