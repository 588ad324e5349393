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


def test_a_specialist_trained_elsewhere_or_a_run_on_another_task_is_refused_naming_it(tmp_path):
    at_03 = _run_dir(tmp_path / "spec03", "insertion2d", 0.3, 0.3)
    generalist = _run_dir(tmp_path / "gen", "insertion2d", 0.3, 1.5)
    other_task = _run_dir(tmp_path / "frag", "fragile2d", 0.3, 1.5)
    wrong_friction = _specialists("--specialist", f"0.9={at_03}", generalist)
    assert wrong_friction.returncode != 0 and wrong_friction.stdout == ""
    assert wrong_friction.stderr == (f"specialists.py: error: --specialist 0.9={at_03}: {at_03} was trained on frictions "
                                     f"[0.3, 0.3], expected 0.9 alone\n"), wrong_friction.stderr
    generalist_as_specialist = _specialists("--specialist", f"0.3={generalist}", generalist)
    assert "was trained on frictions [0.3, 1.5], expected 0.3 alone" in generalist_as_specialist.stderr
    mixed = _specialists("--specialist", f"0.3={at_03}", other_task)
    assert mixed.returncode != 0 and mixed.stdout == ""
    assert mixed.stderr == (f"specialists.py: error: runs: expected one task, got {at_03}: insertion2d, "
                            f"{other_task}: fragile2d\n"), mixed.stderr
    missing = _specialists("--specialist", f"0.3={tmp_path / 'none'}", generalist)
    assert missing.returncode != 0 and "experiment.json" in missing.stderr and "Traceback" not in missing.stderr
