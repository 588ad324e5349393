"""The robot compensates gravity, end to end: ``civic driver --sim --lockstep --compensate-gravity``
(in a process of its own) adds g(q) of its MuJoCo model to every command, as franka_ros2's libfranka
does; civic's Zenoh backend, told so by the robot file (``robots/panda.toml``:
``backends.zenoh.robot_compensates_gravity = true``), commands the torque beyond gravity. The episode
is then the MuJoCo backend's, where civic compensates: same success, steps, safety decisions and
return. Compensating twice (civic adds g as well) pushes the peg up by one gravity and fails."""

from __future__ import annotations

import pytest

from gateway.rollout import EpisodeRunner
from hal.ros2_sim_driver import spawn_driver
from hal.zenoh_backend import from_robot
from robots import load_robot
from rt_controller.controllers import fixed_gain_params
from sim_backend.tasks import task_spec

TASK = "insertion_panda"
ROBOT = load_robot("panda")
# Why 1e-9: the runs differ only in who computes g(q), Pinocchio in civic's law (MuJoCo backend) or
# MuJoCo's RNE in the driver (they agree to about 1e-14 N m, tests/rt_controller/test_robot_gravity.py
# and tests/sim_backend/test_consistency.py), and in rounding ((tau - g) + g is not tau to the last
# bit), which the contact dynamics carry on. Measured: 6e-14 (1500 N/m), 5e-16 (3553 N/m). Compensating
# twice changes the return by more than 10 %.
GRAVITY_RTOL = 1e-9


@pytest.fixture(scope="module")
def driver():
    with spawn_driver("panda", TASK, lockstep=True, compensate_gravity=True) as (endpoint, _):
        yield endpoint


def _theta(stiffness: float):
    return fixed_gain_params(stiffness, task_spec(TASK).effective_mass, 3)


def _zenoh_episode(endpoint: str, stiffness: float, civic_adds_gravity: bool = False):
    backend = from_robot(ROBOT, TASK, connect=[endpoint])
    try:
        assert backend.compensates_gravity  # from the robot file
        if civic_adds_gravity:
            backend.compensates_gravity = False  # what the setting prevents: civic adds g(q) too
        return EpisodeRunner(TASK, ROBOT, backend=backend).run(_theta(stiffness), 0.9)
    finally:
        backend.close()


@pytest.mark.parametrize("stiffness", [1500.0, 3553.0])  # 3553: the filter cuts torque and rate for 100+ ticks
def test_episode_with_the_robot_compensating_gravity_is_the_mujoco_episode(driver, stiffness):
    mujoco_runner = EpisodeRunner(TASK, ROBOT)
    assert not mujoco_runner.backend.compensates_gravity
    mujoco = mujoco_runner.run(_theta(stiffness), 0.9)
    zenoh = _zenoh_episode(driver, stiffness)
    assert zenoh.info["success"] == mujoco.info["success"] is True
    assert zenoh.info["steps"] == mujoco.info["steps"]
    assert zenoh.info["return"] == pytest.approx(mujoco.info["return"], rel=GRAVITY_RTOL)
    assert zenoh.info["peak_torque"] == pytest.approx(mujoco.info["peak_torque"], rel=GRAVITY_RTOL)
    assert zenoh.loop["safety_counts"] == mujoco.loop["safety_counts"]
    if stiffness > 3000:
        assert mujoco.loop["safety_counts"].get("torque_limit", 0) > 0


def test_gravity_compensated_twice_fails_the_episode(driver):
    mujoco = EpisodeRunner(TASK, ROBOT).run(_theta(1500.0), 0.9)
    twice = _zenoh_episode(driver, 1500.0, civic_adds_gravity=True)
    assert mujoco.info["success"] and not twice.info["success"]
    assert twice.info["return"] < 1.1 * mujoco.info["return"]  # returns are negative: 10 % worse at least


def test_a_robot_file_that_disagrees_with_the_driver_is_refused(driver, tmp_path):
    text = ROBOT.path.read_text().replace("robot_compensates_gravity = true", "robot_compensates_gravity = false")
    path = tmp_path / "panda.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"panda\.toml: backends\.zenoh\.robot_compensates_gravity: .*twice"):
        from_robot(load_robot(path), TASK, connect=[driver])
