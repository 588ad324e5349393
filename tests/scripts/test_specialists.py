"""``scripts/specialists.py``: runs that cannot be compared are refused in one line, before any rollout."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run_dir(path: Path, task: str, low: float, high: float) -> str:
    path.mkdir(parents=True)
    (path / "experiment.json").write_text(json.dumps({"task": task, "algo": "ereps", "seeds": [0],
                                                      "protocol": {"context_min": low, "context_max": high}}))
    return str(path)


def _specialists(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "specialists.py"), *args], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)


def test_a_specialist_trained_elsewhere_a_generalist_trained_elsewhere_or_a_run_on_another_task_is_refused(tmp_path):
    at_03 = _run_dir(tmp_path / "spec03", "insertion2d", 0.3, 0.3)
    at_09 = _run_dir(tmp_path / "spec09", "insertion2d", 0.9, 0.9)
    generalist = _run_dir(tmp_path / "gen", "insertion2d", 0.3, 1.5)
    narrow = _run_dir(tmp_path / "narrow", "insertion2d", 0.3, 0.6)
    other_task = _run_dir(tmp_path / "frag", "fragile2d", 0.3, 1.5)
    refusals = {
        (f"0.9={at_03}", generalist): f"--specialist 0.9={at_03}: {at_03} was trained on frictions [0.3, 0.3], "
                                      f"expected 0.9 alone",
        (f"0.3={generalist}", generalist): f"--specialist 0.3={generalist}: {generalist} was trained on frictions "
                                           f"[0.3, 1.5], expected 0.3 alone",
        (f"0.9={at_09}", narrow): f"{narrow}: trained on frictions [0.3, 0.6], expected a range holding every "
                                  f"specialist's friction, not 0.9",
        (f"0.3={at_03}", other_task): f"runs: expected one task, got {at_03}: insertion2d, {other_task}: fragile2d",
    }
    for (specialist, run), message in refusals.items():
        result = _specialists("--specialist", specialist, run)
        assert (result.returncode != 0, result.stdout, result.stderr) == (True, "", f"specialists.py: error: {message}\n")
    missing = _specialists("--specialist", f"0.3={tmp_path / 'none'}", generalist)
    assert missing.returncode != 0 and "experiment.json" in missing.stderr and "Traceback" not in missing.stderr


def _variant(tmp_path: Path, name: str) -> Path:
    """A copy of the shipped insertion2d task file under ``name`` (its robot the shipped one)."""
    text = (ROOT / "tasks" / "insertion2d.toml").read_text()
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('name = "insertion2d"', f'name = "{name}"', 1))
    return path


def _seeded_run(path: Path, task: str, low: float, high: float, seeds: int = 2) -> str:
    """A run directory whose seeds hold the shipped quickstart-like policy (the initial mean), of ``task``."""
    from learner.policy import policy_of
    from learner.trainer import TrainConfig, make_learner

    run = _run_dir(path, task, low, high)
    for seed in range(seeds):
        config = TrainConfig(task=task, algo="ereps", seed=seed, context_min=low, context_max=high)
        (path / f"seed_{seed}").mkdir()
        (path / f"seed_{seed}" / "policy.json").write_text(json.dumps(policy_of(config, make_learner(config)).to_dict()))
    return run


def test_a_run_whose_task_file_is_gone_is_refused_naming_the_run(tmp_path):
    gone = _run_dir(tmp_path / "gone", str(tmp_path / "deleted.toml"), 0.3, 1.5)
    at_09 = _run_dir(tmp_path / "spec09", "insertion2d", 0.9, 0.9)
    result = _specialists("--specialist", f"0.9={at_09}", gone)
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr == f"specialists.py: error: run: {gone}/experiment.json: no file {tmp_path / 'deleted.toml'}\n"


def test_one_task_is_one_file_content_a_path_to_the_shipped_file_is_its_name(tmp_path):
    at_09 = _run_dir(tmp_path / "spec09", "insertion2d", 0.9, 0.9)
    by_path = _run_dir(tmp_path / "bypath", str(ROOT / "tasks" / "insertion2d.toml"), 0.3, 1.5)
    same_name = tmp_path / "insertion2d.toml"  # a copy edited but not renamed: another task of the same name
    same_name.write_text((ROOT / "tasks" / "insertion2d.toml").read_text().replace("alpha = 1.0", "alpha = 2.0"))
    edited = _run_dir(tmp_path / "edited", str(same_name), 0.3, 1.5)
    accepted = _specialists("--specialist", f"0.9={at_09}", by_path)
    assert "expected one task" not in accepted.stderr and "holds no seed_<n>" in accepted.stderr, accepted.stderr
    refused = _specialists("--specialist", f"0.9={at_09}", edited)
    assert refused.stderr == (f"specialists.py: error: runs: expected one task, got {at_09}: insertion2d "
                              f"({ROOT / 'tasks' / 'insertion2d.toml'}), {edited}: insertion2d ({same_name})\n"), \
        refused.stderr


def test_every_run_s_policies_are_read_before_any_rollout(tmp_path):
    at_03 = _seeded_run(tmp_path / "spec03", "insertion2d", 0.3, 0.3)
    at_09 = _run_dir(tmp_path / "spec09", "insertion2d", 0.9, 0.9)  # no seeds
    generalist = _seeded_run(tmp_path / "gen", "insertion2d", 0.3, 1.5)
    result = _specialists("--workers", "1", "--specialist", f"0.3={at_03}", "--specialist", f"0.9={at_09}", generalist)
    assert result.returncode != 0 and result.stdout == "", result.stdout  # not the row at 0.3, then the error
    assert result.stderr == (f"specialists.py: error: run: {at_09} holds no seed_<n> directory (expected a civic "
                             f"train run directory)\n"), result.stderr


def test_runs_of_a_task_file_variant_are_rolled_out_on_that_task(tmp_path):
    task = str(_variant(tmp_path, "my_slot"))
    at_09 = _seeded_run(tmp_path / "spec09", task, 0.9, 0.9)
    generalist = _seeded_run(tmp_path / "gen", task, 0.3, 1.5)
    result = _specialists("--workers", "1", "--specialist", f"0.9={at_09}", generalist)
    assert result.returncode == 0, result.stderr
    row = json.loads(result.stdout)
    assert row["context"] == 0.9 and len(row["specialist_returns"]) == 2 and len(row["runs"][generalist]["returns"]) == 2


def test_cross_rolls_every_specialist_set_out_at_every_specialists_friction(tmp_path):
    """``--cross`` without generalists: one row per (trained, at) pair, each seed's return there; the
    initial mean, the same policy in both sets, returns the same at one friction whichever set holds it."""
    at_03 = _seeded_run(tmp_path / "spec03", "insertion2d", 0.3, 0.3)
    at_15 = _seeded_run(tmp_path / "spec15", "insertion2d", 1.5, 1.5)
    result = _specialists("--workers", "1", "--cross", "--specialist", f"0.3={at_03}", "--specialist", f"1.5={at_15}")
    assert result.returncode == 0, result.stderr
    rows = {(row["trained"], row["at"]): row for row in map(json.loads, result.stdout.splitlines())}
    assert set(rows) == {(0.3, 0.3), (0.3, 1.5), (1.5, 0.3), (1.5, 1.5)}
    assert all(len(row["returns"]) == 2 for row in rows.values())
    assert rows[0.3, 1.5]["returns"] == rows[1.5, 1.5]["returns"] and rows[0.3, 0.3]["returns"] == rows[1.5, 0.3]["returns"]
    assert rows[0.3, 0.3]["returns"] != rows[0.3, 1.5]["returns"]  # the friction changes the rollout
    neither = _specialists("--specialist", f"0.3={at_03}")
    assert neither.returncode == 2 and "expected generalist runs, or --cross" in neither.stderr


def test_a_friction_given_twice_an_empty_name_or_a_seed_pooled_twice_is_refused(tmp_path):
    """Each refused in one line before any rollout: two sets at one friction (``--cross`` printed each
    pair twice), ``DIR,`` (read ``./experiment.json``), and one seed pooled twice (counted twice in
    the median and the bootstrap)."""
    at_03 = _seeded_run(tmp_path / "spec03", "insertion2d", 0.3, 0.3, seeds=1)
    again = _seeded_run(tmp_path / "spec03b", "insertion2d", 0.3, 0.3, seeds=1)
    generalist = _run_dir(tmp_path / "gen", "insertion2d", 0.3, 1.5)
    refusals = {
        ("--cross", "--specialist", f"0.3={at_03}", "--specialist", f"0.3={again}"):
            "--specialist: 0.3 given twice; expected one set of specialists per friction (pool their runs as 0.3=DIR,DIR)",
        ("--specialist", f"0.3={at_03},", generalist): f"{at_03},: expected DIR[,DIR...], got an empty directory name",
        ("--specialist", f"0.3={at_03}", f"{generalist},"): f"{generalist},: expected DIR[,DIR...], got an empty "
                                                           f"directory name",
        ("--specialist", f"0.3={at_03},{again}", generalist): f"{at_03},{again}: seed_0 is in both {at_03} and "
                                                              f"{again}; expected each seed pooled once",
    }
    for args, message in refusals.items():
        result = _specialists(*args)
        assert (result.returncode, result.stdout, result.stderr) == (1, "", f"specialists.py: error: {message}\n")


def test_a_seed_still_training_is_refused_not_rolled_out_at_its_checkpoint(tmp_path):
    """A seed with a checkpoint short of its iterations and no policy.json (a run still training, or
    cut short) is not a final policy."""
    from learner.trainer import TrainConfig, make_learner

    at_03 = _seeded_run(tmp_path / "spec03", "insertion2d", 0.3, 0.3, seeds=1)
    generalist = _run_dir(tmp_path / "gen", "insertion2d", 0.3, 1.5)
    config = TrainConfig(task="insertion2d", algo="ereps", seed=0, iterations=3)
    (tmp_path / "gen" / "seed_0").mkdir()
    state = {"config": {**config.__dict__}, "iteration": 2, "learner": make_learner(config).state_dict()}
    (tmp_path / "gen" / "seed_0" / "checkpoint.json").write_text(json.dumps(state))
    result = _specialists("--specialist", f"0.3={at_03}", generalist)
    assert (result.returncode, result.stdout) == (1, ""), result.stderr
    assert result.stderr == (f"specialists.py: error: run: {generalist}/seed_0 has not finished (its checkpoint at "
                             f"iteration 2 of 3, no policy.json); expected a finished seed's final policy\n")
    state["iteration"] = 4  # finished: its checkpoint is its final policy
    (tmp_path / "gen" / "seed_0" / "checkpoint.json").write_text(json.dumps(state))
    assert "has not finished" not in _specialists("--workers", "1", "--specialist", f"0.3={at_03}", generalist).stderr
