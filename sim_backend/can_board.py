"""A simulated board of MIT-protocol motors: a MuJoCo robot's joints behind python-can buses,
each motor answering as Ben Katz's ``motorcontrol`` firmware does (hal.md 3.1).

This is the motor side, written from the firmware's own code and independent of ``hal``'s
host-side packing (so the host is tested against the protocol, not against itself):
``unpack_cmd`` and ``pack_reply`` of ``can.c``, ``float_to_uint``/``uint_to_float`` of
``math_ops.c`` in single precision as the STM32 computes them, the special frames of the RX
interrupt, the torque law of ``foc.c`` (``kp (p - theta) + t_ff_filt + kd (v - omega)``, the
feed-forward through ``t_ff_filt = 0.9 t_ff_filt + 0.1 t_ff`` at the 40 kHz PWM rate, clamped to
the torque range), and the watchdog of ``fsm.c`` (in motor mode, more than ``CAN_TIMEOUT`` = 1000
PWM ticks, 25 ms, without a command zeroes every command: the motor goes limp, not damped).

Every received frame gets a reply from the motor it names (standard id ``master_id``, byte 0
the motor's id; 6, 7 or 8 bytes as the motor is configured). A motor boots in rest mode; ``FC``
enters motor mode, ``FD`` leaves it, ``FE`` sets the present position as zero (accepted in rest
mode only, as the firmware's menu does). Torque is applied only in motor mode.

Lockstep (the simulated clock): the physics steps once per round, when every motor on the bus
has received a command since the last step (or when a motor receives its second command of a
round: the round is then closed first), and the replies to that round's commands carry the state
after the step, the state the motor measures when it answers. ``advance(steps)`` lets time pass
with no commands at all (the firmware watchdog's test). ``silence(joint)`` takes a motor off
the bus (it neither hears nor answers; its watchdog runs on), now or, with ``after_steps``, once
that many more physics steps have run (a fault at a known tick); ``restore(joint)`` puts it back.
``delay_reply(joint)`` makes a motor answer one command a round late. ``stall(seconds)`` keeps
the board's threads off the frames for a while (a simulator thread the OS has not scheduled, as
on a loaded machine): frames wait on the bus, none is lost.

The mechanism between motor and joint: ``q = zero_angle + direction * theta / gear_ratio``,
``tau_joint = direction * gear_ratio * tau_motor``, ``theta`` the motor's output angle relative
to its zero.
"""

from __future__ import annotations

import ctypes
import threading
from dataclasses import dataclass, field

import can
import numpy as np

from sim_backend.env import InsertionEnv
from sim_backend.stall import Stall

PWM_HZ = 40_000
CAN_TIMEOUT = 1000  # PWM ticks (fsm.c), 25 ms
REST, MOTOR = "rest", "motor"


def _f32(x: float) -> float:
    """``x`` rounded to single precision. One IEEE operation on single-precision operands done in
    double precision and rounded once gives exactly the single-precision result (53 >= 2 * 24 + 2),
    so this reproduces the STM32's float arithmetic operation by operation."""
    return ctypes.c_float(x).value


def ff_filter_over_step(t_ff: float, t_ff_filt: float, coefficient: float, ticks: int) -> tuple[float, float]:
    """``foc.c torque_control``'s feed-forward filter ``t_ff_filt = c t_ff_filt + (1 - c) t_ff``
    run ``ticks`` PWM periods on a held ``t_ff``: the mean it delivers over them and its last value.
    With the firmware's 0.9 over a 1 ms step (40 ticks) a change arrives 77.5 % in its first step."""
    a = coefficient ** np.arange(1, ticks + 1)
    return float(t_ff + (t_ff_filt - t_ff) * a.mean()), float(t_ff + (t_ff_filt - t_ff) * a[-1])


def _float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """``math_ops.c float_to_uint``: ``(int)((x - offset) * ((1 << bits) - 1) / span)`` in float."""
    lo, hi = _f32(lo), _f32(hi)
    span = _f32(hi - lo)
    return int(_f32(_f32(_f32(_f32(x) - lo) * float((1 << bits) - 1)) / span))


