"""``scripts/compare_learners.py``: two learners' run directories compared, a refusal in one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run_dir(path: Path, returns: list[float], to_95: list) -> str:
    path.mkdir(parents=True)
    (path / "summary.json").write_text(json.dumps({"seeds": list(range(len(returns))), "rollouts_to_95": to_95,
                                                   "final_eval_return": returns,
                                                   "final_eval_success": [0.5] * len(returns)}))
    return str(path)


def _compare(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "compare_learners.py"), *args], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)


def test_one_seed_each_is_refused_in_one_line_and_two_compare_as_standard_json(tmp_path):
    one = _compare(f"creps={_run_dir(tmp_path / 'c1', [-10.0], [None])}",
                   f"ereps={_run_dir(tmp_path / 'e1', [-20.0], [30])}")
    assert one.returncode != 0 and one.stdout == ""
    assert one.stderr == ("compare_learners.py: error: compare: expected at least 2 seeds of each learner for an "
                          "interval, got 1 of creps and 1 of ereps\n"), one.stderr
    two = _compare(f"creps={_run_dir(tmp_path / 'c2', [-10.0, -11.0], [None, None])}",
                   f"ereps={_run_dir(tmp_path / 'e2', [-20.0, -21.0], [30, 40])}")
    assert two.returncode == 0, two.stderr
    result = json.loads(two.stdout, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    assert result["creps"]["median_rollouts_to_95"] is None and result["ereps"]["median_rollouts_to_95"] == 35.0


def test_a_malformed_run_directory_is_refused_in_one_line_naming_the_file(tmp_path):
    """A summary that is not JSON, lacks a list, or a seed's checkpoint without its history: one line
    naming the file or field, no traceback."""
    good = f"ereps={_run_dir(tmp_path / 'good', [-20.0, -21.0], [30, 40])}"
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "summary.json").write_text("{")
    (tmp_path / "partial").mkdir()
    (tmp_path / "partial" / "summary.json").write_text(json.dumps({"seeds": [0]}))
    (tmp_path / "edited" / "seed_0").mkdir(parents=True)
    (tmp_path / "edited" / "seed_0" / "checkpoint.json").write_text(json.dumps({"iteration": 3}))
    (tmp_path / "edited" / "seed_abc").mkdir()
    for run, message in (("broken", "broken/summary.json unreadable"),
                         ("partial", "partial/summary.json: rollouts_to_95: expected a list (one per seed), got None"),
                         ("edited", "edited/seed_0/checkpoint.json: expected a civic train checkpoint")):
        result = _compare(f"creps={tmp_path / run}", good)
        assert result.returncode != 0 and result.stdout == "", result.stdout
        assert result.stderr.startswith("compare_learners.py: error: run: ") and message in result.stderr, result.stderr
        assert len(result.stderr.splitlines()) == 1, result.stderr
