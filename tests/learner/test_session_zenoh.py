"""A session through a robot gateway over Zenoh on loopback: rollouts as queries, the e-stop as a
put the gateway obeys, recover and status as queries."""

from __future__ import annotations

import json

import pytest

from gateway.zenoh_server import GatewayServer
from hal.zenoh_session import open_session
from learner.catalogue import parse_catalogue
from learner.operator import SimulatedOperator
from learner.robot_link import InProcessRobot, ZenohRobot
from learner.session import Session, SessionConfig
from learner.trainer import TrainConfig
from tests.gateway.zenoh_helpers import free_endpoint


class EstopOnce(SimulatedOperator):
    """A simulated operator who presses the e-stop at the first mount prompt, then recovers."""

    pressed = False

    def mount(self, prompt):
        if not self.pressed:
            self.pressed = True
            return "estop"
        return super().mount(prompt)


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
    catalogue = parse_catalogue({"part": [{"name": "felt", "friction": 0.4}, {"name": "rubber", "friction": 1.3}]})
    config = SessionConfig(TrainConfig(task="insertion2d", algo="creps", seed=3, iterations=1, rollouts=2), catalogue)
    operator = EstopOnce(robot, catalogue, seed=3)  # mounts in the served simulation
    summary = Session(tmp_path, remote, operator, config).run()
    assert summary["complete"] and summary["train_rollouts"] == 2
    assert server.counts["episodes"] == 2 + 2 + 2  # initial evaluation, training, evaluation
    assert server.counts["estops"] == 1 and server.counts["recovers"] == 1 and robot.estops
    assert remote.status()["state"] == "ready"
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()]
    assert [r["where"] for r in records if r["type"] == "estop"] == ["mount felt"]