def _uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """``math_ops.c uint_to_float``: ``((float)x_int) * span / ((1 << bits) - 1) + offset``."""
    lo, hi = _f32(lo), _f32(hi)
    span = _f32(hi - lo)
    return _f32(_f32(_f32(float(u) * span) / float((1 << bits) - 1)) + lo)


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@dataclass(frozen=True)
class BoardMotor:
    """One motor as built: the joint it drives (index into the robot's joints), its bus channel and
    id, the ranges flashed into its firmware (``(lo, hi)`` for P, V, KP, KD, T, motor side), the
    mechanism (direction, gear ratio, the joint angle at its encoder zero) and its reply length."""

    joint: int
    channel: str
    motor_id: int
    p: tuple[float, float]
    v: tuple[float, float]
    kp: tuple[float, float]
    kd: tuple[float, float]
    t: tuple[float, float]
    direction: int = 1
    gear_ratio: float = 1.0
    zero_angle: float = 0.0
    reply_length: int = 6


@dataclass
class _Firmware:
    """One motor's firmware state."""

    spec: BoardMotor
    mode: str = REST
    p_des: float = 0.0
    v_des: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    t_ff: float = 0.0
    t_ff_filt: float = 0.0
    timeout: int = 0
    torque: float = 0.0  # last applied, motor side
    zero: float = 0.0  # joint angle at the encoder's zero
    silent: bool = False
    late: bool = False  # hold the next reply until the next frame arrives
    held: list[can.Message] = field(default_factory=list)
    pending: list[can.Message] = field(default_factory=list)
    ff_filter: float = 0.9  # foc.c torque_control: t_ff_filt = 0.9 t_ff_filt + 0.1 t_ff per PWM tick
    voltage_margin: float = 13.0  # V, v_max - v_ref: a 24 V bus's v_max (24 * 0.94 / sqrt 3) at no output
    temperature: int = 30
    error_code: int = 0

    def zero_commands(self) -> None:
        """``fsm.c zero_commands``: every command to zero."""
        self.p_des = self.v_des = self.kp = self.kd = self.t_ff = 0.0

    def unpack_cmd(self, d: bytes) -> None:
        """``can.c unpack_cmd``: five fields from eight bytes, clamped to the ranges."""
        s = self.spec
        p_int = (d[0] << 8) | d[1]
        v_int = (d[2] << 4) | (d[3] >> 4)
        kp_int = ((d[3] & 0xF) << 8) | d[4]
        kd_int = (d[5] << 4) | (d[6] >> 4)
        t_int = ((d[6] & 0xF) << 8) | d[7]
        self.p_des = _uint_to_float(p_int, *s.p, 16)
        self.v_des = _uint_to_float(v_int, *s.v, 12)
        self.kp = _uint_to_float(kp_int, *s.kp, 12)
        self.kd = _uint_to_float(kd_int, *s.kd, 12)
        self.t_ff = _uint_to_float(t_int, *s.t, 12)
        self.timeout = 0

    def theta(self, q: float) -> float:
        """The motor's output angle for joint angle ``q``."""
        return self.spec.direction * self.spec.gear_ratio * (q - self.zero)

    def omega(self, dq: float) -> float:
        """The motor's output speed for joint speed ``dq``."""
        return self.spec.direction * self.spec.gear_ratio * dq

    def pack_reply(self, q: float, dq: float, master_id: int) -> can.Message:
        """``can.c pack_reply``: id, position 16 bit, velocity and torque 12 bit, then by length the
        voltage margin (7 bytes: ``v_max - v_ref`` over 0..40 V, 8 bit, stored as the C ``uint8_t`` keeps
        the ``int``, modulo 256, so a negative margin wraps) or temperature and error code (8 bytes)."""
        s = self.spec
        p_int = _float_to_uint(_clamp(self.theta(q), *s.p), *s.p, 16)
        v_int = _float_to_uint(_clamp(self.omega(dq), *s.v), *s.v, 12)
        t_int = _float_to_uint(_clamp(self.torque, *s.t), *s.t, 12)
        data = [s.motor_id, p_int >> 8, p_int & 0xFF, v_int >> 4, ((v_int & 0xF) << 4) | (t_int >> 8), t_int & 0xFF]
        if s.reply_length == 7:
            data.append(_float_to_uint(self.voltage_margin, 0.0, 40.0, 8) & 0xFF)
        elif s.reply_length == 8:
            data += [self.temperature & 0xFF, self.error_code & 0xFF]
        return can.Message(arbitration_id=master_id, data=data, is_extended_id=False)

    def torque_over_step(self, q: float, dq: float, ticks: int) -> float:
        """The mean motor torque over ``ticks`` PWM periods (``foc.c torque_control``) from the
        step's start state, advancing the feed-forward filter and the watchdog."""
        if self.mode != MOTOR:
            self.torque = 0.0
            return 0.0
        if self.timeout + ticks > CAN_TIMEOUT:
            self.zero_commands()
        self.timeout += ticks
        t_ff, self.t_ff_filt = ff_filter_over_step(self.t_ff, self.t_ff_filt, self.ff_filter, ticks)
        pd = self.kp * (self.p_des - self.theta(q)) + self.kd * (self.v_des - self.omega(dq))
        self.torque = _clamp(pd + t_ff, *self.spec.t)
        return self.torque


