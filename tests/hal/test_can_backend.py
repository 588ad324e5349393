"""The CAN backend against the simulated motor board on python-can's virtual buses."""

import can
import time

import numpy as np
import pytest

import sim_backend
from hal.backend import Lifecycle, LifecycleError
from hal.can_backend import CanBackend
from sim_robots.can_rig import SimulatedCanBackend, board_motors
from hal.can_settings import parse_can_settings
from hal.mit_protocol import EXIT_MOTOR_MODE, SPECIAL_FRAMES
from hal.registry import create_backend
from rt_controller.loop import ControlLoop
from safety import SafetyFilter, SafetyMode
from sim_backend.can_board import BoardMotor, MotorBoard, _Firmware
from tests.hal.can_tables import panda_can, panda_robot


class Hold:
    """Gravity compensation read from the board's scene (a controller for the loop)."""

    dim = 3

    def __init__(self, env):
        self.env = env

    def torque(self, state):
        return self.env.bias_forces()

    def hold_torque(self):
        return self.env.bias_forces()


@pytest.fixture
def backend():
    b = create_backend("can", panda_robot(), "insertion_panda")
    yield b
    b.close()


def active(b: SimulatedCanBackend) -> SimulatedCanBackend:
    b.configure()
    b.activate()
    b.reset(0.9)
    return b


class Recorder:
    """Every frame on the buses, as a third node listening."""

    def __init__(self, channels):
        self.buses = [can.Bus(ch, interface="virtual", ignore_config=True) for ch in channels]

    def frames(self, to_motor=True):
        out = []
        for bus in self.buses:
            while (m := bus.recv(0.0)) is not None:
                if (m.arbitration_id != 0) == to_motor:
                    out.append((m.channel, m.arbitration_id, bytes(m.data)))
        return out

    def close(self):
        for bus in self.buses:
            bus.shutdown()


def test_registry_builds_the_simulated_board_for_virtual_buses(backend):
    assert isinstance(backend, SimulatedCanBackend) and backend.state is Lifecycle.UNCONFIGURED
    assert backend.info.joint_names[0] == "panda_joint1" and backend.info.period == 0.001


def test_motor_mode_follows_the_lifecycle(backend):
    board = backend.board
    backend.configure()
    assert {board.mode(j) for j in range(7)} == {"rest"}
    backend.activate()
    assert {board.mode(j) for j in range(7)} == {"motor"}
    backend.deactivate()
    assert {board.mode(j) for j in range(7)} == {"rest"}
    backend.configure()
    backend.activate()
    backend.error("test")
    assert {board.mode(j) for j in range(7)} == {"rest"} and backend.state is Lifecycle.ERROR


def test_state_is_the_scene_quantised_and_torque_reaches_the_motors(backend):
    b = active(backend)
    env = b.board.env
    state = b.read()
    steps = b.quantisation()
    assert np.all(np.abs(state.q - env.q) <= np.array(steps["position_step_rad"]) / 2 + 1e-6)
    tau = env.bias_forces() + np.array([1.0, -2.0, 0.5, 3.0, -0.2, 0.1, 0.3])
    b.write(tau)
    after = b.read()  # the replies: the board has the command
    fws = [b.board.by_joint[j] for j in range(7)]
    motor_tau = np.array([fw.spec.direction * t / fw.spec.gear_ratio for fw, t in zip(fws, tau)])
    motor_step = np.array(steps["torque_step_nm"]) / np.array([fw.spec.gear_ratio for fw in fws])
    err = motor_tau - np.array([fw.t_ff for fw in fws])  # truncation: the motor gets up to one step less
    assert np.all(err >= -1e-4) and np.all(err <= motor_step + 1e-4)
    assert after.seq == state.seq + 1
    assert np.all(np.abs(after.q - env.q) <= np.array(steps["position_step_rad"]) / 2 + 1e-6)
    assert steps["torque_step_nm"][0] == pytest.approx(288 / 4095) and steps["torque_step_nm"][6] == pytest.approx(72 / 4095)


