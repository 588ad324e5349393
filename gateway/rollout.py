"""Run one episode through the loop on a MuJoCo backend: the gateway's unit of work.

``EpisodeRunner`` wires, once per task, the backend, the task's controller (joint-space IMOGIC
for Insertion2D, operational-space IMOGIC for InsertionPanda, goal at the seated peg), the
safety filter with the robot's limits and the stability monitor; ``run`` validates a parameter
set, resets the backend with a friction context and runs the loop until the episode ends,
recording the stiffness trace of thesis Fig. 4.4 and every safety event. A safety trip (the
filter leaving its normal mode) ends the episode at once, charged as a failure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.backend import Lifecycle
from hal.registry import create_backend
from robots import RobotConfig, load_robot
from rt_controller.controllers import CartesianImogicController, Controller, JointImogicController, fixed_gain_params
from rt_controller.loop import ControlLoop, TickRecord
from rt_controller.panda_model import PandaModel
from rt_controller.params import ImogicParams
from rt_controller.torque_law import Goal
from safety import SafetyFilter, SafetyMode, StabilityMonitor, validate_params
from sim_backend.tasks import task_spec


@dataclass(frozen=True)
class RolloutResult:
    """One episode: the environment's summary, the stiffness-norm trace (one value every
    ``trace_period_s``), safety events and the loop's statistics."""

    info: dict
    stiffness_trace: list[float]
    trace_period_s: float
    safety_events: list[dict]
    loop: dict

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {**self.info, "stiffness_trace": self.stiffness_trace, "trace_period_s": self.trace_period_s,
                "safety_events": self.safety_events, "loop": self.loop}


def task_controller(robot: RobotConfig, task: str) -> Controller:
    """The controller of ``task`` on ``robot``, its goal the robot file's seated pose: operational-space
    IMOGIC on the tool's translation for a URDF robot, joint-space IMOGIC for a 'point' robot.
    Its parameter set is a placeholder, replaced by every run's theta."""
    poses = robot.task(task)
    dim = poses.goal_position.shape[0]
    placeholder = fixed_gain_params(1.0, 1.0, dim)
    if robot.model.kind == "urdf":
        return CartesianImogicController(placeholder, Goal(poses.goal_position, poses.goal_rotation),
                                         PandaModel(robot.model))
    return JointImogicController(placeholder, poses.goal_position, mass=robot.model.tool.mass)


class EpisodeRunner:
    """Runs episodes of ``task`` on ``robot`` (default the task's robot) on a MuJoCo backend;
    ``dim`` is the IMOGIC state dimension (2 joints or 3-D translation)."""

    def __init__(self, task: str, robot: RobotConfig | str | None = None, **options) -> None:
        spec = task_spec(task)
        self.robot = robot if isinstance(robot, RobotConfig) else load_robot(robot or spec.robot)
        self.backend = create_backend("mujoco", self.robot, task, **options)
        self.task = task
        self.limits = self.robot.limits
        self.controller = task_controller(self.robot, task)
        self.dim = self.controller.dim
        tool_position = getattr(self.controller, "tool_position", None)
        self.safety = SafetyFilter(self.limits, tool_position)
        self.monitor = StabilityMonitor(self.limits.lyapunov_tolerance)
        self.backend.configure()
        self.backend.activate()

    def refuse(self, context: float, reason: str) -> RolloutResult:
        """An episode aborted before its first step (a refused parameter set), charged as such."""
        self.backend.reset(context)
        self.backend.env.abort(reason)
        return RolloutResult(info=self.backend.env.info().to_dict(), stiffness_trace=[], trace_period_s=0.0,
                             safety_events=[], loop={})

    def run(self, theta: ImogicParams, context: float, trace_every: int = 10) -> RolloutResult:
        """Validate ``theta``, reset with friction ``context`` and run until success or the step limit."""
        validate_params(theta, self.limits, self.dim)
        backend = self.backend
        if backend.state is not Lifecycle.ACTIVE:
            backend.configure()
            backend.activate()
        backend.reset(context)
        self.controller.set_params(theta)
        self.safety.events.clear()
        self.safety.counts.clear()
        self.safety.reset(backend.env.bias_forces())
        self.monitor.events.clear()
        self.monitor.reset()
        trace: list[float] = []
        controller = self.controller

        def record(tick: TickRecord) -> None:
            if tick.tick % trace_every == 0:
                trace.append(float(np.linalg.norm(controller.stiffness(tick.state), 2)))

        safety = self.safety
        loop = ControlLoop(backend, controller, safety, monitor=self.monitor)

        def command(tau_law, _tau_safe) -> None:
            backend.commanded = tau_law

        stats = loop.run(backend.env.spec.max_steps, on_tick=record, on_command=command,
                         until=lambda: backend.episode_done or safety.mode is not SafetyMode.NORMAL)
        if safety.mode is not SafetyMode.NORMAL:
            cause = next((e.values.get("cause") for e in safety.events if e.kind.startswith("mode_")), safety.fault)
            backend.env.abort(f"safety: {cause}")
        loop_dict = stats.to_dict()
        events = loop_dict.pop("events")
        return RolloutResult(info=backend.env.info().to_dict(), stiffness_trace=trace,
                             trace_period_s=trace_every * backend.env.dt, safety_events=events, loop=loop_dict)
