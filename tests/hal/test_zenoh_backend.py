"""The Zenoh backend against real Zenoh sessions: ``civic driver --sim`` in a process of its own, and a
hand-written rmw_zenoh "robot" publisher for what a driver never sends (shuffled joints, repeated,
out-of-order, foreign and malformed samples)."""

import json
import threading
import time

import numpy as np
import pytest

from hal.backend import SimulatedScene
from hal.mujoco_backend import from_robot as mujoco_from_robot
from hal.rmw_zenoh import EFFORT_COMMAND, JOINT_STATE, Attachment, RosNode, poll
from hal.zenoh_session import free_endpoint
from sim_robots.ros2_driver import spawn_driver
from hal.zenoh_backend import SimZenohBackend, ZenohBackend, from_robot, sim_key
from hal.zenoh_session import open_session
from robots import load_robot
from rt_controller.controllers import JointImogicController, fixed_gain_params
from rt_controller.loop import ControlLoop
from safety import SafetyFilter

ROBOT = load_robot("panda")
TASK = "insertion_panda"


@pytest.fixture(scope="module")
def lockstep_driver():
    with spawn_driver("panda", TASK, lockstep=True) as (endpoint, process):
        yield endpoint, process


def _torques(n_ticks: int) -> np.ndarray:
    t = np.arange(n_ticks)[:, None] * 1e-3
    return 3.0 * np.sin(2 * np.pi * 2.0 * t + np.arange(7)[None, :])


def test_lockstep_driver_steps_exactly_as_the_mujoco_backend_plus_gravity(lockstep_driver):
    """panda.toml's robot compensates gravity (franka_ros2), so the driver adds g(q) of its MuJoCo
    model to every command: the MuJoCo backend commanded ``tau + g(q)`` moves bit for bit alike."""
    endpoint, _ = lockstep_driver
    zb = from_robot(ROBOT, TASK, connect=[endpoint])
    mb = mujoco_from_robot(ROBOT, TASK)
    try:
        assert isinstance(zb, SimZenohBackend) and isinstance(zb, SimulatedScene)
        assert zb.compensates_gravity and not mb.compensates_gravity
        for b in (zb, mb):
            b.configure()
            b.activate()
            b.reset(0.9)
        for tau in _torques(300):
            sz, sm = zb.read(), mb.read()
            assert np.array_equal(sz.q, sm.q) and np.array_equal(sz.dq, sm.dq)
            assert sz.t == pytest.approx(sm.t, abs=1e-12)
            zb.write(tau)
            mb.write(tau + mb.env.gravity_forces())
        stats = zb.statistics()
        assert stats["samples"]["fresh"] >= 301 and stats["samples"]["missing"] == 0
        assert stats["state_to_command_us"]["median"] > 0
    finally:
        zb.close()