def test_a_command_in_flight_steps_the_scene_it_was_meant_for_not_the_next(backend):
    """A loaded machine's stall of the board's thread: the last command of an episode (or a homing)
    is still on the bus when the next reset or friction change comes. It steps the scene it was
    meant for; the next episode starts at the task's start pose, at rest, its commands zero (the
    flaky CAN gateway test: a homing's last torque stepped the reset scene, one time in thirty)."""
    b = active(backend)
    start = b.read()
    board = backend.board
    push = board.env.bias_forces() + np.array([20.0, -30.0, 10.0, 25.0, -5.0, 4.0, 3.0])
    board.stall(0.3)
    b.write(push)
    b.reset(0.9)
    again = b.read()
    np.testing.assert_array_equal(again.q, start.q)
    np.testing.assert_array_equal(again.dq, start.dq)
    assert [board.by_joint[j].t_ff for j in range(7)] == [0.0] * 7
    steps = board.steps
    board.stall(0.3)
    b.write(push)
    b.set_context(1.5)
    assert board.steps == steps + 1  # the command in flight ran before the friction changed


def test_commands_are_torque_only_and_the_safe_stop_is_firmware_damping(backend):
    b = active(backend)
    rec = Recorder(["can0", "can1", "can2"])
    try:
        b.read()
        b.write(np.zeros(7))
        commands = rec.frames()
        assert len(commands) == 7
        fw = _Firmware(BoardMotor(0, "can0", 1, *(getattr(b.settings.motors[0].ranges, f) for f in ("p", "v", "kp", "kd", "t"))))
        fw.unpack_cmd(commands[0][2])
        assert fw.kp == 0.0 and fw.kd == 0.0
        b.error("test")
        stop = [f for f in rec.frames() if f[1] == 1]
        rounds = round(b.settings.stop_damping_s / b.info.period)
        assert [f[2] for f in stop[rounds:]] == [EXIT_MOTOR_MODE] and len(stop) == rounds + 1
        fw.unpack_cmd(stop[0][2])
        assert fw.kp == 0.0 and fw.kd == pytest.approx(5.0, abs=0.002) and abs(fw.v_des) < 0.02  # 10 N m s/rad, capped at KD max
        assert not any(f[2] == SPECIAL_FRAMES[2] for f in stop)
    finally:
        rec.close()


def test_a_silent_motor_at_configure_is_named(backend):
    backend.board.silence(3)
    with pytest.raises(OSError, match=r"no reply from \['panda_joint4 \(bus can1, id 4\)'\]"):
        backend.configure()
    assert backend.state is Lifecycle.UNCONFIGURED
    backend.board.restore(3)
    backend.configure()


def test_a_silenced_motor_freezes_seq_and_trips_the_watchdog_within_its_ticks(backend):
    b = active(backend)
    limits = b.limits
    safety = SafetyFilter(limits)
    safety.reset(b.board.env.bias_forces())
    env = b.board.env

    loop = ControlLoop(b, Hold(env), safety)
    loop.run(20)
    assert safety.mode is SafetyMode.NORMAL
    b.board.silence(5)
    seq = b.read().seq
    stats = loop.run(100, until=lambda: safety.mode is not SafetyMode.NORMAL)
    trip = next(e for e in safety.events if e.kind == "stale_state")
    assert stats.ticks <= limits.watchdog_ticks + 1 and trip.values["stale_ticks"] == limits.watchdog_ticks
    state = b.read()
    assert state.seq == seq
    b.error("stale_state")
    b.board.restore(5)
    b.configure()
    b.activate()
    assert b.read().seq > seq


def test_a_motor_error_code_is_a_loop_fault_that_stops_the_motors(backend):
    b = active(backend)
    b.board.set_error(2, 1)
    b.write(np.zeros(7))
    with pytest.raises(OSError, match=r"motor error \['panda_joint3 \(id 3\): over-temperature'\]"):
        b.read()
    env = b.board.env
    safety = SafetyFilter(b.limits)
    safety.reset(env.bias_forces())
    stats = ControlLoop(b, Hold(env), safety).run(50)
    assert stats.stopped_by == "fault" and "over-temperature" in stats.fault["error"]
    assert b.state is Lifecycle.ERROR and {b.board.mode(j) for j in range(7)} == {"rest"}