class MotorBoard:
    """The motors ``motors`` of MuJoCo environment ``env``'s robot on virtual buses (one per
    channel), replying from id ``master_id``. ``start()`` attaches to the buses, ``stop()`` leaves."""

    def __init__(self, env: InsertionEnv, motors: tuple[BoardMotor, ...], master_id: int = 0) -> None:
        ids = [(m.channel, m.motor_id) for m in motors]
        if len(set(ids)) != len(ids):
            raise ValueError(f"motors: expected unique (channel, id) pairs, got {ids}")
        self.env = env
        self.master_id = master_id
        self.firmware = {(m.channel, m.motor_id): _Firmware(m, zero=m.zero_angle) for m in motors}
        self.by_joint = {m.joint: self.firmware[(m.channel, m.motor_id)] for m in motors}
        self.channels = tuple(dict.fromkeys(m.channel for m in motors))
        self.ticks_per_step = int(round(env.dt * PWM_HZ))
        self.steps = 0
        self.frames_seen = 0
        self._silence_at: dict[int, int] = {}
        self._stall = Stall()
        self._lock = threading.RLock()
        self._seen = threading.Condition(self._lock)
        self._buses: dict[str, can.BusABC] = {}
        self._notifier: can.Notifier | None = None

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        """Attach to the buses and answer frames (from python-can's notifier threads)."""
        if self._notifier is not None:
            return
        self._buses = {ch: can.Bus(ch, interface="virtual", ignore_config=True) for ch in self.channels}
        self._notifier = can.Notifier(list(self._buses.values()), [self._on_frame], timeout=0.05)

    def stop(self) -> None:
        """Leave the buses."""
        if self._notifier is None:
            return
        self._notifier.stop()
        self._notifier = None
        for bus in self._buses.values():
            bus.shutdown()
        self._buses = {}

    def __enter__(self) -> "MotorBoard":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the scene ------------------------------------------------------------------------
    def reset(self, context: float) -> None:
        """Put the scene at its task's start with friction ``context``. The robot is teleported,
        so the motors restart their control as on entering motor mode (commands, feed-forward
        filter and watchdog at zero; the mode stays): every episode starts as the first."""
        with self._lock:
            self.env.reset(context)
            for fw in self.firmware.values():
                fw.zero_commands()
                fw.t_ff_filt = fw.torque = 0.0
                fw.timeout = 0

    def set_context(self, context: float) -> None:
        """Friction ``context`` from now on; the robot stays where it is."""
        with self._lock:
            self.env.begin(context)

    def silence(self, joint: int, after_steps: int = 0) -> None:
        """Take joint ``joint``'s motor off the bus, after ``after_steps`` more physics steps."""
        with self._lock:
            if after_steps > 0:
                self._silence_at[joint] = self.steps + after_steps
                return
            fw = self.by_joint[joint]
            fw.silent = True
            fw.pending.clear()

    def delay_reply(self, joint: int) -> None:
        """Joint ``joint``'s motor sends its next command reply a round late (when its next frame arrives)."""
        with self._lock:
            self.by_joint[joint].late = True

    def stall(self, seconds: float) -> None:
        """Take no frame for ``seconds`` from now (they wait on the bus); a ValueError for a
        duration that is not a number of seconds in [0, ``sim_backend.stall.MAX_STALL_S``]."""
        self._stall.start(seconds)

    def restore(self, joint: int) -> None:
        """Put joint ``joint``'s motor back on the bus."""
        with self._lock:
            self.by_joint[joint].silent = False

    def set_error(self, joint: int, code: int) -> None:
        """Make joint ``joint``'s motor report error ``code`` (8-byte replies only carry it)."""
        with self._lock:
            self.by_joint[joint].error_code = code

    def set_ff_filter(self, coefficient: float) -> None:
        """Every motor's feed-forward filter coefficient per PWM tick from now on: the firmware's 0.9
        (``foc.c``), or 0 to pass ``t_ff`` straight and measure what the filter does to an episode
        (``scripts/can_quantisation_tolerance.py``, docs/deploy_can.md section 4)."""
        if not 0.0 <= coefficient < 1.0:
            raise ValueError(f"coefficient: expected a filter coefficient in [0, 1), got {coefficient}")
        with self._lock:
            for fw in self.firmware.values():
                fw.ff_filter = float(coefficient)

    def mode(self, joint: int) -> str:
        """``"rest"`` or ``"motor"``."""
        return self.by_joint[joint].mode

    def advance(self, steps: int) -> None:
        """Let ``steps`` physics steps pass without any command arriving."""
        with self._lock:
            for _ in range(steps):
                self._step()

    # -- the firmware ---------------------------------------------------------------------
    def _send(self, fw: _Firmware, msg: can.Message) -> None:
        bus = self._buses.get(fw.spec.channel)
        if bus is not None:
            bus.send(msg)

    def _reply(self, fw: _Firmware) -> can.Message:
        j = fw.spec.joint
        q, dq = self.env.data.qpos[self.env.robot_qpos[j]], self.env.data.qvel[self.env.robot_dof[j]]
        return fw.pack_reply(float(q), float(dq), self.master_id)

    def _step(self) -> None:
        """One physics step with every motor's torque (joints without a motor get none)."""
        env = self.env
        q, dq = env.data.qpos[env.robot_qpos], env.data.qvel[env.robot_dof]
        tau = np.zeros(env.n_joints)
        for j, fw in self.by_joint.items():
            t = fw.torque_over_step(float(q[j]), float(dq[j]), self.ticks_per_step)
            tau[j] = fw.spec.direction * fw.spec.gear_ratio * t
        env.advance(tau)
        self.steps += 1
        for joint in [j for j, at in self._silence_at.items() if at <= self.steps]:
            del self._silence_at[joint]
            self.silence(joint)

    def _close_round(self) -> None:
        self._step()
        for fw in self.firmware.values():
            for _ in fw.pending:
                reply = self._reply(fw)
                if fw.late:
                    fw.late = False
                    fw.held.append(reply)
                else:
                    self._send(fw, reply)
            fw.pending.clear()

    def wait_seen(self, frames: int, timeout_s: float) -> bool:
        """Wait until the board has handled ``frames`` frames since it started (answered, or
        ignored as a silent motor's); False after ``timeout_s``. A lockstep host that counts what
        it sent knows from this that every reply the board will send is on the bus."""
        with self._seen:
            return self._seen.wait_for(lambda: self.frames_seen >= frames, timeout_s)

    def _on_frame(self, msg: can.Message) -> None:
        self._stall.serve()
        with self._seen:
            try:
                self._handle(msg)
            finally:
                self.frames_seen += 1
                self._seen.notify_all()

    def _handle(self, msg: can.Message) -> None:
        """The RX interrupt: special frames, commands, a reply for every frame."""
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        fw = self.firmware.get((msg.channel, msg.arbitration_id))
        if fw is None or fw.silent:
            return
        while fw.held:
            self._send(fw, fw.held.pop(0))
        data = bytes(msg.data)
        if len(data) == 8 and data[:7] == b"\xff" * 7 and data[7] in (0xFC, 0xFD, 0xFE):
            self._special(fw, data[7])
            self._send(fw, self._reply(fw))
            return
        if len(data) != 8:
            self._send(fw, self._reply(fw))
            return
        if fw.pending:
            self._close_round()
        fw.unpack_cmd(data)
        fw.pending.append(msg)
        if all(f.pending for f in self.firmware.values() if not f.silent):
            self._close_round()

    def _special(self, fw: _Firmware, code: int) -> None:
        if code == 0xFC:  # from rest only; in motor mode the firmware ignores it (but answers)
            if fw.mode == MOTOR:
                return
            fw.mode = MOTOR
            fw.zero_commands()
            fw.t_ff_filt = 0.0
            fw.timeout = 0
        elif code == 0xFD:
            fw.mode = REST
            fw.zero_commands()
            fw.torque = 0.0
        elif fw.mode == REST:  # 0xFE: zero at the present position, from the menu only
            j = fw.spec.joint
            fw.zero = float(self.env.data.qpos[self.env.robot_qpos[j]])