class _Robot:
    """A ros2_control robot's two topics, written by hand on a session of its own."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(listen=[endpoint])
        self.node = RosNode(self.session, "fake_franka")
        self.states = self.session.declare_publisher(self.node.key("/joint_states", JOINT_STATE))
        self.commands = self.node.subscription("/effort_controller/commands", EFFORT_COMMAND, capacity=16)
        self.gid = bytes(range(16))

    def publish(self, seq: int, stamp: int, names, q, gid: bytes | None = None, payload: bytes | None = None):
        n = len(names)
        raw = payload if payload is not None else self.node.codec.encode_joint_state(
            stamp, tuple(names), q, np.zeros(n), np.zeros(n))
        self.states.put(raw, attachment=Attachment(seq, stamp, gid or self.gid).encode())

    def close(self) -> None:
        self.commands.undeclare()
        self.node.close()
        self.session.close()


def test_joints_by_name_and_stale_samples_keep_the_state():
    endpoint = free_endpoint()
    robot = _Robot(endpoint)
    ros_names = [f"fr3_joint{i}" for i in range(1, 8)]  # the robot's names for the model's panda_joint1..7
    reversed_joints = list(reversed(ros_names))
    table = {"ros_joint_names": ros_names, "command_joints": reversed_joints, "connect": [endpoint],
             "state_timeout_s": 0.05}
    config = type(ROBOT)(**{**ROBOT.__dict__, "backends": {"zenoh": table}})
    backend = from_robot(config, TASK, sim=False)
    assert type(backend) is ZenohBackend and not isinstance(backend, SimulatedScene)
    # the broadcaster's order: shuffled, with the fingers the robot file does not drive
    names = ["fr3_finger_joint1"] + reversed_joints + ["fr3_finger_joint2"]
    q_robot = np.arange(1.0, 8.0)
    q_msg = np.concatenate([[9.0], q_robot[::-1], [9.0]])
    try:
        done = threading.Event()

        def stream():  # a broadcaster's stream until configure has its first state
            seq = 0
            while not done.is_set():
                seq += 1
                robot.publish(seq, 1000 + seq, names, q_msg)
                robot.seq = seq
                time.sleep(0.02)

        streamer = threading.Thread(target=stream)
        streamer.start()
        try:
            backend.configure()
            backend.activate()
        finally:
            done.set()
            streamer.join()
        tau = np.arange(7.0)
        state = backend.read()
        assert np.array_equal(state.q, q_robot)
        while (newer := backend.read()).seq != state.seq:  # take what the stream left behind
            state = newer
        backend.write(tau)  # a loop's tick: the next read waits for a state
        last = state.seq
        assert last == robot.seq
        robot.publish(last, 10**12, names, q_msg + 1)            # repeated sequence number
        robot.publish(last - 1, 10**12 + 1, names, q_msg + 1)    # out of order
        robot.publish(last + 1, 999, names, q_msg + 1)           # older source timestamp
        robot.publish(last + 1, 10**12, names, q_msg + 1, gid=b"\x07" * 16)  # a second publisher
        robot.publish(last + 1, 10**12, names, q_msg + 1, payload=b"\x00\x01\x00\x00junk")  # malformed
        robot.publish(last + 1, 10**12, names[:3], q_msg[:3])   # joints missing
        stale = backend.read()
        assert stale.seq == last and np.array_equal(stale.q, q_robot)
        counts = backend.statistics()["samples"]
        assert counts["missing"] >= 1
        backend.write(tau)
        robot.publish(last + 3, 10**12 + 5, names, q_msg + 1)    # fresh again, two skipped
        fresh = backend.read()
        assert fresh.seq == last + 3 and np.array_equal(fresh.q, q_robot + 1)
        counts = backend.statistics()["samples"]
        assert (counts["skipped_seq"], counts["repeated_or_out_of_order"], counts["foreign"], counts["malformed"]) == (
            2, 3, 1, 2)
        sample = poll(robot.commands, 5.0)
        sent = robot.node.codec.decode_effort(sample.payload.to_bytes())
        assert np.array_equal(sent, tau[::-1])  # in the controller's joint order
        assert Attachment.decode(sample.attachment).seq >= 1
    finally:
        backend.close()
        robot.close()


def test_killing_the_driver_trips_the_watchdog_within_its_ticks():
    with spawn_driver("panda", TASK, lockstep=True) as (endpoint, process):
        backend = from_robot(ROBOT, TASK, connect=[endpoint])
        try:
            backend.configure()
            backend.activate()
            backend.reset(1.0)
            q0 = backend.read().q
            backend._unread = backend._last
            controller = JointImogicController(fixed_gain_params(600.0, 1.0, 7), q0)
            safety = SafetyFilter(ROBOT.limits)
            safety.reset(np.zeros(7))
            kill_at = 50
            seqs = []

            def kill(tick):
                seqs.append(tick.state.seq)
                if tick.tick == kill_at:
                    process.kill()
                    process.wait()

            stats = ControlLoop(backend, controller, safety).run(kill_at + 60, on_tick=kill)
        finally:
            backend.close()
    trips = [e for e in stats.events if e.kind == "stale_state"]
    assert trips, [e.to_dict() for e in stats.events]
    last_fresh = max(i for i in range(1, len(seqs)) if seqs[i] != seqs[i - 1])
    assert kill_at <= last_fresh <= kill_at + 2  # what was in flight when the driver died
    assert trips[0].tick - 1 == last_fresh + ROBOT.limits.watchdog_ticks  # the filter counts its calls from 1
    assert backend.statistics()["samples"]["missing"] >= ROBOT.limits.watchdog_ticks


def _free_running_stop(limits) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Joint states of a free-running driver after 30 commands then silence: stamps (ns), efforts, velocities.
    The driver does not add gravity here (``--no-compensate-gravity``): its published effort is then
    the stop rule's torque alone."""
    with spawn_driver("panda", TASK, lockstep=False, compensate_gravity=False) as (endpoint, _):
        with open_session(listen=[], connect=[endpoint]) as session:
            node = RosNode(session, "controller")
            states = node.subscription("/joint_states", JOINT_STATE, capacity=8192)
            commands = node.publisher("/effort_controller/commands", EFFORT_COMMAND)
            assert poll(states, 10.0) is not None
            n_commands = 30
            for i in range(1, n_commands + 1):
                commands.put(node.codec.encode_effort(np.full(7, 0.01 * i)))
                time.sleep(1e-3)
            received = []
            deadline = time.monotonic() + 20
            while len(received) < 2 * (limits.watchdog_ticks + limits.damping_ticks) and time.monotonic() < deadline:
                sample = poll(states, 1.0)
                if sample is not None:
                    received.append(node.codec.decode_joint_state(sample.payload.to_bytes()))
            states.undeclare()
            node.close()
    stamps = np.array([m.stamp_ns for m in received], dtype=float)
    return stamps, np.array([m.effort for m in received]), np.array([m.velocity for m in received]), n_commands


