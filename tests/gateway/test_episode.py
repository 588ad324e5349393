"""Episodes are measured above hal, from the JointState through the robot model, and agree with
MuJoCo's own measurement of the same episode; the runner drives any Backend."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.rollout import EpisodeRunner
from hal.fake_backend import FakeBackend
from robots import load_robot
from rt_controller.controllers import fixed_gain_params


@pytest.fixture(scope="module")
def runners():
    return {task: EpisodeRunner(task, cross_check=True) for task in ("insertion2d", "insertion_panda")}


@pytest.mark.parametrize("task, context, stiffness", [
    ("insertion2d", 0.3, 4000.0),     # seats
    ("insertion2d", 1.5, 1200.0),     # too soft for the friction: runs to the step limit
    ("insertion_panda", 0.9, 1500.0),  # seats
    ("insertion_panda", 1.5, 6000.0),  # too stiff: the wrist's speed limit trips the safety layer
])
def test_the_gateways_episode_agrees_with_mujocos_own_measurement(runners, task, context, stiffness):
    runner = runners[task]
    result = runner.run(fixed_gain_params(stiffness, runner.spec.effective_mass, runner.dim), context)
    ours = result.info
    if ours["aborted"]:
        runner.backend.env.abort(ours["aborted"])  # MuJoCo's env does not see the safety layer
    mujoco = runner.backend.env.info()
    assert (ours["success"], ours["steps"], ours["aborted"]) == (mujoco.success, mujoco.steps, mujoco.aborted)
    assert ours["return"] == pytest.approx(mujoco.return_, rel=1e-6)
    assert ours["peak_torque"] == pytest.approx(mujoco.peak_torque, rel=1e-6)
    assert ours["distance"] == pytest.approx(mujoco.distance, rel=1e-6)
    if ours["success"]:
        assert ours["insertion_time_s"] == pytest.approx(mujoco.insertion_time_s, abs=1e-12)


def test_the_runner_drives_any_backend():
    """A backend with no scene at all (unit-inertia joints starting at the task's start pose):
    nothing resets it, the episode starts where it is and is measured from its states alone."""
    robot = load_robot("insertion2d")
    backend = FakeBackend(2, q0=robot.task("insertion2d").start_q, inertia=robot.model.tool.mass, position_limit=1.0)
    runner = EpisodeRunner("insertion2d", robot, backend=backend)
    result = runner.run(fixed_gain_params(3000.0, 1.0, 2), 0.9)
    assert result.info["success"] and result.info["aborted"] is None
    assert result.info["peak_contact_force"] is None  # only a simulator measures contact forces
    assert 0 < result.info["steps"] == len(backend.written) < runner.spec.max_steps
    assert np.all(np.abs(backend.q) <= runner.spec.success_tolerance)
    assert result.info["insertion_time_s"] == pytest.approx(result.info["steps"] * 1e-3)


def test_a_stop_ends_the_episode_as_an_abort(runners):
    runner = runners["insertion2d"]
    ticks = []
    result = runner.run(fixed_gain_params(4000.0, 1.0, 2), 0.6, stop=lambda: "estop: operator" if len(ticks) >= 5 else None,
                        on_tick=ticks.append)
    assert len(ticks) == 5 and result.info["aborted"] == "estop: operator" and not result.info["success"]
    assert result.info["steps"] == 5  # the steps that ran, not the horizon
    assert runner.refuse(0.6, "rejected: a bad parameter set").info["steps"] == 0  # nothing ran
