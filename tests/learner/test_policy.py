"""Policy files: civic train exports them, --init reads a run directory, a seed directory's
checkpoint or the file itself, and a malformed file names its field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from learner.clients import InProcessClient
from learner.experiment import run_experiment
from learner.policy import load_policy


def test_train_exports_the_policy_a_session_starts_from(tmp_path):
    client = InProcessClient(workers=1)
    try:
        summary = run_experiment("insertion2d", "creps", [0, 1], tmp_path, client=client, quiet=True,
                                 iterations=1, rollouts=3, eval_contexts=1)
    finally:
        client.close()
    best = summary["policy"]["seed"]
    from_run = load_policy(tmp_path)
    from_file = load_policy(tmp_path / f"seed_{best}" / "policy.json")
    (tmp_path / f"seed_{best}" / "policy.json").unlink()
    from_checkpoint = load_policy(tmp_path / f"seed_{best}")  # an older run: only the checkpoint
    for policy in (from_file, from_checkpoint):
        np.testing.assert_array_equal(np.asarray(policy.W), np.asarray(from_run.W))
        np.testing.assert_array_equal(np.asarray(policy.cov), np.asarray(from_run.cov))
    assert from_run.task == "insertion2d" and from_run.source["seed"] == best
    learner = from_run.learner(epsilon=1.0, reuse=3, prior_strength=3.0)
    np.testing.assert_array_equal(learner.W, np.asarray(from_run.W))
    np.testing.assert_array_equal(learner.cov, np.asarray(from_run.cov))


def test_a_malformed_policy_names_the_field(tmp_path):
    path = tmp_path / "policy.json"
    path.write_text(json.dumps({"schema": 1, "kind": "civic.policy", "task": "insertion2d", "algo": "creps",
                                "W": [[0.0, 0.0, 0.0]], "cov": [[1.0]], "family": {}}))
    with pytest.raises(ValueError, match=r"policy.json.W, cov: expected finite \(m, d\) and \(d, d\) arrays"):
        load_policy(path)
    path.write_text('{"kind": "something else"}')
    with pytest.raises(ValueError, match="expected a civic policy"):
        load_policy(path)
    with pytest.raises(FileNotFoundError, match="neither policy.json nor checkpoint.json"):
        load_policy(tmp_path / "..")
