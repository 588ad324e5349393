"""``scripts/context_test_power.py``: a recorded EREPS run replays to its own means, a log that does not is
refused, and the two new tests find a planted context effect and stay near their level without one."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from learner.clients import InProcessClient
from learner.experiment import run_experiment

from .test_specialists import ROOT

spec = importlib.util.spec_from_file_location("context_test_power", ROOT / "scripts" / "context_test_power.py")
power = importlib.util.module_from_spec(spec)
spec.loader.exec_module(power)
spec = importlib.util.spec_from_file_location("context_test_level", ROOT / "scripts" / "context_test_level.py")
level = importlib.util.module_from_spec(spec)
spec.loader.exec_module(level)


def _power(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "context_test_power.py"), *args], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)


@pytest.fixture(scope="module")
def ereps_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("power") / "ereps"
    client = InProcessClient(workers=1)
    run_experiment("insertion2d", "ereps", [0], out, client=client, quiet=True, iterations=4, rollouts=6,
                   eval_contexts=2, k0_ref=600)
    return out


def test_a_recorded_ereps_run_replays_to_its_means_and_every_test_gives_a_p_value_per_update(ereps_run, tmp_path):
    result = _power("--out", str(tmp_path / "p.jsonl"), str(ereps_run))
    assert result.returncode == 0, result.stderr
    summary = [json.loads(line) for line in result.stdout.splitlines()]
    assert [row["test"] for row in summary] == list(power.TESTS) and all(row["seeds"] == 1 for row in summary)
    (row,) = [json.loads(line) for line in (tmp_path / "p.jsonl").read_text().splitlines()]
    assert all(len(row[test]) == 4 and all(0 < p <= 1 for p in row[test]) for test in power.TESTS)
    shuffled = _power("--null", "shuffle", str(ereps_run))
    assert shuffled.returncode == 0, shuffled.stderr


def _copy_run(source, target, edit, rehash: bool = False) -> None:
    """``source``'s seed 0 in ``target`` with ``edit`` applied to its rollout rows; ``rehash`` writes the
    edited log's count and digest into the checkpoint too (a forger's copy)."""
    (target / "seed_0").mkdir(parents=True)
    rows = [json.loads(line) for line in (source / "seed_0" / "rollouts.jsonl").read_text().splitlines()]
    log = "".join(json.dumps(r) + "\n" for r in edit(rows))
    (target / "seed_0" / "rollouts.jsonl").write_text(log)
    state = json.loads((source / "seed_0" / "checkpoint.json").read_text())
    if rehash:
        state.update(log_lines=log.count("\n"), log_sha256=hashlib.sha256(log.encode()).hexdigest())
    (target / "seed_0" / "checkpoint.json").write_text(json.dumps(state))


def _edited(field: str, value: float):
    def edit(rows: list[dict]) -> list[dict]:
        next(r for r in rows if r["kind"] == "train")[field] = value
        return rows
    return edit


@pytest.mark.parametrize("field, value", [("return", 500.0), ("context", 0.31)])
def test_a_log_with_an_edited_return_or_context_is_refused_before_it_replays(ereps_run, tmp_path, field, value):
    _copy_run(ereps_run, tmp_path / "edited", _edited(field, value))
    for null in ("none", "shuffle"):
        result = _power("--null", null, "--out", str(tmp_path / "p.jsonl"), str(tmp_path / "edited"))
        assert result.returncode != 0 and "lines differ from those the checkpoint recorded" in result.stderr, result.stderr
        assert "Traceback" not in result.stderr and not (tmp_path / "p.jsonl").exists()


def test_an_edited_return_under_a_forged_digest_does_not_replay_to_its_means(ereps_run, tmp_path):
    _copy_run(ereps_run, tmp_path / "forged", _edited("return", 500.0), rehash=True)
    for null in ("none", "shuffle"):  # the closed update is blind to the contexts: shuffled, it replays the same
        result = _power("--null", null, "--out", str(tmp_path / "p.jsonl"), str(tmp_path / "forged"))
        assert result.returncode != 0 and "left its recorded mean at iteration 1" in result.stderr, result.stderr
        assert "Traceback" not in result.stderr and not (tmp_path / "p.jsonl").exists()
    creps = _power(str(tmp_path / "none"))
    assert creps.returncode != 0 and "no seed_<n> directory" in creps.stderr


def test_a_log_without_train_rows_a_seed_x_and_an_out_without_its_directory_are_refused_in_one_line(ereps_run, tmp_path):
    _copy_run(ereps_run, tmp_path / "bare", lambda rows: [r for r in rows if r["kind"] != "train"], rehash=True)
    _copy_run(ereps_run, tmp_path / "short", lambda rows: rows[:-1])
    (tmp_path / "odd" / "seed_x").mkdir(parents=True)
    for args, message in (([str(tmp_path / "bare")], "holds no train rows"),
                          ([str(tmp_path / "short")], "complete rollouts, the checkpoint counts"),
                          ([str(tmp_path / "odd")], "seed_x is not a seed_<n> directory"),
                          (["--out", str(tmp_path / "missing" / "p.jsonl"), str(ereps_run)], "directory does not exist")):
        result = _power(*args)
        assert result.returncode != 0 and message in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_a_checkpoint_count_or_digest_that_is_not_one_and_a_log_that_is_not_utf8_are_refused_in_one_line(ereps_run,
                                                                                                      tmp_path):
    """log_lines a string, a float, true or negative (a slice from the end: with the digest of all lines but
    the last, -1 replayed that prefix), or log_sha256 missing: one line naming checkpoint.json and what was
    expected; a log whose digested lines are not UTF-8: one line naming the log and the line."""
    source = ereps_run / "seed_0"
    log = (source / "rollouts.jsonl").read_bytes()
    digest = lambda data: hashlib.sha256(data).hexdigest()
    all_but_last = b"".join(log.splitlines(keepends=True)[:-1])
    not_utf8 = log.replace(b'"kind"', b'"k\xffnd"', 1)
    cases = [({"log_lines": "6"}, log, "checkpoint.json: expected the log's line count and digest"),
             ({"log_lines": 6.0}, log, "log_lines a non-negative integer"),
             ({"log_lines": True}, log, "got True and"),
             ({"log_lines": -1, "log_sha256": digest(all_but_last)}, log, "got -1 and"),
             ({"log_sha256": None}, log, "log_sha256 a string), got"),
             ({"log_lines": log.count(b"\n"), "log_sha256": digest(not_utf8)}, not_utf8, "rollouts.jsonl line 1: expected")]
    for i, (fields, text, message) in enumerate(cases):
        run = tmp_path / f"case_{i}"
        (run / "seed_0").mkdir(parents=True)
        (run / "seed_0" / "rollouts.jsonl").write_bytes(text)
        state = {**json.loads((source / "checkpoint.json").read_text()), **fields}
        (run / "seed_0" / "checkpoint.json").write_text(json.dumps({k: v for k, v in state.items() if v is not None}))
        result = _power("--out", str(tmp_path / "p.jsonl"), str(run))
        assert result.returncode != 0 and message in result.stderr, (fields, result.stderr)
        error = [line for line in result.stderr.splitlines() if "error:" in line]
        assert len(error) == 1 and str(run / "seed_0") in error[0] and "Traceback" not in result.stderr, result.stderr
        assert not (tmp_path / "p.jsonl").exists()


def test_the_summary_latches_at_the_first_p_value_at_the_level_and_combines_the_disjoint_windows_only():
    """Seed a opens at update 3, its disjoint windows (updates 2, 4) rejecting by Fisher; seed b opens at
    update 1, a p-value the combination leaves out (its window overlaps update 2's)."""
    rows = [{"halves": [0.5, 0.01, 0.005, 0.02], "kept": 2}, {"halves": [0.001, 0.9, 0.8, 0.9], "kept": 2}]
    result = power.summary(rows, "halves", 0.005)
    assert (result["opened"], result["first_update_median"], result["opened_by_update_8"]) == (2, 2.0, 2)
    assert result["updates_at_or_below_0.05"] == 0.5 and result["updates_at_or_below_level"] == 0.25
    assert result["late_half_at_or_below_0.05"] == 0.5 and result["seeds_whole_run_at_or_below_0.05"] == 1


def test_the_summary_scores_each_disjoint_window_by_its_mid_p_and_counts_the_windows_a_run_would_need():
    """Windows (updates 2, 4) of p 0.005 and 0.5: mid-p normal scores Phi^-1(1 - 0.0025) and Phi^-1(1 - 0.4975);
    their mean sets the windows for Stouffer's z to reach Phi^-1(0.99); a mean at or below zero needs none."""
    from scipy.stats import norm

    rows = [{"halves": [0.9, 0.005, 0.9, 0.5], "kept": 2}, {"halves": [0.9, 0.005, 0.9, 0.5], "kept": 2}]
    result = power.summary(rows, "halves", 0.01)
    scores = norm.isf(np.array([0.005, 0.5]) - 0.5 / (1 + power.PERMUTATIONS))
    assert result["window_z_mean"] == round(float(scores.mean()), 3) and result["late_window_z_mean"] == round(scores[1], 3)
    assert result["window_z_se"] == round(float(np.std(np.tile(scores, 2), ddof=1) / 2), 3)
    assert result["windows_for_level"] == int(np.ceil((norm.isf(0.01) / scores.mean()) ** 2)) == 3
    null = power.summary([{"halves": [1.0, 0.6, 1.0, 0.9], "kept": 2}], "halves", 0.01)
    assert null["window_z_mean"] < 0 and null["windows_for_level"] is None


def test_the_window_scores_of_uniform_p_values_average_zero_and_their_edge_cases_give_none_or_one_window():
    """Every permutation p-value once (the null's uniform): mean score 0 and no windows; p-values symmetric
    about the middle: a mean zero to rounding (1e-17, once 2.8e34 windows) needs none either; one window: no
    standard error; a run shorter than kept: no window at all; a level of 0.5 or more: one window."""
    grid = [k / (1 + power.PERMUTATIONS) for k in range(1, 2 + power.PERMUTATIONS)]
    null = power.summary([{"halves": grid, "kept": 1}], "halves", 0.01)
    assert null["window_z_mean"] == 0.0 and null["windows_for_level"] is None and abs(null["window_z_se"] - 0.07) < 0.001
    symmetric = power.summary([{"halves": [0.575, 0.11, 0.615, 0.39, 0.895, 0.43], "kept": 1}], "halves", 0.01)
    assert symmetric["window_z_mean"] == 0.0 and symmetric["windows_for_level"] is None
    one = power.summary([{"halves": [0.9, 0.9, 0.9, 0.005], "kept": 4}], "halves", 0.01)
    assert one["window_z_se"] is None and one["window_z_mean"] == one["late_window_z_mean"] > 0 and one["windows_for_level"] == 1
    short = power.summary([{"halves": [0.9, 0.005], "kept": 4}], "halves", 0.01)
    assert short["window_z_mean"] is short["window_z_se"] is short["late_window_z_mean"] is short["windows_for_level"] is None
    assert [power.summary([{"halves": [0.5, 0.4], "kept": 1}], "halves", a)["windows_for_level"] for a in (0.5, 0.9)] == [1, 1]


def test_saved_rows_summarise_as_their_replay_did_and_a_bad_row_is_refused_naming_its_file_and_line(ereps_run,
                                                                                                 tmp_path):
    replayed = _power("--out", str(tmp_path / "p.jsonl"), str(ereps_run))
    assert replayed.returncode == 0, replayed.stderr
    saved = _power("--rows", str(tmp_path / "p.jsonl"))
    assert saved.returncode == 0 and saved.stdout == replayed.stdout, saved.stderr
    row = json.loads((tmp_path / "p.jsonl").read_text())
    cases = {"nan": ({**row, "halves": [float("nan")] * 4}, "halves p-values"),
             "zero": ({**row, "returns": [0.0] * 4}, "returns p-values"),
             "grid": ({**row, "episodic": [0.001] * 4}, "episodic p-values of 199 permutations"),  # once NaN scores
             "lengths": ({**row, "returns": [0.5] * 3}, "returns 3"), "window": ({**row, "kept": 5}, "kept an integer"),
             "kept": ({**row, "kept": True}, "kept an integer"), "null": ({**row, "null": "other"}, "null 'none'"),
             "text": ("not json", "JSONDecodeError"), "deep": ("[" * 100000 + "]" * 100000, "RecursionError"),
             "twice": (row, "already read")}  # once a traceback: the deep one
    for name, (bad, field) in cases.items():
        path = tmp_path / f"{name}.jsonl"
        path.write_text(json.dumps(row) + "\n" + (bad if isinstance(bad, str) else json.dumps(bad)) + "\n")
        result = _power("--rows", str(path))
        error = [line for line in result.stderr.splitlines() if "error:" in line]
        assert result.returncode != 0 and len(error) == 1 and f"{path} line 2: " in error[0], result.stderr
        assert field in error[0] and "Traceback" not in result.stderr, result.stderr
    (tmp_path / "shuffled.jsonl").write_text(json.dumps({**row, "null": "shuffle"}) + "\n")
    for args, message in ((["--rows", str(tmp_path / "p.jsonl"), str(tmp_path / "shuffled.jsonl")], "one null"),
                          (["--rows", str(tmp_path / "p.jsonl"), "--out", str(tmp_path / "q.jsonl")], "no --out"),
                          (["--rows", str(tmp_path / "missing.jsonl")], "missing.jsonl"),
                          (["--rows", str(tmp_path / "p.jsonl"), str(tmp_path / "p.jsonl")], "given twice"),
                          (["--rows", str(tmp_path / "p.jsonl"), "--null", "shuffle"], "rows are of null none"),
                          ([], "at least one EREPS run directory")):
        result = _power(*args)
        assert result.returncode != 0 and message in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_the_halves_and_returns_tests_find_a_planted_context_effect_and_keep_near_their_level_without_one():
    """40 samples in 6 dimensions: an optimum moving 4.8 standard deviations over the range (2.4 either
    side of its middle) is found at 0.05 in about half the batches (so a thesis-protocol batch's power is
    small); no effect, at most the level's 5 % and a little sampling error."""
    q = np.full(40, 1 / 40)
    rates = {}
    for effect, main in ((0.0, 8.0), (4.0, 0.0)):
        rng = np.random.default_rng(7)
        p = np.array([[power.halves_test_p(s, z, R, q, 1.0), power.returns_p(level.features(s), z, R, q)]
                      for s, z, R in (level.simulated_batch(rng, effect, main) for _ in range(40))])
        rates[effect] = np.mean(p <= 0.05, axis=0)
    assert np.all(rates[0.0] <= 0.1), rates
    assert np.all(rates[4.0] >= 0.3), rates


def test_the_level_script_prints_each_tests_rejection_shares_and_refuses_a_bad_count():
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "context_test_level.py"), "20", "--fresh-stream"],
                            capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert result.returncode == 0, result.stderr
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert [r["test"] for r in rows] == ["halves", "returns"] and all(r["batches"] == 20 for r in rows)
    assert all(0 <= r["at_or_below_0.01"] <= r["at_or_below_0.05"] <= 1 for r in rows)
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "context_test_level.py"), "0"], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert bad.returncode == 2 and "batches" in bad.stderr and "Traceback" not in bad.stderr
