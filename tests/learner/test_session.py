"""Whole operator-guided sessions on the embedded MuJoCo gateway, driven by the simulated operator:
the thesis's budget reaches 0.9 success on the catalogue's parts from a soft start, and a
simulation-trained --init needs fewer robot rollouts."""

from __future__ import annotations

import json
from tasks import load_task
from pathlib import Path

import numpy as np
import pytest

from learner.catalogue import load_catalogue
from learner.clients import InProcessClient
from learner.operator import SimulatedOperator
from learner.policy import export_trainer, load_policy
from learner.robot_link import InProcessRobot
from learner.session import Session, SessionConfig
from learner.trainer import TrainConfig, Trainer

FRICTION = load_task("insertion2d").context  # the shipped tasks' context: friction in [0.3, 1.5]

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SOFT_K0 = 2000.0  # N/m: z = 0 then seats the two most slippery ranked parts and fails the other three


@pytest.fixture(scope="module")
def robot():
    return InProcessRobot("insertion2d")


@pytest.fixture(scope="module")
def cold(robot, tmp_path_factory):
    catalogue = load_catalogue(EXAMPLES / "parts_ranked.toml", FRICTION)
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=1, k0_ref=SOFT_K0), catalogue)
    operator = SimulatedOperator(robot, catalogue, seed=1)
    out = tmp_path_factory.mktemp("cold")
    return Session(out, robot, operator, config).run(stop_at_success=0.9), out, operator


def test_a_ranked_session_reaches_the_goal_within_the_thesis_budget(cold):
    summary, out, operator = cold
    assert summary["initial_eval"]["success"] < 0.9  # the goal is not reached before learning
    assert summary["final_eval_success"][0] >= 0.9
    assert summary["rollouts_to_success"] is not None and summary["rollouts_to_success"] <= 25 * 10
    assert sum(p["final_success"] for p in summary["parts"].values()) >= 5 * 0.9
    # every batch covered the catalogue, and the operator mounted what the learner asked for
    records = [json.loads(line) for line in (out / "journal.jsonl").read_text().splitlines()]
    starts = [r for r in records if r["type"] == "rollout_start" and r["purpose"] == "train"]
    for it in range(summary["iterations_done"]):
        assert {r["part"] for r in starts if r["iteration"] == it} == set(summary["parts"])
    assert len(operator.mounted) == sum(r["type"] == "rollout_start" for r in records)
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["parts"] == json.loads(json.dumps(summary["parts"]))
    from learner.versions import package_versions

    assert on_disk["versions"] == package_versions() and on_disk["versions"]["mujoco"]  # as civic train's summary


def test_a_simulation_trained_init_needs_fewer_robot_rollouts(cold, robot, tmp_path):
    cold_summary, _, _ = cold
    client = InProcessClient(workers=1)
    try:  # the thesis's outlook: train in simulation (continuous contexts), start the robot from it
        trainer = Trainer(TrainConfig(task="insertion2d", algo="creps", seed=7, iterations=3, rollouts=10,
                                      eval_contexts=2, k0_ref=SOFT_K0), client, tmp_path / "sim")
        trainer.run()
    finally:
        client.close()
    export_trainer(trainer, tmp_path / "sim" / "policy.json")
    catalogue = load_catalogue(EXAMPLES / "parts_ranked.toml", FRICTION)
    init = load_policy(tmp_path / "sim")
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=1, k0_ref=SOFT_K0), catalogue, init)
    warm = Session(tmp_path / "warm", robot, SimulatedOperator(robot, catalogue, seed=1), config).run(stop_at_success=0.9)
    assert warm["final_eval_success"][0] is None or warm["final_eval_success"][0] >= 0.9
    assert warm["rollouts_to_success"] is not None
    assert warm["rollouts_to_success"] < cold_summary["rollouts_to_success"]
    np.testing.assert_allclose(np.asarray(init.W), trainer.learner.W)


def test_skipped_parts_are_replaced_and_not_evaluated(robot, tmp_path):
    catalogue = load_catalogue(EXAMPLES / "parts_friction.toml", FRICTION)
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=2, iterations=1, rollouts=4), catalogue)
    operator = SimulatedOperator(robot, catalogue, unavailable=("brass",), seed=2)
    summary = Session(tmp_path, robot, operator, config).run()
    assert summary["parts"]["brass"]["final_success"] is None and summary["parts"]["brass"]["train_rollouts"] == 0
    assert summary["train_rollouts"] == 4 and "brass" not in {name for name, _ in operator.mounted}
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()]
    skips = [r for r in records if r["type"] == "answer" and r["answer"] == "skip"]
    assert skips and all(r["type"] != "rollout_start" or r["part"] != "brass" for r in records)


