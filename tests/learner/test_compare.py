"""``learner.compare``: CREPS against EREPS over seeds, as standard JSON whatever the seeds did."""

from __future__ import annotations

import json

import pytest

from learner.compare import compare, specialist_gap


def _strict(text: str):
    def refuse(constant: str):
        raise ValueError(f"not standard JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def _summary(returns: list[float], to_95: list) -> dict:
    return {"final_eval_return": returns, "rollouts_to_95": to_95, "final_eval_success": [0.5] * len(returns)}


def test_learners_that_never_reached_95_percent_compare_as_standard_json_with_no_claim_on_the_median():
    """A median beyond the budget (a seed that never reached 95 % counts as beyond it) is None, not
    Infinity, and two medians beyond it say nothing of which learner reaches 95 % sooner."""
    result = compare(_summary([-10.0, -11.0, -12.0], [None, None, None]), _summary([-20.0, -21.0, -19.0], [40, None, None]))
    saved = _strict(json.dumps(result))
    assert saved["creps"]["median_rollouts_to_95"] is None and saved["creps"]["reached_95"] == 0
    assert saved["ereps"]["median_rollouts_to_95"] is None and saved["ereps"]["reached_95"] == 1
    assert saved["difference"]["median_rollouts_to_95"] is None and saved["difference"]["median_at_most"] is None
    reached = compare(_summary([-10.0, -11.0], [30, 50]), _summary([-20.0, -21.0], [None, None]))
    assert reached["creps"]["median_rollouts_to_95"] == 40.0 and reached["difference"]["median_at_most"] is True
    assert compare(_summary([-20.0, -21.0], [None, None]), _summary([-10.0, -11.0], [30, 50]),
                   )["difference"]["median_at_most"] is False


def test_seeds_that_all_returned_the_same_still_give_an_interval():
    """Every seed of each learner returning the same (BCa's jackknife has no spread to work with): the
    interval is the difference itself, not NaN, and the claim on it holds."""
    result = compare(_summary([-10.0, -10.0, -10.0], [10, 10, 10]), _summary([-20.0, -20.0, -20.0], [10, 10, 10]))
    saved = _strict(json.dumps(result))
    assert saved["difference"]["ci95"] == [pytest.approx(10.0), pytest.approx(10.0)]
    assert saved["difference"]["return_at_least"] is True


def test_a_specialist_gap_is_decided_only_when_its_interval_lies_on_one_side_of_5_percent():
    """Seeds that agree decide the criterion; heavy-tailed seeds whose medians differ by less than their
    spread leave it undecided, whichever side the medians fall on."""
    close = specialist_gap([-10.1, -10.2, -10.0, -10.1, -10.2], [-10.0, -10.1, -10.0, -10.2, -10.1])
    assert close["within_5_percent"] and close["decided"] and close["gap_ci95"][1] <= 0.05
    worse = specialist_gap([-20.0, -21.0, -19.0, -20.5, -19.5], [-10.0, -10.1, -10.0, -10.2, -10.1])
    assert worse["gap"] == pytest.approx(0.98, abs=0.02) and not worse["within_5_percent"] and worse["decided"]
    spread = specialist_gap([-9.0, -30.0, -12.0, -60.0, -15.0, -11.0], [-14.0, -10.0, -40.0, -9.0, -25.0, -12.0])
    assert spread["gap_ci95"][0] < 0.05 < spread["gap_ci95"][1] and not spread["decided"]
    assert _strict(json.dumps(spread)) == spread


def test_a_specialist_gap_refuses_what_it_cannot_measure():
    with pytest.raises(ValueError, match="at least 2 finite returns"):
        specialist_gap([-1.0], [-1.0, -2.0])
    with pytest.raises(ValueError, match="at least 2 finite returns"):
        specialist_gap([-1.0, float("nan")], [-1.0, -2.0])
    with pytest.raises(ValueError, match="median return is 0"):
        specialist_gap([-1.0, -2.0], [0.0, 0.0, 1.0])


@pytest.mark.parametrize("returns, message", [
    ([float("nan"), -11.0], r"compare: creps\.final_eval_return: expected finite returns, got \[nan, -11\.0\]"),
    ([float("inf"), -11.0], r"compare: creps\.final_eval_return: expected finite returns, got \[inf, -11\.0\]"),
    (["x", -11.0], r"compare: creps\.final_eval_return: expected finite returns, got \['x', -11\.0\]"),
])
def test_non_finite_returns_are_refused_naming_the_learner_not_written_as_nan(returns, message):
    with pytest.raises(ValueError, match=message):
        compare(_summary(returns, [None, None]), _summary([-20.0, -21.0], [30, 40]))


def test_a_summary_whose_lists_disagree_on_the_seeds_is_refused():
    with pytest.raises(ValueError, match=r"compare: ereps\.rollouts_to_95: expected one per seed \(2\), got 1"):
        compare(_summary([-10.0, -11.0], [None, None]), _summary([-20.0, -21.0], [30]))


@pytest.mark.parametrize("labels", [("a", "a"), ("difference", "b"), ("", "b")])
def test_labels_that_would_overwrite_a_row_are_refused(labels):
    """Two learners under one label (or one named like the difference's row) would print one row only."""
    with pytest.raises(ValueError, match=r"compare: labels: expected two distinct non-empty labels other than "
                                         r"'difference', got"):
        compare(_summary([-10.0, -11.0], [None, None]), _summary([-20.0, -21.0], [30, 40]), labels)


def test_a_specialist_gap_whose_interval_is_unbounded_is_refused_not_written_as_infinity():
    """Specialists' returns whose resampled median is 0 often enough (here 0, 0, -1, -2: median -0.5)
    leave the gap in % of it unbounded: a ValueError naming the returns, not an Infinity in the JSON."""
    with pytest.raises(ValueError, match=r"specialist_gap: the specialists' returns \[0\.0, 0\.0, -1\.0, -2\.0\] have "
                                         r"a median of 0 in too many resamples"):
        specialist_gap([-1.0, -2.0, -1.5, -1.0], [0.0, 0.0, -1.0, -2.0])


def test_a_specialist_gap_of_non_finite_returns_names_them():
    with pytest.raises(ValueError, match=r"got 2 of the generalist \[nan, -1\.0\] and 2 of the specialists"):
        specialist_gap([float("nan"), -1.0], [-1.0, -2.0])