def _stop_boundaries(periods, effort, last):
    """The periods of the stop rule's phases, as far as the states received show them: the first
    period the last command held (its predecessor received too), the first period of damping (the
    last held one received too) and the first of zero torque (the last damping one received too);
    None where a boundary's two states were not both received."""
    at = {int(k): i for i, k in enumerate(periods)}
    held = np.all(np.isclose(effort, last, rtol=0, atol=1e-12), axis=1)
    zero = np.all(effort == 0.0, axis=1)

    def first(kind, before):
        for k in sorted(at):
            if kind[at[k]] and (k - 1) in at and before[at[k - 1]]:
                return k
        return None

    start = first(held, ~held)
    damping = first(~held & ~zero, held)
    stop = first(zero, ~held & ~zero)
    return start, damping, stop


def test_free_running_driver_stops_the_arm_when_commands_stop():
    """The Panda's rule, counted in the driver's periods: the last command holds for ``watchdog_ticks``
    periods, then ``damping_ticks`` periods of damping (-gain * dq), then zero torque. Each state's
    period is its stamp (the driver's simulated time, one period per tick, whatever the host does), so
    a state the transport dropped on a loaded host costs nothing unless it is one of a phase's
    boundaries; such a run is measured again, at most five times."""
    limits = ROBOT.limits
    period_ns = limits.period_s * 1e9
    for _ in range(5):
        stamps, effort, velocity, n_commands = _free_running_stop(limits)
        periods = np.round(stamps / period_ns).astype(int)
        assert np.all(np.diff(periods) >= 0), "states in the driver's order"
        keep = np.append(np.diff(periods) > 0, True)  # braked before the first command: one period, many states
        periods, effort, velocity = periods[keep], effort[keep], velocity[keep]
        last = np.full(7, 0.01 * n_commands)
        start, damping, stop = _stop_boundaries(periods, effort, last)
        if None not in (start, damping, stop):
            break
    assert None not in (start, damping, stop), "every phase boundary received in one of five runs"
    assert damping - start == limits.watchdog_ticks
    assert stop - damping == limits.damping_ticks
    at = {int(k): i for i, k in enumerate(periods)}
    checked = 0
    for k in range(damping, stop):  # each damping torque from the velocity of the state it stepped from
        if k in at and k - 1 in at:
            np.testing.assert_allclose(effort[at[k]], -np.asarray(limits.damping_mode_gain) * velocity[at[k - 1]],
                                       rtol=0, atol=1e-9)
            checked += 1
    assert checked >= limits.damping_ticks // 2
    assert np.all(effort[periods >= stop] == 0.0)


