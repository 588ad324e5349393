"""``reproduce`` writes the thesis's figures and every number behind them (a one-seed miniature)."""

from __future__ import annotations

import json

import pytest

from learner.reproduce import _run_options, reproduce

FIGURE_CONTEXTS = (0.3, 0.6, 0.9, 1.2, 1.5)  # the figures' contexts: 5 evenly over the shipped range


# a warm start (short episodes) in a configuration other than the default
SMALL = dict(quick=True, workers=1, tasks=("insertion2d",), seeds=[0], quiet=True, iterations=1, rollouts=3,
             eval_contexts=2, k0_ref=3000.0, family="reduced", context_ridge=0.5)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    return out, reproduce(out, **SMALL)


def test_reproduce_writes_figures_and_results(reproduced):
    tmp_path, results = reproduced
    saved = json.loads((tmp_path / "results.json").read_text(), parse_constant=pytest.fail)  # strict JSON: no NaN
    assert saved["claims"] == json.loads(json.dumps(results["claims"]))
    for name in ("fig4_2_insertion2d.png", "fig4_4_insertion2d.png", "fig4_5.png"):
        assert (tmp_path / name).stat().st_size > 1000
    creps = saved["runs"]["insertion2d"]["creps"]
    assert len(creps["eval_success"][0]) == 2  # iteration 0 (the initial policy) and one update
    from learner.versions import package_versions

    assert creps["versions"] == saved["runs"]["insertion2d"]["ereps"]["versions"] == package_versions()
    assert saved["protocol"]["cold_start_k0"]["insertion2d"] < 1000.0 and saved["protocol"]["k0_ref"] == 3000.0
    claims = saved["claims"]["insertion2d"]
    assert set(claims["insertion_time_s"]["fixed"]) == {str(mu) for mu in FIGURE_CONTEXTS}
    (rho,) = claims["spearman_context_vs_goal_stiffness"]  # None: the stiffness is the same at every context
    assert (rho is None and claims["spearman_mean"] is None) or (-1 <= rho <= 1 and claims["spearman_mean"] == rho)
    assert set(saved["profiles"]["insertion2d"]["learned"][0]["contexts"]) == {str(mu) for mu in FIGURE_CONTEXTS}


