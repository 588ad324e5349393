"""A session through a robot gateway over Zenoh on loopback: rollouts as queries, the e-stop as a
put the gateway obeys, recover and status as queries."""

from __future__ import annotations

import json
import threading
import time

import pytest

from tasks import load_task
from gateway.zenoh_server import GatewayServer
from hal.zenoh_session import open_session
from learner.catalogue import parse_catalogue
from learner.operator import SimulatedOperator
from learner.robot_link import InProcessRobot, ZenohRobot
from learner.session import Session, SessionConfig
from learner.trainer import TrainConfig
from tests.gateway.zenoh_helpers import ROOT, free_endpoint
from tests.learner.operators import EstopOnce

FRICTION = load_task("insertion2d").context  # the shipped tasks' context: friction in [0.3, 1.5]


@pytest.fixture
def served():
    endpoint = free_endpoint()
    robot = InProcessRobot("insertion2d")
    server = GatewayServer(robot, open_session(None, listen=[endpoint]), "bench2d").start()
    remote = ZenohRobot("bench2d", open_session(None, listen=[], connect=[endpoint]))
    yield robot, server, remote
    remote.close()
    remote.session.close()
    server.close()


def test_a_session_runs_through_a_zenoh_gateway(served, tmp_path):
    robot, server, remote = served
    catalogue = parse_catalogue({"part": [{"name": "felt", "friction": 0.4}, {"name": "rubber", "friction": 1.3}]}, context=FRICTION)
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=3, iterations=1, rollouts=2), catalogue)
    operator = EstopOnce(robot, catalogue, seed=3)  # mounts in the served simulation
    summary = Session(tmp_path, remote, operator, config).run()
    assert summary["complete"] and summary["train_rollouts"] == 2
    assert server.counts["episodes"] == 2 + 2 + 2  # initial evaluation, training, evaluation
    assert server.counts["estops"] == 1 and server.counts["recovers"] == 1 and robot.estops
    assert remote.status()["state"] == "ready"
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()]
    assert [r["where"] for r in records if r["type"] == "estop"] == ["mount felt"]


class EstopInMotion(SimulatedOperator):
    """A simulated operator who presses the e-stop while the first rollout moves on the gateway."""

    session = None
    server = None

    def motion(self, rollout):
        if rollout is not None and self.session is not None and not getattr(self, "pressed", False):
            self.pressed = True

            def press() -> None:
                # until the episode runs: the server holds the request from its arrival, but under load
                # the gateway may reach 'running' much later, and an e-stop before that refuses the
                # rollout (no episode to abort), which is not what this test is about
                while self.server.status()["state"] != "running":
                    time.sleep(0.001)
                self.session.estop("operator in motion")

            threading.Thread(target=press, daemon=True).start()


@pytest.fixture
def served_long(tmp_path):
    """``served`` on a variant of insertion2d whose episodes run 60 s of robot time (a soft controller
    never seats): an e-stop pressed while one runs lands in it however loaded the host is."""
    variant = tmp_path / "insertion2d_long.toml"
    variant.write_text((ROOT / "tasks" / "insertion2d.toml").read_text()
                       .replace('name = "insertion2d"', 'name = "insertion2d_long"', 1)
                       .replace("max_steps = 3000", "max_steps = 60000"))
    endpoint = free_endpoint()
    robot = InProcessRobot(str(variant))
    server = GatewayServer(robot, open_session(None, listen=[endpoint]), "bench2d").start()
    remote = ZenohRobot("bench2d", open_session(None, listen=[], connect=[endpoint]))
    yield robot, server, remote, str(variant)
    remote.close()
    remote.session.close()
    server.close()