def test_the_simulated_operator_mounts_the_true_friction_not_the_rank_context(robot, tmp_path):
    from gateway.protocol import RolloutRequest
    from gateway.service import Gateway
    from learner.catalogue import parse_catalogue

    catalogue = parse_catalogue({"part": [{"name": "mislabelled", "rank": 1}]}, context=FRICTION)  # one rank: context 0.9
    assert catalogue.contexts.tolist() == [0.9]
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=0, iterations=1, rollouts=1,
                                       k0_ref=SOFT_K0), catalogue)
    operator = SimulatedOperator(robot, catalogue, true_friction={"mislabelled": 0.3})
    Session(tmp_path, robot, operator, config).run()
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()]
    start = next(r for r in records if r["type"] == "rollout_start")
    result = next(r for r in records if r["type"] == "rollout_result")["result"]
    assert start["context"] == 0.9  # what the learner believes
    gateway = Gateway()
    at = {mu: gateway.handle(RolloutRequest("insertion2d", mu, start["params"])) for mu in (0.3, 0.9)}
    assert result["return"] == at[0.3].return_ != at[0.9].return_  # what the physics had
    assert result["success"] == at[0.3].success


def test_a_journal_from_before_a_training_field_existed_keeps_that_fields_earlier_value():
    """A session journaled before ``kl_grid``, ``context_ridge``, ``min_std`` and the context range
    existed resumes with the values it ran with (``EARLIER_FIELDS``), not today's defaults, or its
    replay would diverge from the journal."""
    today = SessionConfig(train=TrainConfig(task="insertion2d", algo="creps", seed=1),
                          catalogue=load_catalogue("examples/parts_ranked.toml", FRICTION)).to_dict()
    for field in ("kl_grid", "context_ridge", "min_std", "context_min", "context_max"):
        del today["train"][field]
    train = SessionConfig.from_dict(today).train
    assert (train.kl_grid, train.context_ridge, train.min_std, train.context_min, train.context_max) == \
        (0, 0.0, 0.0007, 0.3, 1.5)


def test_a_rollout_that_faults_the_robot_is_recovered_by_the_operator_and_not_learned_from(tmp_path, monkeypatch):
    """A fault mid-episode (here the backend's state read raising once, as a dropped link does)
    left the gateway in fault and the session failed at its next home(); now the operator is asked
    to recover, the journal says which fault, the rollout defaults to discard, and the session ends."""
    robot = InProcessRobot("insertion2d")
    catalogue = load_catalogue(EXAMPLES / "parts_ranked.toml", FRICTION)
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=2, k0_ref=SOFT_K0, iterations=1,
                                       rollouts=2), catalogue)
    backend, reads = robot.gateway.backend, {"n": 0}
    read = backend.read

    def drops_once():
        reads["n"] += 1
        if reads["n"] == 60:
            raise OSError("link dropped")
        return read()

    monkeypatch.setattr(backend, "read", drops_once)
    summary = Session(tmp_path, robot, SimulatedOperator(robot, catalogue, seed=2), config).run()
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()]
    faults = [r for r in records if r["type"] == "estop" and "fault" in r]
    assert len(faults) == 1 and "link dropped" in faults[0]["fault"]
    faulted = faults[0]["where"].removeprefix("rollout ")
    assert any(r["type"] == "recovered" for r in records)
    assert [r["label"] for r in records if r["type"] == "outcome" and r["rollout"] == faulted] == ["discard"]
    assert summary["iterations_done"] == 1 and robot.gateway.status()["state"] != "fault"


def test_an_init_policy_of_the_same_task_given_by_path_or_by_name_is_accepted(tmp_path):
    """``civic train --task tasks/insertion2d.toml`` stores the file's path; ``civic session --task
    insertion2d --init`` of that policy is the same task (and the other way round). An edited copy
    of one name, or another task, is refused naming both files."""
    from learner.policy import policy_of
    from learner.trainer import make_learner

    shipped = load_task("insertion2d").path
    catalogue = load_catalogue(EXAMPLES / "parts_ranked.toml", FRICTION)

    def policy(task: str):
        config = TrainConfig(task=task, algo="creps", seed=0)
        return policy_of(config, make_learner(config))

    by_path, by_name = policy(str(shipped)), policy("insertion2d")
    assert SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=0), catalogue, by_path).init is by_path
    assert SessionConfig(TrainConfig(task=str(shipped), algo="creps", seed=0), catalogue, by_name).init is by_name
    edited = tmp_path / "insertion2d.toml"
    edited.write_text(shipped.read_text().replace("alpha = 1.0", "alpha = 2.0"))
    with pytest.raises(ValueError, match=rf"^init: a policy of task 'insertion2d' \({edited}\), expected "
                                         rf"'insertion2d' \({shipped}\)$"):
        SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=0), catalogue, policy(str(edited)))
    with pytest.raises(ValueError, match=r"^init: a policy of task 'fragile2d' "):
        SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=0), catalogue, policy("fragile2d"))


@pytest.mark.parametrize("field, value", [("context_sampling", "ends"), ("context_open_success", 1.0)])
def test_a_session_refuses_training_fields_it_would_ignore(field, value):
    """A session's frictions are the catalogue's parts and its batches open no context step: the
    trainer's batch fields given to one are refused, naming the field, not silently dropped."""
    catalogue = load_catalogue(EXAMPLES / "parts_ranked.toml", FRICTION)
    with pytest.raises(ValueError, match=f"train.{field}: a session draws its contexts from the catalogue.*got {value!r}"):
        SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=1, **{field: value}), catalogue)