def test_the_configuration_is_recorded_and_a_report_of_another_is_refused_naming_the_field(reproduced, capsys):
    """``family`` and ``context_ridge`` are chosen (the ridge for CREPS; EREPS has none: 0) and
    recorded in results.json and every run's protocol; a report under other flags is refused
    naming the field and writes nothing; under the same flags it reports those seeds."""
    from civic.cli import main

    out, _ = reproduced
    saved = json.loads((out / "results.json").read_text())
    assert saved["protocol"]["family"] == "reduced" and saved["protocol"]["context_ridge"] == {"creps": 0.5, "ereps": 0.0}
    runs = saved["runs"]["insertion2d"]
    assert runs["creps"]["protocol"]["context_ridge"] == 0.5 and runs["ereps"]["protocol"]["context_ridge"] == 0.0
    assert runs["creps"]["protocol"]["family"] == runs["ereps"]["protocol"]["family"] == "reduced"
    written = (out / "results.json").read_bytes()
    for change, message in ((dict(family="full"), r"report: family: .*insertion2d_creps/seed_0/checkpoint.json was "
                                                  r"trained with family 'reduced' \(the flags: 'full'\)"),
                            (dict(context_ridge=0.1), r"report: context_ridge: .*insertion2d_creps/seed_0/checkpoint.json "
                                                      r"was trained with context_ridge 0.5 \(the flags: 0.1\)")):
        with pytest.raises(ValueError, match=message):
            reproduce(out, **{**SMALL, **change}, report=True)
    assert main(["reproduce", "--report", "--quick", "--tasks", "insertion2d", "--seeds", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("civic: error: report: context_ridge, eval_contexts, family, iterations, k0_ref, rollouts: ")
    assert "family 'reduced' (the flags: 'full')" in err and err.count("\n") == 1
    assert (out / "results.json").read_bytes() == written
    report = reproduce(out, **SMALL, report=True)
    assert report["protocol"]["report"] and report["protocol"]["seeds"] == {"insertion2d_creps": [0], "insertion2d_ereps": [0]}
    assert report["runs"]["insertion2d"]["creps"]["protocol"]["context_ridge"] == 0.5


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


@pytest.mark.parametrize("override", [dict(shared_weights="contextual"), dict(context_alpha=0.05),
                                      dict(context_fit="joint"), dict(context_open_success=0.5)])
def test_an_override_of_crepss_update_reaches_creps_alone(override, tmp_path):
    """A field only CREPS's update reads is CREPS's: EREPS's config refused it (no context features),
    so ``reproduce`` with it could not run at all; the configurations are built before the report's
    check that nothing has finished."""
    with pytest.raises(ValueError, match="report: no seed"):
        reproduce(tmp_path / "new", quick=True, workers=1, quiet=True, report=True, **override)


def test_an_override_of_crepss_update_is_recorded_as_each_algorithm_ran_it(tmp_path):
    """results.json's protocol records a CREPS-only override per algorithm, as context_ridge is:
    EREPS ran without it (its own experiment.json says so), so a flat "shared_weights": "contextual"
    would misstate EREPS's run."""
    small = {**SMALL, "context_ridge": None}
    results = reproduce(tmp_path / "out", **small, shared_weights="contextual", context_alpha=0.05)
    protocol = json.loads((tmp_path / "out" / "results.json").read_text())["protocol"]
    assert protocol["shared_weights"] == {"creps": "contextual", "ereps": "episodic"}
    assert protocol["context_alpha"] == {"creps": 0.05, "ereps": 1.0}
    assert protocol["context_ridge"] == {"creps": 0.1, "ereps": 0.0} and "context_fit" not in protocol  # not given
    runs = results["runs"]["insertion2d"]
    for algo in ("creps", "ereps"):
        assert {k: runs[algo]["protocol"][k] for k in ("shared_weights", "context_alpha")} == \
            {k: protocol[k][algo] for k in ("shared_weights", "context_alpha")}


def test_a_refused_configuration_trains_nothing_and_creates_nothing(tmp_path):
    with pytest.raises(ValueError, match="min_std: expected min_std <= init_std"):
        reproduce(tmp_path / "new", quick=True, workers=1, quiet=True, min_std=5.0)
    assert not (tmp_path / "new").exists()


def test_a_report_of_a_run_whose_experiment_json_was_edited_is_refused(reproduced, tmp_path):
    """Issue 19: ``reproduce --report`` read the checkpoints only and ignored an edited
    ``experiment.json``; a report now needs the run directory's record to agree as well."""
    import shutil

    out, _ = reproduced
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    manifest_path = copy / "insertion2d_creps" / "experiment.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["protocol"]["epsilon"] = 0.5
    manifest_path.write_text(json.dumps(manifest))
    written = (copy / "results.json").read_bytes()
    with pytest.raises(ValueError, match=r"report: .*insertion2d_creps/experiment.json records another experiment "
                                         r"\(epsilon 0.5 there, 1.0 asked\)"):
        reproduce(copy, **SMALL, report=True)
    manifest_path.write_text("{not json")
    with pytest.raises(ValueError, match=r"report: .*insertion2d_creps/experiment.json unreadable"):
        reproduce(copy, **SMALL, report=True)
    assert (copy / "results.json").read_bytes() == written


def test_the_default_tasks_include_fragile2d_and_results_compare_creps_with_ereps(tmp_path):
    """``civic reproduce`` runs the task where the part decides success too, and ``results.json``
    carries CREPS against EREPS per task (``learner.compare``) once each has two seeds."""
    from learner.reproduce import TASKS

    assert "fragile2d" in TASKS
    results = reproduce(tmp_path, quick=True, workers=1, tasks=("fragile2d",), seeds=[0, 1], quiet=True, iterations=1,
                        rollouts=3, eval_contexts=2)
    saved = json.loads((tmp_path / "results.json").read_text())
    comparison = saved["comparison"]["fragile2d"]
    assert comparison == json.loads(json.dumps(results["comparison"]["fragile2d"]))
    assert comparison["creps"]["seeds"] == comparison["ereps"]["seeds"] == 2
    creps, ereps = (saved["runs"]["fragile2d"][a]["final_eval_return"] for a in ("creps", "ereps"))
    difference = comparison["difference"]
    assert difference["final_return_mean"] == pytest.approx(sum(creps) / 2 - sum(ereps) / 2)
    low, high = difference["ci95"]
    assert low <= high and difference["return_at_least"] == (high >= 0)


def test_erepss_runs_take_none_of_crepss_fields():
    """``n_rbf``, ``rbf_overlap`` and ``kl_grid`` shape CREPS's features and step bound only: given to
    ``reproduce``, EREPS's manifest recorded them although EREPS computed the same without them, so a
    later ``--report`` of an EREPS run made without them was refused."""
    from tasks import load_task

    proto = {"iterations": 4, "n_rbf": 3, "rbf_overlap": 2.0, "kl_grid": 5, "context_alpha": 0.05,
             "context_open_success": 0.5}
    spec = load_task("insertion2d")
    assert _run_options(spec, "creps", proto).items() >= proto.items()
    assert _run_options(spec, "ereps", proto) == {"k0_ref": spec.search.cold_start_k0, "iterations": 4}
    for algo in ("creps", "ereps"):  # how a batch's frictions are drawn is both learners' protocol
        assert _run_options(spec, algo, {"context_sampling": "ends"})["context_sampling"] == "ends"