@pytest.mark.timeout(300)
def test_an_estop_during_a_rollout_over_zenoh_comes_back_for_the_operators_recover(served_long, tmp_path):
    """The e-stopped episode's reply reaches the session (not re-run by the client, not waited on):
    the session asks the operator to recover, discards the rollout and goes on."""
    robot, server, remote, task = served_long
    catalogue = parse_catalogue({"part": [{"name": "rubber", "friction": 1.4}]}, context=FRICTION)
    config = SessionConfig(TrainConfig(task=task, algo="creps", seed=3, iterations=1, rollouts=1,
                                       k0_ref=300.0), catalogue)  # soft: the episode would run its 60 s
    operator = EstopInMotion(robot, catalogue, seed=3)
    session = Session(tmp_path, remote, operator, config)
    operator.session, operator.server = session, server
    summary = session.run()
    assert summary["complete"]
    assert server.counts["estops"] == 1 and server.counts["recovers"] == 1
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()]
    (result,) = [r["result"] for r in records if r["type"] == "rollout_result" and r["rollout"] == "3-0-init-0"]
    assert result["estopped"] and result["aborted"] == "safety: estop" and result["steps"] < 60000
    assert [r["where"] for r in records if r["type"] == "estop"] == ["rollout 3-0-init-0"]
    outcome = next(r for r in records if r["type"] == "outcome" and r["rollout"] == "3-0-init-0")
    assert outcome["label"] == "discard"


class ChecksTheArmIsHome(SimulatedOperator):
    """A simulated operator who, at every mount prompt, looks at what the gateway says (as the
    person looks at the arm): it must be ready and homed before a part is mounted."""

    gateway = None

    def mount(self, prompt):
        status = self.gateway.status()
        self.seen = getattr(self, "seen", []) + [(status["state"], status["homed"], len(status["transitions"]))]
        return super().mount(prompt)


@pytest.mark.parametrize("over_zenoh", [False, True])
def test_the_mount_prompt_appears_only_once_a_reset_home_gateway_has_homed_the_arm(over_zenoh, tmp_path):
    """``--reset home``: after an episode the gateway is ready but not homed; the session's home
    step homes the arm (and waits for the gateway to say so) before the mount prompt, and the
    confirmed episode starts from there without homing again under the operator's hands."""
    robot = InProcessRobot("insertion2d", reset="home")
    server = remote = None
    if over_zenoh:
        endpoint = free_endpoint()
        server = GatewayServer(robot, open_session(None, listen=[endpoint]), "home2d").start()
        remote = ZenohRobot("home2d", open_session(None, listen=[], connect=[endpoint]))
    try:
        catalogue = parse_catalogue({"part": [{"name": "felt", "friction": 0.4}, {"name": "rubber", "friction": 1.3}]}, context=FRICTION)
        # seed 0: no sample trips the velocity limit (after such an abort homing on insertion2d can
        # trip the position limit, a fault this test is not about)
        config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=0, iterations=1, rollouts=2), catalogue)
        operator = ChecksTheArmIsHome(robot, catalogue, seed=0)
        operator.gateway = robot.gateway
        summary = Session(tmp_path, remote or robot, operator, config).run()
        assert summary["complete"]
        assert [(state, homed) for state, homed, _ in operator.seen] == [("ready", True)] * len(operator.seen)
        transitions = robot.gateway.status()["transitions"]
        for before, after in zip(transitions, transitions[1:]):  # every episode starts from the session's homing
            if after["to"] == "running":
                assert before["to"] == "ready" and before["reason"].startswith("homed"), (before, after)
    finally:
        if remote is not None:
            remote.close()
            remote.session.close()
        if server is not None:
            server.close()
        robot.close()


def test_a_recover_the_gateway_refuses_is_journaled_and_asked_again(served, tmp_path, monkeypatch):
    """A recover refused over Zenoh (here once; in the field an e-stop that came during it) is the
    session's ``recover_refused`` and the operator is asked again (before: ZenohRobot raised and
    the session ended with a RuntimeError)."""
    robot, server, remote = served
    real = robot.recover

    def refuse_once(source, estop_generation=None):
        monkeypatch.setattr(robot, "recover", real)
        return {"ok": False, "error": "recover: refused, a new e-stop arrived while recovering; still estopped"}

    monkeypatch.setattr(robot, "recover", refuse_once)
    catalogue = parse_catalogue({"part": [{"name": "felt", "friction": 0.4}]}, context=FRICTION)
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=3, iterations=1, rollouts=2), catalogue)
    summary = Session(tmp_path, remote, EstopOnce(robot, catalogue, seed=3), config).run()
    assert summary["complete"]
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()]
    kinds = [r["type"] for r in records if r["type"] in ("estop", "recover_refused", "recovered")]
    assert kinds == ["estop", "recover_refused", "recovered"]
    assert "a new e-stop" in next(r for r in records if r["type"] == "recover_refused")["error"]