@pytest.mark.parametrize("stall_s", [0.3, 1.5])
def test_a_command_in_flight_moves_the_scene_it_was_meant_for_not_the_reset_one(lockstep_driver, stall_s):
    """The driver's command thread stalled (a loaded machine) while the last command of an episode
    is on its way and the next reset is asked: that command steps the old scene, and the first state
    after the reset is the task's start at rest (before: a velocity of 0.68 rad/s, 5 of 30 resets
    beside three busy processes). A stall longer than a read waits (``LOCKSTEP_TIMEOUT_S``, 1 s) but
    within ``sim_backend.stall.MAX_STALL_S`` too: reset waits for the last command's answer as long as it
    waits for the reset (``configure_timeout_s``; it gave up after 1 s, and the stalled command then
    stepped the reset scene)."""
    endpoint, _ = lockstep_driver
    zb = from_robot(ROBOT, TASK, connect=[endpoint])
    try:
        zb.configure()
        zb.activate()
        zb.reset(0.9)
        start = zb.read()
        [reply] = list(zb.session.get(sim_key("panda"),
                                      payload=json.dumps({"schema": 1, "op": "stall", "seconds": stall_s}), timeout=5.0))
        assert json.loads(reply.ok.payload.to_string()) == {"schema": 1, "stalled_s": stall_s}
        zb.write(np.array([20.0, -30.0, 10.0, 25.0, -5.0, 4.0, 3.0]))
        zb.reset(0.9)
        again = zb.read()
        np.testing.assert_array_equal(again.q, start.q)
        np.testing.assert_array_equal(again.dq, start.dq)
        zb.write(np.zeros(7))
        assert zb.read().seq == again.seq + 1  # one command, one state: nothing left over
    finally:
        zb.close()


def test_configure_finds_a_restarted_driver():
    endpoint = free_endpoint()
    with spawn_driver("panda", TASK, lockstep=True, endpoint=endpoint) as (_, process):
        backend = from_robot(ROBOT, TASK, connect=[endpoint])
        backend.configure()
        backend.activate()
        backend.reset(0.6)
        first = backend.read()
        process.kill()
        process.wait()
    try:
        backend.write(np.zeros(7))
        assert backend.read().seq == first.seq  # nobody answers: stale
        backend.error("stale_state")
        with spawn_driver("panda", TASK, lockstep=True, endpoint=endpoint):
            backend.configure()  # a new driver, a new publisher GID, its sequence from 1 again
            backend.activate()
            backend.reset(0.6)
            state = backend.read()
            backend.write(np.zeros(7))
            after = backend.read()
            assert after.seq == state.seq + 1 and np.array_equal(state.q, first.q)
    finally:
        backend.close()


def test_a_first_sample_numbered_0_is_taken():
    """A peer that numbers its samples from 0 (zenoh-ros2-sdk does; rmw_zenoh starts at 1): its very
    first sample is the robot's first state."""
    endpoint = free_endpoint()
    robot = _Robot(endpoint)
    names = list(ROBOT.joint_names)
    table = {"ros_joint_names": names, "command_joints": names, "connect": [endpoint], "configure_timeout_s": 5.0}
    config = type(ROBOT)(**{**ROBOT.__dict__, "backends": {"zenoh": table}})
    backend = from_robot(config, TASK, sim=False)
    q = np.linspace(-0.5, 0.5, 7)
    try:
        def first_sample_once_heard():
            deadline = time.monotonic() + 5.0
            while not robot.states.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            robot.publish(0, 1000, names, q)

        publisher = threading.Thread(target=first_sample_once_heard)
        publisher.start()
        try:
            backend.configure()
        finally:
            publisher.join()
        backend.activate()
        state = backend.read()
        assert state.seq == 0 and np.array_equal(state.q, q)
        robot.publish(1, 1001, names, q + 0.1)
        backend.write(np.zeros(7))
        assert backend.read().seq == 1
        counts = backend.statistics()["samples"]
        assert (counts["fresh"], counts["repeated_or_out_of_order"], counts["skipped_seq"]) == (2, 0, 0)
    finally:
        backend.close()
        robot.close()
