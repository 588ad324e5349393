"""Episodic MuJoCo insertion environments (thesis 4.1): reset with a friction context, step
with joint torques, reward and termination as the task file (``tasks``) and ``gateway.episode``
document them.

Physics and control run at 1 kHz: one ``step`` is one ``mj_step``. The observation is the
robot's joint positions and velocities (the peg's two slide joints, or the Panda's seven
joints); the scene's passive joints (the slot's spring wall) are not observed.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass

import mujoco
import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_backend.insertion2d import PEG_JOINTS, Insertion2DDesign, build_insertion2d_spec
from sim_backend.insertion_panda import PEG_GEOM, InsertionPandaDesign, build_insertion_panda_spec
from sim_backend.slot import CONTEXT_GEOMS
from tasks import TaskSpec


@dataclass(frozen=True)
class StepResult:
    """What one 1 ms step returns: the observation, the step's reward (the step that ends an episode
    also carries its end's charges: a damaged part's remaining steps, ``reward.miss``; so an
    episode's rewards sum to its return), and whether the episode ended by success or a damaged
    part (``terminated``; ``info().aborted`` tells them apart) or by the step limit (``truncated``)."""

    q: NDArray[np.float64]
    dq: NDArray[np.float64]
    reward: float
    terminated: bool
    truncated: bool


@dataclass(frozen=True)
class EpisodeInfo:
    """Summary of an episode so far: ``success``; ``aborted`` (why the episode was cut short,
    e.g. a safety trip, else None); ``insertion_time_s`` (None until seated);
    ``return_``; ``steps``; ``depth`` (m) of the peg below the slot's mouth; ``distance`` (m)
    from the seated pose; peak contact normal force on the peg (N) and peak commanded effort
    beyond bias forces (N or N m, ``peak_torque``)."""

    context: float
    success: bool
    aborted: str | None
    insertion_time_s: float | None
    return_: float
    steps: int
    depth: float
    distance: float
    peak_contact_force: float
    peak_torque: float

    def to_dict(self) -> dict:
        """JSON-ready, with ``return`` for ``return_``."""
        return {
            "context": self.context, "success": self.success, "aborted": self.aborted, "insertion_time_s": self.insertion_time_s,
            "return": self.return_, "steps": self.steps, "depth": self.depth, "distance": self.distance,
            "peak_contact_force": self.peak_contact_force, "peak_torque": self.peak_torque,
        }


ALL_CONTACTS, PEG_CONTACTS = "contacts", "peg_contacts"  # the contact sensors (``with_contact_sensors``)
PEG_CONTACT_SLOTS = 64  # the peg sensor's slots: more than the peg's contacts in these scenes (at most 10 seen)
PEG_CONTACT_SLOT_SIZE = 4  # per slot: the count of the peg's contacts, then the force in the contact frame
CONTACT_SENSORS_SIZE = 1 + PEG_CONTACT_SLOTS * PEG_CONTACT_SLOT_SIZE  # their block of sensordata


def with_contact_sensors(spec: mujoco.MjSpec) -> mujoco.MjSpec:
    """``spec`` with two contact sensors, one block of ``sensordata``: the count of all contacts
    (``ncon``), then per contact of the peg's geom (``PEG_CONTACT_SLOTS`` slots) the count of the
    peg's contacts and the force in the contact frame, whose first component is an elliptic cone's
    normal force. MuJoCo fills them in every step, so scenes stepped in a batch carry them too."""
    found = 1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)
    force = 1 << int(mujoco.mjtConDataField.mjCONDATA_FORCE)
    spec.add_sensor(name=ALL_CONTACTS, type=mujoco.mjtSensor.mjSENS_CONTACT, intprm=[found, 0, 1])
    spec.add_sensor(name=PEG_CONTACTS, type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_GEOM,
                    objname=PEG_GEOM, intprm=[found | force, 0, PEG_CONTACT_SLOTS])
    return spec


_BLOCK = nb.float64[::1]  # a contact-sensor block: compiled at import, not at a loop's first contact


@nb.njit(nb.float64(_BLOCK), cache=True, nogil=True)
def peg_normal_force(block: NDArray[np.float64]) -> float:
    """Sum of the normal forces of the peg's contacts, from the contact sensors' ``block`` of
    ``sensordata`` (compiled: in contact this runs every step)."""
    found = int(block[1])
    if found > PEG_CONTACT_SLOTS:
        raise ValueError("peg_contacts: the peg has more contacts than the sensor's slots (PEG_CONTACT_SLOTS)")
    total = 0.0
    for k in range(found):
        total += abs(block[2 + k * PEG_CONTACT_SLOT_SIZE])
    return total


@nb.njit(nb.types.Tuple((nb.boolean, nb.float64))(_BLOCK), cache=True, nogil=True)
def contacts_of(block: NDArray[np.float64]) -> tuple[bool, float]:
    """From the contact sensors' ``block``: whether anything touches (``ncon > 0``) and the peg's
    contact normal force."""
    if block[0] > 0:
        return True, peg_normal_force(block)
    return False, 0.0


def _as_slice(index: NDArray[np.intp]) -> slice | NDArray[np.intp]:
    """``index`` as the equivalent slice when its entries are consecutive, else itself."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


