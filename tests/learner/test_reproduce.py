"""``reproduce`` writes the thesis's figures and every number behind them (a one-seed miniature)."""

from __future__ import annotations

import json

import pytest

from learner.reproduce import FIGURE_CONTEXTS, reproduce


def test_reproduce_writes_figures_and_results(tmp_path):
    results = reproduce(tmp_path, quick=True, workers=1, tasks=("insertion2d",), seeds=[0], quiet=True,
                        iterations=1, rollouts=3, eval_contexts=2, k0_ref=3000.0)  # a warm start: short episodes
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["claims"] == json.loads(json.dumps(results["claims"]))
    for name in ("fig4_2_insertion2d.png", "fig4_4_insertion2d.png", "fig4_5.png"):
        assert (tmp_path / name).stat().st_size > 1000
    creps = saved["runs"]["insertion2d"]["creps"]
    assert len(creps["eval_success"][0]) == 2  # iteration 0 (the initial policy) and one update
    assert saved["protocol"]["cold_start_k0"]["insertion2d"] < 1000.0 and saved["protocol"]["k0_ref"] == 3000.0
    claims = saved["claims"]["insertion2d"]
    assert set(claims["insertion_time_s"]["fixed"]) == {str(mu) for mu in FIGURE_CONTEXTS}
    assert len(claims["spearman_context_vs_goal_stiffness"]) == 1
    assert set(saved["profiles"]["insertion2d"]["learned"][0]["contexts"]) == {str(mu) for mu in FIGURE_CONTEXTS}


def test_a_report_with_no_finished_seed_is_refused_and_writes_nothing(tmp_path):
    """``--report`` where nothing finished (a typo in --out, another protocol's run) is an error,
    creates no directory and leaves an existing results.json as it was."""
    with pytest.raises(ValueError, match="report: no seed"):
        reproduce(tmp_path / "typo", quick=True, workers=1, quiet=True, report=True)
    assert not (tmp_path / "typo").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "results.json").write_text('{"kept": true}')
    with pytest.raises(ValueError, match="report: no seed"):
        reproduce(tmp_path / "full", quick=True, workers=1, quiet=True, report=True)
    assert (tmp_path / "full" / "results.json").read_text() == '{"kept": true}'
