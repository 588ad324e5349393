"""``civic rollout --policy RUN`` runs a learned policy's mean at a context: the same episode the
trainer's last evaluation ran there; a policy of another task, or a path that holds none, is a
one-line error naming ``--policy``."""

from __future__ import annotations

import json

from civic.cli import main


def test_a_learned_policy_at_a_context_repeats_the_trainers_last_evaluation(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--task", "insertion2d", "--algo", "creps", "--seeds", "0", "--iterations", "1",
                 "--rollouts", "3", "--eval-contexts", "1", "--workers", "1", "--out", str(run), "--json"]) == 0
    last = json.loads((run / "seed_0" / "rollouts.jsonl").read_text().splitlines()[-1])
    assert last["kind"] == "eval" and last["iteration"] == 1
    capsys.readouterr()
    assert main(["rollout", "--task", "insertion2d", "--context", repr(last["context"]), "--policy",
                 str(run / "seed_0"), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["policy_source"]["seed"] == 0 and "fixed_stiffness" not in result
    assert result["success"] == last["success"]
    assert abs(result["return"] - last["return"]) <= 1e-9 * abs(last["return"])
    assert main(["rollout", "--task", "insertion_panda", "--context", "0.5", "--policy", str(run)]) == 2
    error = capsys.readouterr().err
    assert error.startswith("civic: error: argument --policy:") and "'insertion2d'" in error and "insertion_panda" in error
    assert main(["rollout", "--task", "insertion2d", "--context", "0.5", "--policy", str(tmp_path / "none")]) == 2
    error = capsys.readouterr().err
    assert error.startswith("civic: error: argument --policy:") and "none" in error
