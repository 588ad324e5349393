"""The CAN backend's settings: the robot file's ``[backends.can]`` table parsed into frozen values,
and the bus budget it implies (hal.md 3.1).

The table (``docs/deploy_can.md`` shows a whole one)::

    [backends.can]
    master_id = 0              # the id the motors answer from
    reply_timeout_s = 0.0008   # how long a read waits for the replies of the last command
    stop_damping_s = 0.05      # firmware damping before leaving motor mode on error/deactivate
    load_limit = 0.8           # refuse a layout that loads any bus more than this at the loop rate
    [backends.can.ranges.ak80_64]   # one motor firmware's scaling ranges, motor side
    p = [-12.5, 12.5]; v = [-8.0, 8.0]; kp = [0.0, 500.0]; kd = [0.0, 5.0]; t = [-144.0, 144.0]
    [[backends.can.buses]]
    channel = "can0"; interface = "socketcan"; bitrate = 1000000
    [[backends.can.motors]]
    joint = "panda_joint1"; bus = "can0"; id = 1; ranges = "ak80_64"
    direction = 1; gear_ratio = 1.0; zero_offset = 0.0; reply_length = 8

A joint's angle, speed and torque from its motor's: ``q = zero_offset + direction * p /
gear_ratio``, ``dq = direction * v / gear_ratio``, ``tau = direction * gear_ratio * t``.
Every error names ``<file>: backends.can.<field>``, the value and what was expected.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.mit_protocol import FIELDS, REPLY_LENGTHS, MitRanges

MAX_STD_ID = 0x7FF
COMMAND_LENGTH = 8
MAX_BITRATE = 1_000_000  # classic CAN


def _cut(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class CanSettingsError(ValueError):
    """A ``[backends.can]`` field is missing or wrong."""


@dataclass(frozen=True)
class CanBus:
    """One bus: ``channel`` (``can0``, or any name on the virtual interface), python-can
    ``interface`` (``socketcan`` on a robot, ``virtual`` in tests) and ``bitrate`` (bit/s)."""

    channel: str
    interface: str
    bitrate: int


@dataclass(frozen=True)
class CanMotor:
    """One joint's motor: the joint (name and index in the robot's joints), its bus channel and
    id, firmware ranges, direction (+1 or -1), gear ratio between motor output and joint, the
    joint angle at the motor's zero, and the reply length its firmware sends (6, 7 or 8)."""

    joint: str
    joint_index: int
    bus: str
    motor_id: int
    ranges: MitRanges
    direction: int
    gear_ratio: float
    zero_offset: float
    reply_length: int


@dataclass(frozen=True)
class BusLoad:
    """The budget of one bus at the loop rate: worst-case bit-stuffed frame lengths (hal.md 3.1:
    ``44 + 8 DLC + 3`` bits plus ``floor((33 + 8 DLC) / 4)`` stuff bits) of every command and reply."""

    channel: str
    bitrate: int
    rate_hz: float
    exchanges_bits: tuple[tuple[int, int], ...]  # per motor: (command bits, reply bits)

    @property
    def busy_s(self) -> float:
        """Bus time per loop period (s)."""
        return sum(c + r for c, r in self.exchanges_bits) / self.bitrate

    @property
    def load(self) -> float:
        """Fraction of the bus the loop uses."""
        return self.busy_s * self.rate_hz

    def arithmetic(self) -> str:
        """The computation, spelled out."""
        terms = " + ".join(f"({c} + {r})" for c, r in self.exchanges_bits)
        return (f"bus {self.channel}: {len(self.exchanges_bits)} motors, command + reply bits {terms} = "
                f"{sum(c + r for c, r in self.exchanges_bits)} bits at {self.bitrate} bit/s = "
                f"{self.busy_s * 1e6:.0f} us of every {1e6 / self.rate_hz:.0f} us period "
                f"({self.rate_hz:.0f} Hz) = {100 * self.load:.1f} % load")


def frame_bits(length: int) -> int:
    """Worst-case length (bits) of a classic CAN 2.0A data frame of ``length`` bytes."""
    return 44 + 8 * length + 3 + (33 + 8 * length) // 4