class InsertionEnv(ABC):
    """One insertion task in MuJoCo. ``reset(context)`` then ``step(tau)`` until an episode ends."""

    def __init__(self, spec: TaskSpec, model: mujoco.MjModel, robot_joints: tuple[str, ...],
                 goal: NDArray[np.float64], mouth_height: float) -> None:
        self.spec = spec
        self.model = model
        self.data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, self.data, 0)  # the scene is built with the robot at its start
        mujoco.mj_forward(model, self.data)
        self.robot_qpos = np.array([model.joint(j).qposadr[0] for j in robot_joints])
        self.robot_dof = np.array([model.joint(j).dofadr[0] for j in robot_joints])
        # robot_qpos and robot_dof as slices where the joints are contiguous (one copy per read, not two)
        self.qpos_index = _as_slice(self.robot_qpos)
        self.dof_index = _as_slice(self.robot_dof)
        self.n_joints = len(robot_joints)
        self.joint_names = robot_joints
        self.goal = goal
        self.mouth_height = mouth_height
        self.dt = float(model.opt.timestep)
        self._gravity_data = mujoco.MjData(model)  # gravity_forces' scratch: its velocities stay zero
        self._gravity_out = np.zeros(model.nv)
        self._friction_geoms = np.array([model.geom(g).id for g in CONTEXT_GEOMS])
        adr = int(model.sensor(ALL_CONTACTS).adr[0])
        self.contact_sensors = slice(adr, adr + CONTACT_SENSORS_SIZE)  # their block of sensordata
        self.context: float | None = None
        self._t0 = 0.0
        self._reset_episode()

    # -- scene-specific pieces ------------------------------------------------------------
    @abstractmethod
    def peg_point(self) -> NDArray[np.float64]:
        """The point whose distance to ``goal`` decides success (world frame)."""

    @abstractmethod
    def insertion_axis_position(self, data: mujoco.MjData | None = None) -> float:
        """The peg's lowest point along the insertion axis (world frame), in ``data`` (default the env's)."""

    def seating_error(self) -> tuple[float, float]:
        """``(axial, lateral)`` distance (m) of the peg from its seated pose along and across the
        insertion axis (the last coordinate of ``peg_point``)."""
        err = self.peg_point() - self.goal
        return abs(float(err[-1])), float(np.linalg.norm(err[:-1]))

    # -- episode --------------------------------------------------------------------------
    def _reset_episode(self) -> None:
        self.steps = 0
        self.return_ = 0.0
        self.success = False
        self.insertion_time: float | None = None
        self.aborted: str | None = None
        self.peak_contact_force = 0.0
        self.peak_torque = 0.0
        self._axial = float("nan")  # the last state's signed axial error and time (the task's damage_speed)
        self._axial_t = float("nan")

    def reset(self, context: float, seed: int | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Start an episode with friction coefficient ``context``; returns ``(q, dq)``.

        The start pose is the scene's ``start`` keyframe; ``seed`` is accepted for the
        gymnasium convention (the episode itself is deterministic).
        """
        del seed
        self.start_replica(self.model, self.data, context)
        self.context = self.spec.check_context(context)
        return self._episode_begun()

    def _set_friction(self, model: mujoco.MjModel, data: mujoco.MjData, context: float) -> None:
        model.geom_friction[self._friction_geoms, 0] = context
        mujoco.mj_forward(model, data)

    def begin(self, context: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Start an episode with friction coefficient ``context`` from wherever the robot is now
        (after homing: the scene is not put back); returns ``(q, dq)``."""
        self.context = self.spec.check_context(context)
        self._set_friction(self.model, self.data, self.context)
        return self._episode_begun()

    def _episode_begun(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The episode's bookkeeping from the scene as it is now; returns ``(q, dq)``."""
        self._reset_episode()
        self._t0 = self.time
        self.start_distance = self.distance()
        self._axial, self._axial_t = float(self.peg_point()[-1] - self.goal[-1]), self.time
        return self.q, self.dq

    def advance(self, tau: ArrayLike) -> None:
        """Step the physics one period under joint forces ``tau`` without measuring the episode
        (homing, holding, stopping, and the episodes the gateway measures itself above hal): only
        the peg's peak contact force, which only the simulator sees, is kept up to date."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.n_joints,) or not np.isfinite(tau).all():
            raise ValueError(f"tau: expected {self.n_joints} finite values, got {tau.tolist()}")
        self.data.ctrl[:] = tau
        mujoco.mj_step(self.model, self.data)
        if self.data.ncon:
            self.peak_contact_force = max(self.peak_contact_force, self.peg_contact_force())

    @property
    def q(self) -> NDArray[np.float64]:
        """Robot joint positions."""
        return self.data.qpos[self.qpos_index].copy()

    @property
    def dq(self) -> NDArray[np.float64]:
        """Robot joint velocities."""
        return self.data.qvel[self.dof_index].copy()

    @property
    def time(self) -> float:
        """Simulated time (s) since reset."""
        return float(self.data.time)

    @property
    def done(self) -> bool:
        """Whether the current episode has ended."""
        return self.success or self.aborted is not None or self.steps >= self.spec.max_steps

    def distance(self) -> float:
        """Distance (m) of the peg from its seated pose."""
        return float(np.linalg.norm(self.peg_point() - self.goal))

    def bias_forces(self) -> NDArray[np.float64]:
        """MuJoCo's bias forces on the robot joints (gravity and Coriolis)."""
        return self.data.qfrc_bias[self.dof_index].copy()

    def gravity_forces(self) -> NDArray[np.float64]:
        """``g(q)`` on the robot joints at the current positions (a new array): MuJoCo's recursive
        Newton-Euler without the inertial term (``mj_rne``, ``flg_acc=0``) on a scratch copy of the
        positions whose velocities stay zero, so no Coriolis term; the simulation is left alone."""
        m, scratch = self.model, self._gravity_data
        scratch.qpos[:] = self.data.qpos
        mujoco.mj_kinematics(m, scratch)
        mujoco.mj_comPos(m, scratch)
        mujoco.mj_comVel(m, scratch)
        mujoco.mj_rne(m, scratch, 0, self._gravity_out)
        return self._gravity_out[self.dof_index].copy()

    # -- replicas: more scenes of this model, stepped by their owner (batched episodes) ---------
    def replica(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """A copy of the scene's model (its friction is the replica's own) and a new data of it."""
        model = copy.copy(self.model)
        return model, mujoco.MjData(model)

    def start_replica(self, model: mujoco.MjModel, data: mujoco.MjData, context: float) -> None:
        """Put a scene (a replica, or the env's own in ``reset``) at the start keyframe with friction ``context``."""
        self.spec.check_context(context)
        mujoco.mj_resetDataKeyframe(model, data, 0)
        mujoco.mj_forward(model, data)
        self._set_friction(model, data, context)

    def depth_of(self, data: mujoco.MjData) -> float:
        """The peg's depth (m) below the slot's mouth in ``data`` (``info().depth`` of a replica)."""
        return max(0.0, self.mouth_height - self.insertion_axis_position(data))

    def peg_contact_force(self, data: mujoco.MjData | None = None) -> float:
        """Sum of the normal forces of the peg's contacts (in ``data``, default the env's)."""
        d = self.data if data is None else data
        return peg_normal_force(d.sensordata[self.contact_sensors]) if d.ncon else 0.0

    def step(self, tau: ArrayLike, commanded: ArrayLike | None = None) -> StepResult:
        """Apply joint forces/torques ``tau`` for one step (thesis 4.1 reward on the pre-step state,
        the one the controller saw; the seating check on the state after it).

        ``commanded`` is the controller's own action when a safety filter changed it into ``tau``;
        the reward's effort term charges what the controller asked for (the policy's action),
        so a controller gains nothing from commands the safety layer had to cut.
        """
        if self.context is None:
            raise RuntimeError("step: call reset(context) first")
        if self.done:
            raise RuntimeError(f"step: the episode has ended (success={self.success}, steps={self.steps}); call reset")
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.n_joints,):
            raise ValueError(f"tau: expected shape ({self.n_joints},), got {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"tau: expected finite values, got {tau.tolist()}")
        action = tau
        if commanded is not None:
            commanded = np.asarray(commanded, dtype=float)
            if commanded.shape == tau.shape and np.isfinite(commanded).all():
                action = commanded
        # mj_step1 brings the derived quantities (site positions, bias forces) to this state; after a
        # plain mj_step they would still be those of the state before it
        mujoco.mj_step1(self.model, self.data)
        effort = float(np.linalg.norm(action - self.bias_forces()))
        dist = self.distance()
        r = self.spec.reward
        reward = -(r.alpha * dist + (r.beta * effort if dist <= r.eps else 0.0))
        self.data.ctrl[:] = tau
        mujoco.mj_step2(self.model, self.data)
        mujoco.mj_kinematics(self.model, self.data)  # the new state's positions, for the seating check
        self.steps += 1
        self.return_ += reward
        self.peak_torque = max(self.peak_torque, effort)
        self.peak_contact_force = max(self.peak_contact_force, self.peg_contact_force())
        axial, lateral = self.seating_error()
        limit = self.spec.damage_speed
        if limit is not None:  # a fragile part: gateway.episode's rule, on the state after this step
            signed, t = float(self.peg_point()[-1] - self.goal[-1]), self.time
            if axial <= self.spec.success_tolerance and t > self._axial_t:
                speed = abs(signed - self._axial) / (t - self._axial_t)
                if speed > limit:
                    charge = self.spec.reward.alpha * self.start_distance * (self.spec.max_steps - self.steps)
                    self.return_ -= charge
                    self.aborted = self.spec.damage_reason(speed)
                    self.return_ -= self.spec.reward.miss
                    return StepResult(self.q, self.dq, reward - charge - self.spec.reward.miss, True, False)
            self._axial, self._axial_t = signed, t
        if axial <= self.spec.success_tolerance and lateral <= self.spec.success_tolerance:
            self.success = True
            self.insertion_time = self.time - self._t0
        truncated = not self.success and self.steps >= self.spec.max_steps
        if truncated:  # the cycle missed: gateway.episode's reward.miss, once
            self.return_ -= self.spec.reward.miss
            reward -= self.spec.reward.miss
        return StepResult(self.q, self.dq, reward, self.success, truncated)

    def abort(self, reason: str) -> None:
        """End the episode now (a safety trip, an operator stop). It is charged as a failure
        that never moved: the distance cost of the start pose for every remaining step, so a
        controller cannot save effort by tripping the safety layer near the hole. ``steps``
        stays the number of steps that ran."""
        if self.done:
            return
        remaining = self.spec.max_steps - self.steps
        self.return_ -= self.spec.reward.alpha * self.start_distance * remaining
        self.return_ -= self.spec.reward.miss  # not seated: gateway.episode's reward.miss, once
        self.aborted = reason

    def info(self) -> EpisodeInfo:
        """The episode's summary so far."""
        return EpisodeInfo(
            context=float(self.context) if self.context is not None else float("nan"),
            success=self.success, aborted=self.aborted, insertion_time_s=self.insertion_time, return_=self.return_, steps=self.steps,
            depth=max(0.0, self.mouth_height - self.insertion_axis_position()), distance=self.distance(),
            peak_contact_force=float(self.peak_contact_force), peak_torque=float(self.peak_torque),
        )


class Insertion2DEnv(InsertionEnv):
    """Insertion2D: the goal frame is the joint space; the peg's centre must reach ``q = 0``."""

    def __init__(self, task: TaskSpec, design: Insertion2DDesign) -> None:
        self.design = design
        slot = design.slot
        super().__init__(task, with_contact_sensors(build_insertion2d_spec(design)).compile(), PEG_JOINTS,
                         goal=np.zeros(2), mouth_height=slot.floor_y + slot.depth)

    def peg_point(self) -> NDArray[np.float64]:
        return self.data.qpos[self.robot_qpos]

    def insertion_axis_position(self, data: mujoco.MjData | None = None) -> float:
        return float((self.data if data is None else data).qpos[self.robot_qpos[1]] - self.design.slot.peg_half)


class InsertionPandaEnv(InsertionEnv):
    """InsertionPanda: the peg's tip (site ``tool``) must reach the slot's floor."""

    def __init__(self, task: TaskSpec, design: InsertionPandaDesign) -> None:
        self.design = design
        model = with_contact_sensors(build_insertion_panda_spec(design)).compile()
        self._tool_site = model.site("tool").id
        slot = design.slot
        super().__init__(task, model, design.joint_names, goal=np.asarray(design.goal_position),
                         mouth_height=design.slot_position[2] + slot.floor_y + slot.depth)

    def peg_point(self) -> NDArray[np.float64]:
        return self.data.site_xpos[self._tool_site]

    def insertion_axis_position(self, data: mujoco.MjData | None = None) -> float:
        return float((self.data if data is None else data).site_xpos[self._tool_site][2])
