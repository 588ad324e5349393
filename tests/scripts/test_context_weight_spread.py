"""``scripts/context_weight_spread.py``: the context weights' reach and a specialist's distance, in the
run's own exploration widths, from known policies."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from learner.policy import policy_of
from learner.trainer import TrainConfig, make_learner

from .test_specialists import ROOT


def _write(run, seed: int, config: TrainConfig, W=None, std: float | None = None) -> None:
    learner = make_learner(config)
    if W is not None:
        learner.W = np.asarray(W, dtype=float)
    if std is not None:
        learner.cov = std**2 * np.eye(learner.dim)
    (run / f"seed_{seed}").mkdir(parents=True)
    (run / f"seed_{seed}" / "policy.json").write_text(json.dumps(policy_of(config, learner).to_dict()))


def test_the_reach_and_the_distance_are_in_the_runs_exploration_widths(tmp_path):
    creps = TrainConfig(task="insertion2d", algo="creps", seed=0)
    ereps = TrainConfig(task="insertion2d", algo="ereps", seed=0, context_min=0.3, context_max=0.3)
    d = make_learner(creps).dim
    W = np.zeros((3, d))
    W[1, 4] = 0.02  # one context weight of 0.02, the search's width 0.01: a reach of 2
    _write(tmp_path / "run", 0, creps, W, std=0.01)
    _write(tmp_path / "spec", 0, ereps, np.full((1, d), 0.5))  # the specialist's mean 0.5 in every entry
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "context_weight_spread.py"), str(tmp_path / "run"),
                             "--specialist", f"0.3={tmp_path / 'spec'}"], capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert result.returncode == 0, result.stderr
    row, *medians = [json.loads(line) for line in result.stdout.splitlines()]
    assert row["context_reach"] == 2.0 and row["median_std"] == 0.01
    from learner.policy import load_policy

    mean = load_policy(tmp_path / "run" / "seed_0").learner().mean(0.3)
    assert np.isclose(row["specialist_distance"], np.sqrt(np.mean(((mean - 0.5) / 0.01) ** 2)))
    assert {m["median"] for m in medians} == {"context_reach", "median_std", "specialist_distance"}
    missing = subprocess.run([sys.executable, str(ROOT / "scripts" / "context_weight_spread.py"), str(tmp_path / "none")],
                             capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert missing.returncode == 2 and "holds no seed_<n> directory" in missing.stderr and "Traceback" not in missing.stderr
