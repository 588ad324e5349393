"""One episode, two backends: ``civic rollout`` on MuJoCo and through Zenoh to ``civic driver --sim
--lockstep`` in a process of its own; ``civic bench backend`` beside MuJoCo; the errors a user sees."""

from __future__ import annotations

import json

import pytest

from civic.cli import main
from hal.ros2_sim_driver import free_endpoint, spawn_driver


def _json(capsys, *argv: str) -> dict:
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def driver():
    with spawn_driver("panda", "insertion_panda", lockstep=True) as (endpoint, _):
        yield endpoint


def test_rollout_through_zenoh_lockstep_is_mujocos(capsys, driver):
    rollout = ("rollout", "--task", "insertion_panda", "--context", "0.9", "--json")
    mujoco = _json(capsys, *rollout)
    zenoh = _json(capsys, *rollout, "--backend", "zenoh", "--connect", driver)
    assert zenoh["backend"] == "zenoh" and mujoco["backend"] == "mujoco"
    assert zenoh["success"] == mujoco["success"] is True
    assert zenoh["return"] == pytest.approx(mujoco["return"], rel=0.01)
    assert zenoh["steps"] == mujoco["steps"]
    latency = zenoh["loop"]["backend"]["state_to_command_us"]
    assert latency["median"] > 0 and zenoh["loop"]["backend"]["samples"]["fresh"] >= zenoh["steps"]


def test_bench_backend_beside_mujoco(capsys, driver):
    del driver  # the bench brings up a driver of its own
    data = _json(capsys, "bench", "backend", "--backend", "zenoh", "--stiffness", "3553", "--json")
    assert list(data["backends"]) == ["mujoco", "zenoh"]
    mujoco, zenoh = data["backends"]["mujoco"], data["backends"]["zenoh"]
    assert zenoh["ticks"] == mujoco["ticks"] > 100 and zenoh["return"] == mujoco["return"]
    for result in (mujoco, zenoh):
        assert result["tick_rate_hz"] > 0
        assert 0 < result["read_us"]["median"] <= result["read_us"]["p99"]
        assert 0 < result["write_us"]["median"] <= result["write_us"]["p99"]


def test_bad_endpoint_is_a_one_line_error(capsys):
    code = main(["rollout", "--task", "insertion_panda", "--context", "0.9", "--backend", "zenoh",
                 "--connect", "127.0.0.1:7447"])
    assert code == 2
    assert "civic: error: connect: expected a Zenoh endpoint like tcp/127.0.0.1:7447" in capsys.readouterr().err


def test_unreachable_robot_is_a_one_line_error(capsys, monkeypatch):
    monkeypatch.setenv("ZENOH_CONFIG", "")
    code = main(["rollout", "--task", "insertion_panda", "--context", "0.9", "--backend", "zenoh",
                 "--connect", free_endpoint()])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("civic: error: zenoh:panda: no sensor_msgs/msg/JointState on 0/joint_states/")
