"""``scripts/context_swap.py`` and ``scripts/policy_grid.py``: runs of a task file's variant roll out on
that task, and two different task files of one name are refused before any rollout."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from learner.policy import seed_policies, tasks_of

from .test_specialists import ROOT, _seeded_run, _variant


def _script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / name), "--workers", "1", *args], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)


def test_a_task_file_variant_is_rolled_out_by_context_swap_and_policy_grid(tmp_path):
    """Both scripts built a client of the shipped tasks only: 'task: expected one of [...], got my_slot'."""
    run = _seeded_run(tmp_path / "gen", str(_variant(tmp_path, "my_slot")), 0.3, 1.5)
    swap = _script("context_swap.py", "--contexts", "0.3,1.5", run)
    assert swap.returncode == 0, swap.stderr
    assert json.loads(swap.stdout)["seeds"] == 2
    grid = _script("policy_grid.py", "--contexts", "3", run)
    assert grid.returncode == 0, grid.stderr
    assert [row["of"] for row in json.loads(grid.stdout)["seeds"]] == [3, 3]


def test_two_task_files_of_one_name_are_refused_naming_both(tmp_path):
    first = _seeded_run(tmp_path / "a", str(_variant(tmp_path, "my_slot")), 0.3, 1.5)
    other = tmp_path / "other"
    other.mkdir()
    edited = _variant(other, "my_slot")
    edited.write_text(edited.read_text().replace("alpha = 1.0", "alpha = 2.0"))
    second = _seeded_run(tmp_path / "b", str(edited), 0.3, 1.5)
    with pytest.raises(ValueError, match=r"task: two different task files named 'my_slot': .*my_slot.toml and "
                                         r".*other/my_slot.toml"):
        tasks_of(seed_policies(first) + seed_policies(second))
    refused = _script("context_swap.py", first, second)
    assert refused.returncode != 0 and refused.stdout == "" and "two different task files" in refused.stderr