@dataclass(frozen=True)
class CanSettings:
    """The parsed ``[backends.can]`` table; ``motors`` in the robot's joint order."""

    source: str
    buses: tuple[CanBus, ...]
    motors: tuple[CanMotor, ...]
    master_id: int = 0
    reply_timeout_s: float = 0.0008
    stop_damping_s: float = 0.05
    load_limit: float = 0.8

    def bus_loads(self, rate_hz: float) -> tuple[BusLoad, ...]:
        """Every bus's budget at ``rate_hz``."""
        return tuple(BusLoad(b.channel, b.bitrate, rate_hz, tuple(
            (frame_bits(COMMAND_LENGTH), frame_bits(m.reply_length)) for m in self.motors if m.bus == b.channel))
            for b in self.buses)

    def check_bus_load(self, rate_hz: float) -> None:
        """Refuse a layout that loads any bus beyond ``load_limit`` at ``rate_hz``."""
        over = [b for b in self.bus_loads(rate_hz) if b.load > self.load_limit]
        if over:
            raise CanSettingsError(
                f"{self.source}: backends.can.motors: " + "; ".join(b.arithmetic() for b in over)
                + f": expected at most {100 * self.load_limit:.0f} % per bus; move motors to another bus "
                "(backends.can.buses) or run the loop slower")

    def joint_order(self) -> NDArray[np.int64]:
        """Each motor's joint index, in motor order."""
        return np.array([m.joint_index for m in self.motors])


