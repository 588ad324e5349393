"""A robot is one validated configuration file; errors name the file and the field."""

from __future__ import annotations

import numpy as np
import pytest

from hal.registry import create_backend
from robots import ROBOTS_DIR, load_robot
from rt_controller.panda_model import PandaModel

PANDA_TEXT = (ROBOTS_DIR / "panda.toml").read_text()


def test_shipped_robots_load_with_their_tasks():
    panda = load_robot("panda")
    assert panda.n_joints == 7 and panda.joint_names[0] == "panda_joint1" and panda.model.kind == "urdf"
    assert panda.model.urdf_path().name == "panda.urdf"
    np.testing.assert_allclose(panda.limits.jerk_limit, [7500, 3750, 5000, 6250, 7500, 10000, 10000])
    task = panda.task("insertion_panda")
    assert task.goal_rotation.shape == (3, 3) and task.start_q.shape == (7,)
    planar = load_robot("insertion2d")
    assert planar.model.kind == "point" and planar.task("insertion2d").goal_rotation is None
    assert dict(panda.backend_table("mujoco")) == {"flange_body": "panda_link7", "flange_offset": 0.107}
    assert dict(planar.backend_table("can")) == {}


def test_the_start_pose_puts_the_tool_beside_and_above_the_goal():
    panda = load_robot("panda")
    task = panda.task("insertion_panda")
    tip = PandaModel(panda.model).tool_pose(task.start_q).translation
    np.testing.assert_allclose(tip - task.goal_position, [0.02, 0.0, 0.04], atol=2e-4)


def write(tmp_path, text: str):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("old, new, message", [
    ('start_q = [0.0, -0.211, 0.0, -2.5303, 0.0, 2.3193, 0.0]', 'start_q = [0.0, -0.211, 0.0]',
     r"robot.toml: tasks.insertion_panda.start_q: expected 7 finite numbers, got \[0.0, -0.211, 0.0\]"),
    ('start_q = [0.0, -0.211, 0.0, -2.5303, 0.0, 2.3193, 0.0]', 'start_q = [0.0, -0.211, 0.0, -0.05, 0.0, 2.3193, 0.0]',
     r"tasks.insertion_panda.start_q: expected inside the joint limits"),
    ('goal_rotation = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]', 'goal_rotation = [[2.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]',
     r"tasks.insertion_panda.goal_rotation: expected a 3x3 rotation matrix"),
    ('mass = 0.05 ', 'mass = "heavy" ', r"robot.toml: model.tool.mass: expected a positive finite number, got 'heavy'"),
    ('kind = "urdf"', 'kind = "sdf"', r"model.kind: expected one of \['urdf', 'point'\], got 'sdf'"),
    ('watchdog_ticks = 20 ', 'watchdog_ticks = 2.5 ', r"limits.watchdog_ticks: expected a positive integer, got 2.5"),
    ('limit_scale = 0.2', 'limit_scale = 1.5', r"homing.limit_scale: expected a fraction in \(0, 1\]"),
    ('[homing]', '[homing]\nspeed = 3', r"robot.toml: homing: unknown fields \['speed'\]"),
    ('k0_ref = 1500.0', 'k0_ref = -1.0', r"tasks.insertion_panda.family.k0_ref: expected a positive finite number"),
    ('name = "panda"', 'name = "pan da"', r"robot.toml: name: expected a name"),
    ('damping = [50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0]', 'damping = [50.0]', r"homing.damping: expected 7 finite positive numbers"),
])
def test_bad_fields_are_named_with_the_file(tmp_path, old, new, message):
    assert old in PANDA_TEXT
    with pytest.raises(ValueError, match=message):
        load_robot(write(tmp_path, PANDA_TEXT.replace(old, new, 1)))


def test_unknown_robot_and_bad_toml(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no robot named 'kuka'; shipped robots: \['insertion2d', 'panda'\]"):
        load_robot("kuka")
    with pytest.raises(ValueError, match="robot.toml: not valid TOML"):
        load_robot(write(tmp_path, "name = "))
    with pytest.raises(ValueError, match=r"robot.toml: tasks: no table \[tasks.insertion2d\]"):
        load_robot(write(tmp_path, PANDA_TEXT)).task("insertion2d")


def test_a_new_slot_position_is_a_new_file(tmp_path):
    """Moving the goal moves MuJoCo's slot with it: the scene is built from the file."""
    moved = PANDA_TEXT.replace("goal_position = [0.42, 0.0, 0.148]", "goal_position = [0.42, 0.05, 0.148]")
    robot = load_robot(write(tmp_path, moved))
    backend = create_backend("mujoco", robot, "insertion_panda")
    np.testing.assert_allclose(backend.env.goal, [0.42, 0.05, 0.148])
    np.testing.assert_allclose(backend.env.model.body("slot_fixture").pos, [0.42, 0.05, 0.16])


def test_mujoco_settings_are_checked(tmp_path):
    robot = load_robot(write(tmp_path, PANDA_TEXT.replace("flange_offset = 0.107", "flange_offset = \"far\"")))
    with pytest.raises(ValueError, match=r"robot.toml: backends.mujoco.flange_offset: expected a finite number"):
        create_backend("mujoco", robot, "insertion_panda")
