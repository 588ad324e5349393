"""The command line: each verb prints what it promises and fails with a named error."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from civic.cli import main


def civic(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "civic.cli", *args], capture_output=True, text=True)


def test_landscape_json_has_the_summary():
    out = civic("landscape", "--task", "insertion2d", "--contexts", "0.3,1.5", "--k-min", "1000", "--k-step", "4",
                "--k-count", "2", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["contexts"] == [0.3, 1.5] and len(data["best_stiffness"]) == 2
    assert data["least_successful_stiffness"] == [4000.0, 4000.0]  # 1000 N/m seats neither
    assert all(gap is not None for gap in data["seating_gap"])  # one seats, one does not: a gap per context


def test_bench_tick_prints_the_promised_keys():
    out = civic("bench", "tick", "--ticks", "200", "--components", "1,2", "--json")
    data = json.loads(out.stdout)
    assert {"tick_median_us", "tick_p99_us", "reference_median_us", "ratio"} <= set(data)
    assert [c["n_components"] for c in data["components"]] == [1, 2]


def test_compare_needs_summaries(tmp_path):
    assert main(["compare"]) == 2
    assert main(["compare", str(tmp_path), "--out", str(tmp_path / "plots")]) == 2


def test_train_rejects_bad_seeds(tmp_path, capsys):
    assert main(["train", "--task", "insertion2d", "--algo", "creps", "--seeds", "x", "--out", str(tmp_path / "out")]) == 2
    assert "seeds: expected" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_train_ereps_without_a_context_ridge_trains_and_records_0(tmp_path, capsys):
    """EREPS has no context features: not given, ``--context-ridge`` is 0 in the run's manifest
    and summary (given, it is refused: tests/civic/test_cli_errors.py)."""
    out = tmp_path / "run"
    assert main(["train", "--task", "insertion2d", "--algo", "ereps", "--seeds", "0", "--iterations", "1", "--rollouts",
                 "2", "--eval-contexts", "1", "--workers", "1", "--init-k0", "3000", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["algo"] == "ereps"
    for name in ("experiment.json", "summary.json"):
        assert json.loads((out / name).read_text())["protocol"]["context_ridge"] == 0.0


def test_bench_train_reports_rates_and_the_speedup():
    out = civic("bench", "train", "--task", "insertion2d", "--workers", "1", "--batches", "1", "--rollouts", "2", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert [r["workers"] for r in data["results"]] == [1] and data["speedup"] == 1.0
    assert data["results"][0]["rollouts"] == 2 and data["results"][0]["steps"] > 0
