"""``civic rollout --backend can`` and ``civic preflight --backend can`` on the simulated motor board."""

from __future__ import annotations

import json

from tests.civic.test_cli import civic


def test_rollout_on_can_runs_the_episode_on_the_simulated_board():
    out = civic("rollout", "--task", "insertion_panda", "--context", "0.9", "--backend", "can", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["backend"] == "can" and data["success"] is True
    backend = data["loop"]["backend"]
    assert [b["channel"] for b in backend["buses"]] == ["can0", "can1", "can2"]
    assert backend["quantisation"]["torque_step_nm"][0] == 288 / 4095


def test_preflight_on_can_reports_read_and_write_latency():
    out = civic("preflight", "--backend", "can", "--duration", "0.2", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    loop = data["loop"]
    assert loop["ticks"] == 200 and data["all_passed"]
    assert {"median", "p99"} <= set(loop["read_us"]) and {"median", "p99"} <= set(loop["write_us"])
    assert loop["backend"]["reply_latency_us"]["rounds"] >= 200
