"""The MuJoCo backend: a ``sim_backend`` insertion environment behind ``hal.Backend``.

Lockstep with the simulated clock: each ``write`` applies the torques and steps the physics
by one period, and the next ``read`` returns the new state with a new sequence number. The
episode is measured above hal (``gateway.episode``); with ``cross_check`` MuJoCo measures it
itself too (``env.info()``, the check that the two agree), for which a caller that filters
commands may set ``commanded`` (the controller's own action) before a write. Without it a write
is one ``mj_step`` and the peg's peak contact force. The measured torque is MuJoCo's actuator
force on the robot joints.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

import sim_backend
from hal.backend import Backend, BackendInfo, JointState
from robots import RobotConfig
from sim_backend import InsertionEnv


class MujocoBackend(Backend):
    """Drives ``env`` (from ``sim_backend.make``); ``reset(context)`` puts the scene back at the
    start with friction ``context`` (``hal.SimulatedScene``), ``set_context(context)`` sets the
    friction of an episode starting where the robot is. ``lockstep``: time advances only by writes."""

    lockstep = True

    def __init__(self, env: InsertionEnv, effort_limit: NDArray[np.float64] | None = None,
                 cross_check: bool = False) -> None:
        model = env.model
        joints = [model.joint(name) for name in env.joint_names]
        lower = np.array([j.range[0] if model.jnt_limited[j.id] else -np.inf for j in joints])
        upper = np.array([j.range[1] if model.jnt_limited[j.id] else np.inf for j in joints])
        super().__init__(BackendInfo(
            name=f"mujoco:{env.spec.name}", joint_names=tuple(env.joint_names), position_lower=lower,
            position_upper=upper, velocity_limit=np.full(env.n_joints, np.inf),
            effort_limit=np.full(env.n_joints, np.inf) if effort_limit is None else np.asarray(effort_limit, float),
            period=env.dt,
        ))
        self.env = env
        self.cross_check = cross_check
        self._seq = 0
        self.commanded: NDArray[np.float64] | None = None

    def reset(self, context: float) -> None:
        """Start an episode with friction ``context`` from the scene's start (allowed in any state but ``ERROR``)."""
        self.env.reset(context)
        self._seq += 1

    def set_context(self, context: float) -> None:
        """Start an episode with friction ``context`` from the current state (after homing)."""
        self.env.begin(context)

    def scene_info(self) -> dict:
        """What only the simulator measures of the running episode: the peg's depth below the
        slot's mouth (m) and its peak contact normal force (N)."""
        info = self.env.info()
        return {"depth": info.depth, "peak_contact_force": info.peak_contact_force}

    @property
    def episode_done(self) -> bool:
        """Whether the running episode has ended (success or step limit)."""
        return self.env.done

    def _read(self) -> JointState:
        env = self.env
        tau = env.data.qfrc_actuator[env.dof_index].copy()
        return JointState(t=env.time, q=env.q, dq=env.dq, tau_measured=tau, seq=self._seq, contact=env.data.ncon > 0)

    def _write(self, tau: NDArray[np.float64]) -> None:
        env = self.env
        if self.cross_check and env.context is not None and not env.done:
            env.step(tau, commanded=self.commanded)
        else:
            env.advance(tau)
        self.commanded = None
        self._seq += 1

    def _on_deactivate(self) -> None:
        self.env.data.ctrl[:] = 0.0


def from_robot(robot: RobotConfig, task: str, cross_check: bool = False, **options: Any) -> MujocoBackend:
    """A MuJoCo backend (``hal.registry`` kind ``mujoco``) on a new scene of ``task`` built from
    ``robot``'s file (model, start and goal pose, ``[backends.mujoco]``); ``cross_check``: MuJoCo
    measures the episode too; ``options`` override fields of the scene's design (``sim_backend.make``)."""
    env = sim_backend.make(task, robot, **options)
    if tuple(env.joint_names) != robot.joint_names:
        raise ValueError(f"{robot.path}: joint_names: expected the scene's joints {list(env.joint_names)}, "
                         f"got {list(robot.joint_names)}")
    return MujocoBackend(env, effort_limit=robot.limits.torque_limit, cross_check=cross_check)