def _field(table: Mapping, key: str, where: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
    if key not in table:
        if default is ...:
            raise CanSettingsError(f"{where}.{key}: missing")
        return default
    value = table[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        names = " or ".join(k.__name__ for k in kinds)
        raise CanSettingsError(f"{where}.{key}: expected {names}, got {_cut(value)}")
    return value


def _number(table: Mapping, key: str, where: str, default: Any = ..., positive: bool = False) -> float:
    value = float(_field(table, key, where, (int, float), default))
    if not np.isfinite(value) or (positive and value <= 0):
        raise CanSettingsError(f"{where}.{key}: expected a {'positive' if positive else 'finite'} number, got {_cut(value)}")
    return value


def _ranges(table: Any, where: str) -> MitRanges:
    if not isinstance(table, Mapping):
        raise CanSettingsError(f"{where}: expected a table of {list(FIELDS)}, got {_cut(table)}")
    unknown = sorted(set(table) - set(FIELDS))
    if unknown:
        raise CanSettingsError(f"{where}: unknown fields {unknown}, expected {list(FIELDS)}")
    values = {}
    for name in FIELDS:
        pair = _field(table, name, where, list)
        if len(pair) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in pair) \
                or not pair[0] < pair[1]:
            raise CanSettingsError(f"{where}.{name}: expected [lo, hi] with lo < hi, got {_cut(pair)}")
        values[name] = (float(pair[0]), float(pair[1]))
    return MitRanges(**values)


def parse_can_settings(table: Mapping, joint_names: Sequence[str], source: str) -> CanSettings:
    """``CanSettings`` from the raw ``[backends.can]`` ``table`` of the robot file ``source``
    whose joints are ``joint_names``; every joint needs exactly one motor."""
    where = f"{source}: backends.can"
    if not isinstance(table, Mapping):
        raise CanSettingsError(f"{where}: expected a table, got {_cut(table)}")
    known = {"master_id", "reply_timeout_s", "stop_damping_s", "load_limit", "ranges", "buses", "motors"}
    unknown = sorted(set(table) - known)
    if unknown:
        raise CanSettingsError(f"{where}: unknown fields {unknown}, expected some of {sorted(known)}")
    master_id = _field(table, "master_id", where, int, 0)
    if not 0 <= master_id <= MAX_STD_ID:
        raise CanSettingsError(f"{where}.master_id: expected 0..{MAX_STD_ID}, got {master_id}")
    reply_timeout = _number(table, "reply_timeout_s", where, 0.0008, positive=True)
    stop_damping = _number(table, "stop_damping_s", where, 0.05)
    if stop_damping < 0:
        raise CanSettingsError(f"{where}.stop_damping_s: expected >= 0, got {stop_damping}")
    load_limit = _number(table, "load_limit", where, 0.8, positive=True)
    if load_limit > 1:
        raise CanSettingsError(f"{where}.load_limit: expected a fraction in (0, 1], got {load_limit}")

    ranges_table = _field(table, "ranges", where, Mapping)
    ranges = {name: _ranges(r, f"{where}.ranges.{name}")
              for name, r in ranges_table.items()}

    buses: list[CanBus] = []
    for i, b in enumerate(_field(table, "buses", where, list)):
        w = f"{where}.buses[{i}]"
        if not isinstance(b, Mapping):
            raise CanSettingsError(f"{w}: expected a table, got {_cut(b)}")
        channel = _field(b, "channel", w, str)
        interface = _field(b, "interface", w, str)
        bitrate = _field(b, "bitrate", w, int, MAX_BITRATE)
        if not 0 < bitrate <= MAX_BITRATE:
            raise CanSettingsError(f"{w}.bitrate: expected 1..{MAX_BITRATE} bit/s (classic CAN), got {bitrate}")
        if channel in {x.channel for x in buses}:
            raise CanSettingsError(f"{w}.channel: {channel!r} is listed twice")
        buses.append(CanBus(channel, interface, bitrate))
    if not buses:
        raise CanSettingsError(f"{where}.buses: expected at least one bus")
    channels = [b.channel for b in buses]

    motors: list[CanMotor] = []
    joints = list(joint_names)
    for i, m in enumerate(_field(table, "motors", where, list)):
        w = f"{where}.motors[{i}]"
        if not isinstance(m, Mapping):
            raise CanSettingsError(f"{w}: expected a table, got {_cut(m)}")
        extra = sorted(set(m) - {"joint", "bus", "id", "ranges", "direction", "gear_ratio", "zero_offset", "reply_length"})
        if extra:
            raise CanSettingsError(f"{w}: unknown fields {extra}")
        joint = _field(m, "joint", w, str)
        if joint not in joints:
            raise CanSettingsError(f"{w}.joint: expected one of {joints}, got {_cut(joint)}")
        bus = _field(m, "bus", w, str)
        if bus not in channels:
            raise CanSettingsError(f"{w}.bus: expected one of {channels} (backends.can.buses), got {_cut(bus)}")
        motor_id = _field(m, "id", w, int)
        if not 0 <= motor_id <= MAX_STD_ID or motor_id == master_id:
            raise CanSettingsError(f"{w}.id: expected 0..{MAX_STD_ID} other than master_id {master_id}, got {motor_id}")
        range_name = _field(m, "ranges", w, str)
        if range_name not in ranges:
            raise CanSettingsError(f"{w}.ranges: expected one of {sorted(ranges)} (backends.can.ranges), got {_cut(range_name)}")
        direction = _field(m, "direction", w, int, 1)
        if direction not in (1, -1):
            raise CanSettingsError(f"{w}.direction: expected 1 or -1, got {direction}")
        gear = _number(m, "gear_ratio", w, 1.0, positive=True)
        zero = _number(m, "zero_offset", w, 0.0)
        length = _field(m, "reply_length", w, int, 6)
        if length not in REPLY_LENGTHS:
            raise CanSettingsError(f"{w}.reply_length: expected one of {REPLY_LENGTHS}, got {length}")
        for other in motors:
            if other.joint == joint:
                raise CanSettingsError(f"{w}.joint: {joint!r} already has a motor")
            if (other.bus, other.motor_id) == (bus, motor_id):
                raise CanSettingsError(f"{w}.id: {motor_id} is already used on bus {bus!r}")
        motors.append(CanMotor(joint, joints.index(joint), bus, motor_id, ranges[range_name], direction, gear, zero, length))
    missing = [j for j in joints if j not in {m.joint for m in motors}]
    if missing:
        raise CanSettingsError(f"{where}.motors: expected a motor for every joint, missing {missing}")
    motors.sort(key=lambda m: m.joint_index)
    return CanSettings(source, tuple(buses), tuple(motors), master_id, reply_timeout, stop_damping, load_limit)
