"""``scripts/context_test_power.py``: a recorded EREPS run replays to its own means, a log that does not is
refused, and the two new tests find a planted context effect and stay near their level without one."""

from __future__ import annotations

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


def test_a_log_whose_returns_were_edited_does_not_replay_and_is_refused(ereps_run, tmp_path):
    edited = tmp_path / "edited"
    (edited / "seed_0").mkdir(parents=True)
    for name in ("checkpoint.json", "rollouts.jsonl"):
        text = (ereps_run / "seed_0" / name).read_text()
        if name == "rollouts.jsonl":
            rows = [json.loads(line) for line in text.splitlines()]
            first = next(r for r in rows if r["kind"] == "train")
            first["return"] = first["return"] + 500.0
            text = "".join(json.dumps(r) + "\n" for r in rows)
        (edited / "seed_0" / name).write_text(text)
    result = _power(str(edited))
    assert result.returncode != 0 and "left its recorded mean at iteration 1" in result.stderr
    assert "Traceback" not in result.stderr
    creps = _power(str(tmp_path / "none"))
    assert creps.returncode != 0 and "no seed_<n> directory" in creps.stderr


def _batch(rng: np.random.Generator, effect: float, main: float, n: int = 40, d: int = 6):
    """Contexts, whitened deviations, z-scored returns of a context-free sampler: the best deviation is
    ``effect * (s - 0.9)`` along the first axis, the context's main effect ``-main * s``."""
    s = rng.uniform(0.3, 1.5, n)
    z = rng.standard_normal((n, d))
    R = -np.sum((z - np.outer(effect * (s - 0.9), np.eye(d)[0])) ** 2, axis=1) - main * s
    return s, z, (R - R.mean()) / R.std()


def test_the_halves_and_returns_tests_find_a_planted_context_effect_and_keep_near_their_level_without_one():
    """40 samples in 6 dimensions: an optimum moving 2.4 standard deviations over the range is found at
    0.05 in about half the batches (so a thesis-protocol batch's power is small); no effect, about 5 %."""
    features = lambda s: np.stack([np.exp(-((s - c) / 1.2) ** 2) for c in (0.3, 1.5)], axis=1)
    q = np.full(40, 1 / 40)
    rates = {}
    for effect, main in ((0.0, 8.0), (4.0, 0.0)):
        rng = np.random.default_rng(7)
        p = np.array([[power.halves_p(s, z, R, q, 1.0), power.returns_p(features(s), z, R, q)]
                      for s, z, R in (_batch(rng, effect, main) for _ in range(40))])
        rates[effect] = np.mean(p <= 0.05, axis=0)
    assert np.all(rates[0.0] <= 0.15), rates
    assert np.all(rates[4.0] >= 0.3), rates
