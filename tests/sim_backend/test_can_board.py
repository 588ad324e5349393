"""The simulated motor board as the firmware behaves, driven with raw frames (no hal code)."""

import can
import pytest

import sim_backend
from sim_backend.can_board import BoardMotor, MotorBoard

RANGES = dict(p=(-12.5, 12.5), v=(-65.0, 65.0), kp=(0.0, 500.0), kd=(0.0, 5.0), t=(-18.0, 18.0))
ENTER, EXIT, ZERO = (bytes.fromhex("ffffffffffffff" + c) for c in ("fc", "fd", "fe"))
TORQUE_3NM = bytes.fromhex("7fff7ff000000954")  # p=v=kp=kd~0, t_ff = 2388 -> 2.9966 N m


@pytest.fixture
def rig():
    env = sim_backend.make("insertion2d")
    env.reset(0.9)
    motors = (BoardMotor(0, "b0", 1, **RANGES, reply_length=6), BoardMotor(1, "b0", 2, **RANGES, reply_length=8))
    host = can.Bus("b0", interface="virtual", ignore_config=True)
    with MotorBoard(env, motors) as board:
        yield board, host
    host.shutdown()


def exchange(host, frames, timeout=2.0):
    for motor_id, data in frames:
        host.send(can.Message(arbitration_id=motor_id, data=data, is_extended_id=False))
    return [host.recv(timeout) for _ in frames]


def test_every_frame_is_answered_from_the_master_id_with_the_motor_id_first(rig):
    board, host = rig
    replies = exchange(host, [(1, EXIT), (2, EXIT), (1, b"\x01\x02"), (2, ZERO)])
    assert [(r.arbitration_id, r.data[0], len(r.data)) for r in replies] == [(0, 1, 6), (0, 2, 8), (0, 1, 6), (0, 2, 8)]


def test_torque_only_in_motor_mode_one_step_per_round(rig):
    board, host = rig
    exchange(host, [(1, TORQUE_3NM), (2, TORQUE_3NM)])  # rest mode: answered, stepped, no torque
    assert board.steps == 1 and board.by_joint[0].torque == 0.0
    exchange(host, [(1, ENTER), (2, ENTER)])
    assert board.steps == 1 and board.mode(0) == "motor"
    exchange(host, [(1, TORQUE_3NM), (2, TORQUE_3NM)])
    assert board.steps == 2
    t = board.by_joint[0].torque
    assert 0.75 * 2.99 < t < 0.8 * 3.0  # the firmware's feed-forward filter: 78 % of a step after 1 ms
    replies = exchange(host, [(1, TORQUE_3NM), (1, TORQUE_3NM)], timeout=0.3)
    assert board.steps == 3  # motor 1's second command of a round closed it: the first is answered
    assert replies[0] is not None and replies[1] is None


def test_zero_only_from_rest_and_silence_after_steps(rig):
    board, host = rig
    q0 = float(board.env.data.qpos[board.env.robot_qpos[0]])
    exchange(host, [(1, ENTER), (2, ENTER)])
    exchange(host, [(1, ZERO)])
    assert board.by_joint[0].zero == 0.0  # ignored in motor mode
    exchange(host, [(1, EXIT)])
    exchange(host, [(1, ZERO)])
    assert board.by_joint[0].zero == pytest.approx(q0)
    board.silence(1, after_steps=1)
    replies = exchange(host, [(1, TORQUE_3NM), (2, TORQUE_3NM)], timeout=0.3)
    assert replies[0] is not None and replies[1] is None  # went silent at that step, so no reply


def test_the_feed_forward_filter_can_be_turned_off_to_measure_it(rig):
    board, host = rig
    exchange(host, [(1, ENTER), (2, ENTER)])
    board.set_ff_filter(0.0)
    exchange(host, [(1, TORQUE_3NM), (2, TORQUE_3NM)])
    assert board.by_joint[0].torque == pytest.approx(2388 * 36 / 4095 - 18, abs=1e-5)  # all of t_ff in the first step
    with pytest.raises(ValueError, match=r"coefficient: expected a filter coefficient in \[0, 1\), got 1.0"):
        board.set_ff_filter(1.0)


@pytest.mark.parametrize("seconds", [float("inf"), float("nan"), -0.1, True, "1", None])
def test_a_stall_that_is_not_a_finite_duration_is_refused_and_the_board_keeps_answering(rig, seconds):
    board, host = rig
    with pytest.raises(ValueError, match=r"seconds: expected a number of seconds in \[0, 10.0\], got"):
        board.stall(seconds)
    (reply,) = exchange(host, [(1, ENTER)])
    assert reply is not None and reply.data[0] == 1


@pytest.mark.parametrize("seconds", [1e10, 1e308, 10**400])
def test_a_stall_longer_than_the_bus_thread_can_sleep_is_refused_and_the_board_keeps_answering(rig, seconds):
    """Finite is not enough: time.sleep overflows from about 9.2e9 s (its nanoseconds beyond int64),
    and raised inside the bus thread, so the board never answered again; an int beyond a float
    overflowed in stall itself (OverflowError, not the ValueError)."""
    board, host = rig
    with pytest.raises(ValueError, match=r"seconds: expected a number of seconds in \[0, 10.0\], got"):
        board.stall(seconds)
    (reply,) = exchange(host, [(1, ENTER)])
    assert reply is not None and reply.data[0] == 1


def test_a_stall_within_the_bound_delays_the_reply(rig):
    board, host = rig
    board.stall(0.3)
    (reply,) = exchange(host, [(1, ENTER)], timeout=0.1)
    assert reply is None
    assert host.recv(2.0) is not None
