"""The sim driver's query handler (``civic driver --sim`` in a process of its own) against hostile
payloads: each gets an error reply, and the driver keeps answering and resetting afterwards."""

import json

import numpy as np
import pytest

from hal.zenoh_backend import from_robot, sim_key
from hal.zenoh_session import open_session
from robots import load_robot
from sim_robots.ros2_driver import spawn_driver

TASK = "insertion_panda"
HOSTILE = {
    "nested_lists": b"[" * 100_000,
    "nested_objects": b'{"a":' * 100_000,
    "not_utf8": b"\xff\xfe\x00{",
    "not_json": b"reset please",
    "huge_number": b'{"schema": 1, "op": "reset", "context": 1e999}',
    "list_op": b'{"schema": 1, "op": ["reset"]}',
    "nan_context": b'{"schema": 1, "op": "reset", "context": NaN}',
    "empty": b"",
    "stall_nan": b'{"schema": 1, "op": "stall", "seconds": NaN}',
    "stall_forever": b'{"schema": 1, "op": "stall", "seconds": 1e9}',
    "stall_negative": b'{"schema": 1, "op": "stall", "seconds": -1}',
    "stall_true": b'{"schema": 1, "op": "stall", "seconds": true}',
    "stall_text": b'{"schema": 1, "op": "stall", "seconds": "0.1"}',
}


def _ask(session, robot: str, payload: bytes) -> dict:
    replies = list(session.get(sim_key(robot), payload=payload, timeout=10.0))
    assert len(replies) == 1, f"expected one reply, got {len(replies)}"
    assert replies[0].ok is not None, replies[0].err.payload.to_string()[:200]
    return json.loads(replies[0].ok.payload.to_string())


@pytest.fixture(scope="module")
def driver():
    with spawn_driver("panda", TASK, lockstep=True) as (endpoint, process):
        yield endpoint, process


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_every_payload_gets_an_error_reply_and_the_driver_answers_after(driver, name):
    endpoint, process = driver
    session = open_session(connect=[endpoint])
    try:
        answer = _ask(session, "panda", HOSTILE[name])
        assert set(answer) == {"schema", "error"} and answer["error"], answer
        info = _ask(session, "panda", json.dumps({"schema": 1, "op": "info"}).encode())
        assert info["robot"] == "panda" and info["task"] == TASK
    finally:
        session.close()
    assert process.poll() is None


def test_a_reset_through_the_backend_works_after_a_hundred_thousand_brackets(driver):
    endpoint, _ = driver
    session = open_session(connect=[endpoint])
    try:
        assert "error" in _ask(session, "panda", b"[" * 100_000)
    finally:
        session.close()
    backend = from_robot(load_robot("panda"), TASK, connect=[endpoint])
    try:
        backend.configure()
        backend.activate()
        backend.reset(0.6)
        assert np.all(np.isfinite(backend.read().q))
    finally:
        backend.close()
