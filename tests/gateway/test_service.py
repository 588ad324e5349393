"""The gateway serves rollouts and refuses bad requests with reasons, losing nothing."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gateway.protocol import RolloutReply, RolloutRequest
from gateway.service import Gateway
from rt_controller.controllers import fixed_gain_params


@pytest.fixture(scope="module")
def gateway():
    return Gateway()


def request(**overrides) -> RolloutRequest:
    fields = dict(task="insertion2d", context=0.6, params=fixed_gain_params(4000.0, 1.0, 2).to_dict(), request_id="r1")
    fields.update(overrides)
    return RolloutRequest(**fields)


def test_a_rollout_round_trips_through_json(gateway):
    req = RolloutRequest.from_json(request().to_json())
    reply = RolloutReply.from_json(gateway.handle(req).to_json())
    assert reply.error is None and reply.request_id == "r1" and reply.success
    assert reply.stiffness_trace and reply.stiffness_trace[0] == pytest.approx(4000.0)


@pytest.mark.parametrize("overrides, message", [
    (dict(task="insertion3d"), "task: expected one of"),
    (dict(context=3.0), "context: expected a friction coefficient"),
])
def test_bad_requests_are_refused_with_the_field(gateway, overrides, message):
    reply = gateway.handle(request(**overrides))
    assert message in reply.error and reply.aborted is None


def test_an_unsafe_parameter_set_is_refused_and_scored_as_an_abort(gateway):
    params = fixed_gain_params(4000.0, 1.0, 2).to_dict()
    params["S"] = (-np.asarray(params["S"])).tolist()
    reply = gateway.handle(request(params=params))
    assert "S[0]: expected positive definite" in reply.error and reply.aborted.startswith("rejected")
    assert reply.return_ < -500.0  # never moved: 3000 steps at the start distance
    assert gateway.handle(request()).success  # and the gateway keeps serving


@pytest.mark.parametrize("text, message", [
    ("{not json", "expected JSON"),
    (json.dumps({"schema": 2}), "schema: expected 1"),
    (json.dumps({"schema": 1, "task": "insertion2d", "context": 0.5, "params": {"S": []}}), "params: expected exactly S, D, x, l; missing"),
    (json.dumps({"schema": 1, "task": "insertion2d", "params": {}}), "context: missing"),
])
def test_malformed_messages_name_the_field(text, message):
    with pytest.raises(ValueError, match=message):
        RolloutRequest.from_json(text)


def test_civic_rollout_prints_one_json_object():
    out = subprocess.run([sys.executable, "-m", "civic.cli", "rollout", "--task", "insertion2d", "--context", "0.9",
                          "--fixed-stiffness", "6000", "--json"], capture_output=True, text=True, check=True)
    data = json.loads(out.stdout)
    assert {"success", "insertion_time_s", "return", "peak_torque"} <= set(data)
    assert data["success"] is True and data["insertion_time_s"] > 0
    bad = subprocess.run([sys.executable, "-m", "civic.cli", "rollout", "--task", "insertion2d", "--context", "9",
                          "--json"], capture_output=True, text=True)
    assert bad.returncode == 2 and "context: expected a friction coefficient" in bad.stderr


def test_a_batch_whose_batched_stepping_cannot_load_is_an_error_reply_to_each_request(monkeypatch):
    """``handle_batch`` never raises, not even when ``gateway.batch`` fails to import (e.g. MuJoCo's
    library not found by ``sim_backend.batch_step``): each request of the batch gets the reason."""
    monkeypatch.setitem(sys.modules, "gateway.batch", None)  # its import raises ImportError
    requests = [RolloutRequest("insertion2d", 0.9, fixed_gain_params(3000.0, 1.0, 2).to_dict(), f"r{i}")
                for i in range(2)]
    replies = Gateway().handle_batch(requests)
    assert [r.request_id for r in replies] == ["r0", "r1"]
    assert all(r.error.startswith("gateway: the rollout failed: ModuleNotFoundError") and "gateway.batch" in r.error
               for r in replies)
