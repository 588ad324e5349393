"""One episode, measured above ``hal`` from the ``JointState`` through the robot model, so the
same episode runs on any backend (MuJoCo, a Zenoh driver, CAN motors).

Per tick, from the state a backend returns and the command the controller asked for (thesis 4.1):

    r_t = -(alpha * dist + beta * ||a_t - b(q, dq)|| * [dist <= eps])

``dist`` is the distance of the tool point (the Panda: its peg's tip by Pinocchio forward
kinematics; a 'point' robot: its joint positions) from the seated pose of the robot file;
``a_t`` the controller's command before the safety filter (the policy's action, so commands
the filter had to cut are charged) and ``b`` the bias torques ``C(q, dq) dq + g(q)`` from
Pinocchio's RNEA (zero for the planar peg, whose plane is level), so the effort term counts
what a controller adds to holding the arm up.

The effort is a physical quantity, the same number whichever side compensates gravity:
``||(a_t + g_r) - (C(q, dq) dq + g(q))||``, the joint torque the command produces (the command
plus ``g_r``, the gravity torque the robot adds to every command itself: ``g(q)`` where the
backend's ``compensates_gravity`` is true, a Panda under franka_ros2, else zero) beyond the bias.
The measure therefore charges ``||a_t - b_c||`` with ``b_c`` the bias the command carries
(``ToolMeasure.bias``): ``C dq + g`` on MuJoCo and CAN, ``C dq`` where the robot adds ``g``. The peg is seated when it is within the task's
``success_tolerance`` of the seated pose both along the insertion axis (the goal frame's z; the
last coordinate of a point robot) and across it; the episode ends then, at the step limit, or
by ``abort`` (a safety trip, a stop), which charges the start's distance for every remaining
step, so a controller cannot save effort by tripping the safety layer. The constants are
the task file's (``tasks``); MuJoCo measures the same episode itself, and a test shows they agree.

A fragile part (the task's ``damage_speed``, m/s): a state within ``success_tolerance`` of the
seat's depth along the insertion axis, reached moving faster than ``damage_speed`` along that axis
(the axial coordinate's change since the previous state over the time between them, a finite
difference of the measured positions, so on any backend; a state whose time has not advanced is
not checked), has damaged the part. That state ends
the episode, before the seating check: a part that arrives too fast is broken, not seated. It is
charged as an abort (``aborted`` = ``TaskSpec.damage_reason``: the start's distance for every remaining
step, so breaking a part costs what a failure that never moved costs) and is no success.

A missed cycle (the task's ``reward.miss``, in the return's units; 0 for a task without it): an
episode that ends without the part seated (at the step limit, a damaged part, an abort, a refusal)
is charged ``miss`` once, when it ends, after every other charge: a part not seated in its cycle is
rejected and stops the line, whatever the controller did before. Every per-step reward is <= 0,
so an episode that does not seat returns at most ``-miss``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from hal.backend import JointState
from robots import RobotConfig
from rt_controller.panda_model import PandaModel
from tasks import TaskSpec


class ToolMeasure(Protocol):
    """What an episode needs of the robot model at a joint state."""

    def tool_point(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """The tool point whose distance from the goal decides the episode (goal's frame of reference)."""

    def bias(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """The bias torque a command carries at ``(q, dq)``: ``C(q, dq) dq + g(q)``, without ``g(q)``
        where the robot adds it itself (module docstring)."""

    def hold(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """The command that holds the arm still at ``q``: ``g(q)``, zero where the robot adds it
        itself (the safety filter's last command at the start of a run)."""


class PinocchioMeasure:
    """A URDF robot's tool point and bias torques from Pinocchio. Sharing the controller's model,
    a state the controller has already computed (the very arrays of its ``JointState``) costs
    nothing more: its forward kinematics and ``nle`` are reused (``PandaModel.current``); any
    other state is computed on the model's scratch data, leaving the controller's terms alone.
    ``robot_compensates_gravity``: the backend's ``compensates_gravity``."""

    def __init__(self, model: PandaModel, robot_compensates_gravity: bool = False) -> None:
        self.model = model
        self.robot_compensates_gravity = bool(robot_compensates_gravity)
        self._zero = np.zeros(model.nq)

    def tool_point(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.model.tool_position(q)

    def bias(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.model.bias(q, dq, gravity=not self.robot_compensates_gravity)

    def hold(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._zero.copy() if self.robot_compensates_gravity else self.model.gravity(q)


class PointMeasure:
    """A 'point' robot (the planar peg): the joints are the tool point; no gravity in its plane."""

    def __init__(self, n_joints: int) -> None:
        self._zero = np.zeros(n_joints)

    def tool_point(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.array(q, dtype=float)

    def bias(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._zero

    def hold(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._zero.copy()


def measure_for(robot: RobotConfig, model: PandaModel | None = None,
                robot_compensates_gravity: bool = False) -> ToolMeasure:
    """The episode's measure of ``robot`` (``model``: a Pinocchio model of it to share;
    ``robot_compensates_gravity``: the backend's ``compensates_gravity``)."""
    if robot.model.kind == "urdf":
        return PinocchioMeasure(model or PandaModel(robot.model), robot_compensates_gravity)
    return PointMeasure(robot.n_joints)


@dataclass(frozen=True)
class EpisodeSummary:
    """An episode so far: ``success``; ``aborted`` (why it was cut short, else None);
    ``insertion_time_s`` (None until seated); ``return_``; ``steps`` (control steps run); ``distance`` (m) of the last
    state from the seated pose; ``peak_torque``, the largest commanded effort beyond the bias."""

    context: float
    success: bool
    aborted: str | None
    insertion_time_s: float | None
    return_: float
    steps: int
    distance: float
    peak_torque: float

    def to_dict(self) -> dict:
        """JSON-ready, with ``return`` for ``return_``."""
        return {"context": self.context, "success": self.success, "aborted": self.aborted,
                "insertion_time_s": self.insertion_time_s, "return": self.return_, "steps": self.steps,
                "distance": self.distance, "peak_torque": self.peak_torque}


class Episode:
    """The bookkeeping of one episode of ``spec`` on ``robot``: ``start(context, state)``, then per
    tick ``observe(state)`` (True: the episode has ended, command nothing more) and, for a state
    that did not end it, ``charge(state, commanded, sent)``; ``abort(reason)``; ``summary()``."""

    def __init__(self, spec: TaskSpec, robot: RobotConfig, measure: ToolMeasure) -> None:
        self.spec = spec
        poses = robot.task(spec.poses)
        self.goal = poses.goal_position
        self._to_goal = np.eye(self.goal.shape[0]) if poses.goal_rotation is None else poses.goal_rotation.T
        self.measure = measure
        self.start_q = poses.start_q
        self._reward = spec.reward
        self._damage_speed = spec.damage_speed
        self.context = float("nan")
        self._reset()

    def _reset(self) -> None:
        self.steps = 0
        self.return_ = 0.0
        self.success = False
        self.aborted: str | None = None
        self.insertion_time: float | None = None
        self.peak_torque = 0.0
        self.distance = float("nan")
        self.damaged = False
        self._t0 = 0.0
        self._ended = False
        self._missed = False  # reward.miss charged (once, when the episode ended unseated)
        self._axial = math.nan  # the previous observed state's axial error and time (damage_speed)
        self._t = math.nan

    def distance_at(self, q: NDArray[np.float64]) -> float:
        """Distance (m) of the tool point at ``q`` from the seated pose."""
        d = self.measure.tool_point(q) - self.goal
        return math.sqrt(float(d @ d))

    def start(self, context: float, state: JointState | None = None) -> None:
        """Begin with friction ``context`` from ``state`` (None: from the task's start pose,
        for an episode refused before it moved)."""
        self._reset()
        self.context = float(context)
        q = self.start_q if state is None else state.q
        self._t0 = 0.0 if state is None else float(state.t)
        self.start_distance = self.distance_at(q)
        self.distance = self.start_distance

    @property
    def done(self) -> bool:
        """Whether the episode has ended (seated, step limit or aborted)."""
        return self._ended or self.success or self.steps >= self.spec.max_steps

    def observe(self, state: JointState) -> bool:
        """Take the state read this tick (after the last command: also the final state at the
        step limit): seated ends the episode; True when it has ended."""
        if self.success or self._ended:
            return True
        err = self._to_goal @ (self.measure.tool_point(state.q) - self.goal)
        tol = self.spec.success_tolerance
        axial = float(err[-1])
        distance2 = float(err @ err)
        self.distance = math.sqrt(distance2)
        limit = self._damage_speed
        if limit is not None:
            t = float(state.t)
            if self.steps > 0 and abs(axial) <= tol and t > self._t:
                speed = abs(axial - self._axial) / (t - self._t)
                if speed > limit:
                    self._damage(speed)
                    return True
            self._axial, self._t = axial, t
        # one pass: the distance (the next reward's) and the seating check from the same error
        if self.steps > 0 and abs(axial) <= tol and math.sqrt(max(distance2 - axial * axial, 0.0)) <= tol:
            self.success = True
            self.insertion_time = float(state.t) - self._t0
        if self.done:
            self._miss()
            return True
        return False

    def _miss(self) -> None:
        """An episode that has ended unseated: charged ``reward.miss`` once (module docstring)."""
        if not self.success and not self._missed:
            self._missed = True
            self.return_ -= self._reward.miss

    def _damage(self, speed: float) -> None:
        """The part is broken (module docstring): the episode ends here, charged as an abort."""
        self.damaged = True
        self._end_unseated(self.spec.damage_reason(speed))

    def _end_unseated(self, reason: str) -> None:
        """End the episode for ``reason``, charged as a failure that never moved: the start's distance
        cost for every remaining step, then ``reward.miss``."""
        remaining = self.spec.max_steps - self.steps
        self.return_ -= self._reward.alpha * self.start_distance * remaining
        self.aborted = reason
        self._ended = True
        self._miss()

    def charge(self, state: JointState, commanded: NDArray[np.float64], sent: NDArray[np.float64]) -> float:
        """The reward of this tick's command at ``state`` (the state ``observe`` saw): thesis 4.1 on
        ``commanded`` (``sent``, the filtered torque, where the controller produced no finite command);
        its effort is the joint torque beyond the bias, whichever side compensates gravity (module docstring)."""
        action = commanded if np.isfinite(commanded).all() else sent
        d = action - self.measure.bias(state.q, state.dq)
        effort = math.sqrt(float(d @ d))
        r = self._reward
        dist = self.distance
        reward = -(r.alpha * dist + (r.beta * effort if dist <= r.eps else 0.0))
        self.steps += 1
        self.return_ += reward
        self.peak_torque = max(self.peak_torque, effort)
        return reward

    def abort(self, reason: str, state: JointState | None = None) -> None:
        """End the episode now, charged as a failure that never moved: the start's distance cost
        for every remaining step, then ``reward.miss`` (``steps`` stays the control steps that ran: 0 for an episode
        refused before it moved). ``state``: the last state, for the reported distance."""
        if self.done:
            self._miss()  # at the step limit, the final state not observed (the loop stopped first)
            return
        if state is not None:
            self.distance = self.distance_at(state.q)
        self._end_unseated(reason)

    def summary(self) -> EpisodeSummary:
        """The episode's figures so far."""
        return EpisodeSummary(context=self.context, success=self.success, aborted=self.aborted,
                              insertion_time_s=self.insertion_time, return_=self.return_, steps=self.steps,
                              distance=self.distance, peak_torque=float(self.peak_torque))
