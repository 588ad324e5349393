"""Test helpers: the Panda's ``[backends.can]`` table as a mapping, and small variants."""

from __future__ import annotations

import copy
import tomllib

PANDA_CAN = tomllib.loads('''
reply_timeout_s = 0.5
stop_damping_s = 0.01
[ranges.ak80_64]
p = [-12.5, 12.5]
v = [-8.0, 8.0]
kp = [0.0, 500.0]
kd = [0.0, 5.0]
t = [-144.0, 144.0]
[ranges.ak80_9]
p = [-12.5, 12.5]
v = [-50.0, 50.0]
kp = [0.0, 500.0]
kd = [0.0, 5.0]
t = [-18.0, 18.0]
[[buses]]
channel = "can0"
interface = "virtual"
bitrate = 1000000
[[buses]]
channel = "can1"
interface = "virtual"
bitrate = 1000000
[[buses]]
channel = "can2"
interface = "virtual"
bitrate = 1000000
[[motors]]
joint = "panda_joint1"
bus = "can0"
id = 1
ranges = "ak80_64"
reply_length = 8
[[motors]]
joint = "panda_joint2"
bus = "can0"
id = 2
ranges = "ak80_64"
direction = -1
reply_length = 8
[[motors]]
joint = "panda_joint3"
bus = "can1"
id = 3
ranges = "ak80_64"
reply_length = 8
[[motors]]
joint = "panda_joint4"
bus = "can1"
id = 4
ranges = "ak80_64"
direction = -1
zero_offset = -1.5
reply_length = 8
[[motors]]
joint = "panda_joint5"
bus = "can2"
id = 5
ranges = "ak80_9"
[[motors]]
joint = "panda_joint6"
bus = "can2"
id = 6
ranges = "ak80_9"
[[motors]]
joint = "panda_joint7"
bus = "can2"
id = 7
ranges = "ak80_9"
gear_ratio = 2.0
reply_length = 7
''')


def panda_can(**changes) -> dict:
    """A deep copy of the Panda table with top-level ``changes``."""
    table = copy.deepcopy(PANDA_CAN)
    table.update(changes)
    return table


def panda_robot(table: dict | None = None):
    """A stand-in for ``robots.load_robot("panda")`` carrying ``table`` as ``backends.can``."""
    from types import SimpleNamespace

    from safety import load_limits
    from sim_backend.robot_assets import PANDA_ARM_JOINTS

    return SimpleNamespace(name="panda", path="panda.toml", joint_names=PANDA_ARM_JOINTS, limits=load_limits("panda"),
                           backends={"can": panda_can() if table is None else table})