def test_the_firmware_goes_limp_without_commands_and_zeroing_is_explicit(backend):
    b = active(backend)
    board = b.board
    b.read()
    b.write(np.full(7, 0.5))
    b.read()
    assert board.by_joint[0].torque != 0.0
    board.advance(30)  # 30 ms without a command: past the firmware's 25 ms watchdog
    assert all(abs(board.by_joint[j].torque) < 1e-9 for j in range(7))  # limp: the feed-forward filter has decayed
    assert all(board.by_joint[j].zero == b.settings.motors[j].zero_offset for j in range(7))
    with pytest.raises(LifecycleError):
        b.zero(["panda_joint1"])
    b.deactivate()
    b.zero(["panda_joint1"])
    assert board.by_joint[0].zero == pytest.approx(float(board.env.q[0]))
    assert board.by_joint[1].zero == 0.0


def test_ranges_that_do_not_cover_the_limits_are_refused_at_configure():
    table = panda_can()
    table["ranges"]["ak80_9"]["t"] = [-10.0, 10.0]
    b = create_backend("can", panda_robot(table), "insertion_panda")
    try:
        with pytest.raises(ValueError, match=r"motors\[4\] \(panda_joint5\): torque range x gear ratio covers \+-10 N m, "
                                             r"expected at least the torque limit 12 N m"):
            b.configure()
    finally:
        b.close()


def test_a_layout_beyond_the_bus_budget_is_refused_at_configure():
    table = panda_can()
    table["motors"][2]["bus"] = "can0"
    b = create_backend("can", panda_robot(table), "insertion_panda")
    try:
        with pytest.raises(ValueError, match=r"bus can0: 3 motors.* = 810 us of every 1000 us period \(1000 Hz\) = 81.0 % load"):
            b.configure()
        assert b.state is Lifecycle.UNCONFIGURED
    finally:
        b.close()


def test_replies_are_matched_by_bus_and_id(backend):
    b = active(backend)
    rogue = can.Bus("can1", interface="virtual", ignore_config=True)
    try:
        before = b.read()
        b.write(np.zeros(7))
        # a reply-shaped frame naming motor 1 on the wrong bus, and one from a non-master id
        rogue.send(can.Message(arbitration_id=0, data=bytes([1, 0, 0, 0, 0, 0]), is_extended_id=False))
        rogue.send(can.Message(arbitration_id=0x55, data=bytes([3, 0, 0, 0, 0, 0]), is_extended_id=False))
        state = b.read()
        for _ in range(50):  # a starved board thread answers after the reply timeout: a later read takes it
            if state.seq > before.seq:
                break
            time.sleep(0.01)
            state = b.read()
        assert state.seq == before.seq + 1
        assert np.all(np.abs(state.q - b.board.env.q) < 1e-3)  # neither frame was taken for a motor
        assert b.statistics()["foreign_frames"] >= 2
    finally:
        rogue.shutdown()


def test_on_a_real_bus_the_reply_timeout_decides_late_and_silent_motors():
    """The plain ``CanBackend`` (what drives real motors: no lockstep wait, replies awaited up to
    ``reply_timeout_s``) against the board: a reply a round late costs a stale tick and the motor
    rejoins; a silent motor is waited for once, then the loop keeps its pace until the watchdog."""
    robot = panda_robot()
    settings = parse_can_settings(panda_can(reply_timeout_s=0.5), robot.joint_names, "panda.toml")
    env = sim_backend.make("insertion_panda", robot)
    with MotorBoard(env, board_motors(settings, env.joint_names)) as board:
        b = CanBackend(settings, robot.limits, robot.joint_names)
        try:
            b.configure()
            b.activate()
            env.reset(0.9)
            safety = SafetyFilter(b.limits)
            safety.reset(env.bias_forces())
            loop = ControlLoop(b, Hold(env), safety)
            loop.run(5)
            seq = b.read().seq
            board.delay_reply(6)  # panda_joint7
            stats = loop.run(40)
            assert stats.stopped_by == "max_ticks" and safety.mode is SafetyMode.NORMAL
            assert b.read().seq >= seq + 40 - 3  # a tick or two without a fresh sample
            board.silence(2)
            stats = loop.run(100, until=lambda: safety.mode is not SafetyMode.NORMAL)
            assert stats.ticks <= b.limits.watchdog_ticks + 1 and safety.fault == "stale_state"
        finally:
            b.close()
