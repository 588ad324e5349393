"""Batched episodes on MuJoCo: the rollouts of a batch of one task stepped together, each the very
episode ``gateway.rollout.EpisodeRunner.run`` runs alone (same commands, success, steps, abort and
safety events; the return to rounding).

``BatchRunner(task).run([(theta, context), ...])`` gives each episode a replica of the task's scene
(its own model copy, whose friction is its context, and data) and, for a URDF robot, a replica of
the Pinocchio model. Per tick: the model terms of every running episode's state (Pinocchio, one
call per episode), one compiled call for all of them (``gateway.batch_kernel``: measurement, law,
safety filter, monitor, reward), the rare safety events turned into ``SafetyEvent`` s as the filter
would, then one compiled call stepping the episodes still running (``sim_backend.batch_step.advance``:
``mj_step`` each, states and contacts read back, the contacts from the scene's contact sensors).
A joint robot needs no model terms, so its ticks and steps run in one compiled call
(``batch_kernel.joint_run``) until an episode has an event to record or ends. Episodes that end
leave the batch. Parameter sets are
validated before (``safety.validate_params``); those of one component count are stepped together.
Simulation only: a robot's episodes run one at a time through its backend (``RobotGateway``).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from gateway import batch_kernel as bk
from gateway.rollout import EpisodeRunner, RolloutResult
from rt_controller.controllers import CartesianImogicController
from rt_controller.params import ImogicParams
from safety import SafetyEvent, SafetyMode
from safety import filter_kernel as fk
from sim_backend.batch_step import C, Scenes, advance
from tasks import TaskSpec

MONITOR_EVERY = 10  # the loop's stability-monitor period (rt_controller.loop.ControlLoop's default)


@dataclass
class _Trips:
    """The filter's event bookkeeping of one episode (``SafetyFilter._trip``, ``_enter``)."""

    events: list[SafetyEvent] = field(default_factory=list)
    monitor: list[SafetyEvent] = field(default_factory=list)
    active: set[str] = field(default_factory=set)
    counts: Counter = field(default_factory=Counter)
    mode: SafetyMode = SafetyMode.NORMAL
    fault: str | None = None
    aborted: str | None = None

    def trip(self, t: float, tick: int, kind: str, **values) -> None:
        self.counts[kind] += 1
        if kind not in self.active:
            self.active.add(kind)
            self.events.append(SafetyEvent(t, tick, kind, values))

    def enter(self, t: float, tick: int, kind: str, fault: bool, **values) -> None:
        self.trip(t, tick, kind, **values)
        if fault and self.fault is None:
            self.fault = kind
        if self.mode is SafetyMode.NORMAL:
            self.mode = SafetyMode.DAMPING
            self.events.append(SafetyEvent(t, tick, "mode_damping", {"cause": kind}))


class BatchRunner:
    """Runs batches of episodes of ``task`` on replicas of its MuJoCo scene (module docstring)."""

    def __init__(self, task: str | TaskSpec) -> None:
        self.single = EpisodeRunner(task)  # the scene, the robot, the limits and the controller's set-up
        self.spec, self.robot, self.limits = self.single.spec, self.single.robot, self.single.limits
        self.env = self.single.backend.env
        self.cartesian = isinstance(self.single.controller, CartesianImogicController)
        self.dim = self.single.dim
        lim = self.limits
        self._soft_lower = lim.position_lower + lim.position_soft_zone
        self._soft_upper = lim.position_upper - lim.position_soft_zone
        self._scenes: list[tuple[mujoco.MjModel, mujoco.MjData]] = []
        self._models: list = []  # Pinocchio replicas, URDF robots only
        self._stepped: Scenes | None = None

    def _replicas(self, n: int) -> Scenes:
        """At least ``n`` replicas, and their addresses for ``advance``."""
        while len(self._scenes) < n:
            self._scenes.append(self.env.replica())
            if self.cartesian:
                self._models.append(self.single.model.replica())
        if self._stepped is None or len(self._stepped.scenes) < len(self._scenes):
            self._stepped = Scenes(list(self._scenes), self.env.contact_sensors.start)
        return self._stepped

    def run(self, items: Sequence[tuple[ImogicParams, float]], trace_every: int = 10) -> list[RolloutResult]:
        """Run every ``(theta, context)`` of ``items`` (validated parameter sets) as an episode, those
        of one component count together; results in ``items``' order."""
        for theta, _ in items:
            if theta.dim != self.dim:
                raise ValueError(f"theta: expected state dimension {self.dim}, got {theta.dim}")
        groups: dict[tuple[int, ...], list[int]] = {}
        for i, (theta, _) in enumerate(items):
            groups.setdefault(theta.S.shape, []).append(i)
        results: list[RolloutResult | None] = [None] * len(items)
        for members in groups.values():
            for i, result in zip(members, self._run_group([items[i] for i in members], trace_every)):
                results[i] = result
        return results

    def _run_group(self, items: Sequence[tuple[ImogicParams, float]], trace_every: int) -> list[RolloutResult]:
        """``run`` for parameter sets of one shape."""
        n_ep = len(items)
        thetas = [theta for theta, _ in items]
        contexts = [self.spec.check_context(mu) for _, mu in items]
        stepped = self._replicas(n_ep)
        env, spec, lim, robot = self.env, self.spec, self.limits, self.robot
        n = self.robot.n_joints
        S = np.stack([t.S for t in thetas])
        D = np.stack([t.D for t in thetas])
        Sxa = np.stack([t.Sx_attractor for t in thetas])
        l = np.stack([t.l for t in thetas]) if thetas[0].l.size else np.zeros((n_ep, 0))
        w = np.empty(S.shape[1])
        poses = robot.task(spec.poses)
        goal = np.asarray(poses.goal_position, dtype=float)
        to_goal = np.eye(goal.shape[0]) if poses.goal_rotation is None else np.ascontiguousarray(poses.goal_rotation.T)
        q, dq = np.empty((n_ep, n)), np.empty((n_ep, n))
        t, contact = np.empty(n_ep), np.zeros(n_ep, dtype=np.bool_)
        I = np.zeros((n_ep, bk.N_INT), dtype=np.int64)
        I[:, bk.FAULT] = I[:, bk.CAUSE] = -1
        F = np.zeros((n_ep, bk.N_FLOAT))
        last, tau_law = np.zeros((n_ep, n)), np.zeros((n_ep, n))
        target, clipped, out = np.zeros((n_ep, n)), np.zeros((n_ep, n)), np.zeros((n_ep, n))
        trace = np.zeros((n_ep, spec.max_steps // trace_every + 2))
        peak_contact = np.zeros(n_ep)
        trips = [_Trips() for _ in range(n_ep)]
        scenes = self._scenes[:n_ep]
        qidx, didx = env.qpos_index, env.dof_index
        for i, ((model, data), mu) in enumerate(zip(scenes, contexts)):
            env.start_replica(model, data, mu)
            q[i], dq[i], t[i], contact[i] = data.qpos[qidx], data.qvel[didx], data.time, data.ncon > 0
            hold = self._models[i].gravity(q[i]) if self.cartesian else np.zeros(n)
            last[i] = np.clip(hold, -lim.torque_limit, lim.torque_limit)
            F[i, bk.T0] = t[i]
            F[i, bk.START_DIST] = F[i, bk.DIST] = self._distance(i, q[i], goal)
        terms = self._cartesian_terms(n_ep) if self.cartesian else None
        common = (*self._limit_arrays(excluding_workspace=not self.cartesian), trace_every, *self._reward(), I, F, last,
                  tau_law, target, clipped, out, trace, w)
        law = self.single.controller.law
        damage_speed = math.inf if spec.damage_speed is None else float(spec.damage_speed)
        state = np.zeros((n_ep, stepped.state_size))
        sensor_rows = np.zeros((n_ep, env.contact_sensors.stop - env.contact_sensors.start))
        step = (stepped.models, stepped.datas, stepped.sensors, out, state, sensor_rows, stepped.qpos_at,  # advance's
                stepped.qvel_at, env.robot_qpos, env.robot_dof, q, dq, t, contact, peak_contact)  # after running
        joint = (q, dq, t, contact, S, D, Sxa, l, goal, to_goal, float(robot.model.tool.mass), spec.success_tolerance,
                 spec.max_steps, damage_speed, *common)
        running = np.arange(n_ep)
        while running.size:
            if self.cartesian:
                self._update_terms(running, q, dq, terms)
                bk.cartesian_tick(running, q, dq, t, contact, S, D, Sxa, l, *terms, law.goal.position, law.goal.rotation,
                                  law._gains, law._joint_damping, to_goal, spec.success_tolerance, spec.max_steps,
                                  damage_speed, *common)
                noted, ended, running = bk.triage(running, I)
            else:
                noted, ended, running = bk.joint_run(running, I, joint, C, step)
            for i in noted:
                self._events(int(i), trips[i], I, F, q, dq, t, tau_law, target, clipped, terms)
            for i in ended:
                if I[i, bk.END] == bk.END_SAFETY:
                    self._abort(int(i), trips[i], I, F, q[i], goal)
                elif I[i, bk.END] == bk.END_DAMAGED:
                    self._damaged(int(i), trips[i], I, F)
            if running.size:
                advance(C, running, *step)
        return [self._result(i, trips[i], I, F, contexts[i], trace, trace_every, peak_contact[i], scenes[i][1])
                for i in range(n_ep)]

    # -- per-episode pieces ------------------------------------------------------------------
    def _distance(self, i: int, q: NDArray[np.float64], goal: NDArray[np.float64]) -> float:
        """``Episode.distance_at``: the tool point at ``q`` from the seated pose."""
        p = self._models[i].tool_pose(q).translation if self.cartesian else q
        d = p - goal
        return float(np.sqrt(float(d @ d)))

    def _limit_arrays(self, excluding_workspace: bool = False) -> tuple:
        lim = self.limits
        box = () if excluding_workspace else (
            np.concatenate((lim.workspace_lower, lim.workspace_upper)) if lim.workspace_lower is not None else np.empty(0),)
        return (self._soft_lower, self._soft_upper, lim.velocity_limit, *box, lim.damping_mode_gain, lim.torque_limit,
                float(lim.max_torque_step), int(lim.damping_ticks), float(lim.lyapunov_tolerance), MONITOR_EVERY)

    def _reward(self) -> tuple[float, float, float]:
        r = self.spec.reward
        return float(r.alpha), float(r.beta), float(r.eps)

    def _cartesian_terms(self, n_ep: int) -> tuple[NDArray, ...]:
        nv = self.robot.n_joints
        return (np.zeros((n_ep, 3)), np.zeros((n_ep, 3, 3)), np.zeros((n_ep, 6, nv)), np.zeros((n_ep, nv)),
                np.zeros((n_ep, nv)), np.zeros((n_ep, nv, nv)))

    def _update_terms(self, running: NDArray, q: NDArray, dq: NDArray, terms: tuple[NDArray, ...]) -> None:
        """Pinocchio's terms at each running episode's state (``PandaModel.update``), copied in."""
        position, rotation, J, nle, g, mass_upper = terms
        for i in running:
            kin = self._models[i].update(q[i], dq[i])
            position[i], rotation[i], J[i] = kin.position, kin.rotation, kin.jacobian
            nle[i], g[i], mass_upper[i] = kin.nle, kin.gravity, kin.mass_upper

    def _events(self, i: int, trips: _Trips, I, F, q, dq, t, tau_law, target, clipped, terms) -> None:
        """The tick's ``SafetyEvent`` s of episode ``i``, in the filter's order and with its values (a
        torque-limit or torque-rate trip flagged as it begins; the kernel counts its ticks)."""
        flags, ti, tick = int(I[i, bk.FLAGS]), float(t[i]), int(I[i, bk.FTICK])
        if flags & bk.EV_NONFINITE_STATE:
            trips.enter(ti, tick, "nonfinite_state", True, q=q[i].tolist(), dq=dq[i].tolist())
        lim = self.limits
        if flags & bk.EV_POSITION:
            outside = (q[i] < self._soft_lower) | (q[i] > self._soft_upper)
            trips.enter(ti, tick, "position_limit", False, joints=np.flatnonzero(outside).tolist(), q=q[i][outside].tolist())
        if flags & bk.EV_VELOCITY:
            fast = np.abs(dq[i]) > lim.velocity_limit
            trips.enter(ti, tick, "velocity_limit", False, joints=np.flatnonzero(fast).tolist(), dq=dq[i][fast].tolist())
        if flags & bk.EV_TOOL_FAILED:
            trips.enter(ti, tick, "tool_position_failed", True,
                        problem=f"non-finite position {terms[0][i].tolist()!r:.60}")
        if flags & bk.EV_WORKSPACE:
            trips.enter(ti, tick, "workspace", False, position=terms[0][i].tolist())
        if flags & bk.EV_NONFINITE_COMMAND:
            trips.enter(ti, tick, "nonfinite_command", True, tau=tau_law[i].tolist())
        if flags & bk.EV_ZERO_TORQUE:
            trips.mode = SafetyMode.ZERO_TORQUE
            trips.events.append(SafetyEvent(ti, tick, "mode_zero_torque", {"cause": trips.fault}))
        if flags & bk.EV_TORQUE_LIMIT:
            over = np.flatnonzero(clipped[i] != target[i])
            trips.events.append(SafetyEvent(ti, tick, "torque_limit", {"joints": over.tolist(),
                                                                       "tau": target[i][over].tolist()}))
        if flags & bk.EV_TORQUE_RATE:
            trips.events.append(SafetyEvent(ti, tick, "torque_rate", {"max_delta": float(F[i, bk.LARGEST])}))
        if flags & bk.EV_LYAPUNOV:
            trips.monitor.append(SafetyEvent(ti, int(I[i, bk.STEPS]) - 1, "lyapunov_increase",
                                             {"V_previous": float(F[i, bk.V_BEFORE]), "V": float(F[i, bk.V_PREV])}))

    def _abort(self, i: int, trips: _Trips, I, F, q: NDArray[np.float64], goal: NDArray[np.float64]) -> None:
        """``Episode.abort`` after a safety trip: charged as a failure that never moved."""
        if I[i, bk.SUCCESS] or I[i, bk.STEPS] >= self.spec.max_steps:
            return
        cause = next((e.values.get("cause") for e in trips.events if e.kind.startswith("mode_")), trips.fault)
        F[i, bk.DIST] = self._distance(i, q, goal)
        self._charge_remaining(i, I, F)
        trips.aborted = f"safety: {cause}"

    def _damaged(self, i: int, trips: _Trips, I, F) -> None:
        """``Episode._damage``: the part reached its seat too fast, charged as an abort."""
        self._charge_remaining(i, I, F)
        trips.aborted = self.spec.damage_reason(float(F[i, bk.SPEED]))

    def _charge_remaining(self, i: int, I, F) -> None:
        """``Episode._end_unseated``'s charge: the start's distance cost for every remaining step."""
        F[i, bk.RETURN] -= self.spec.reward.alpha * F[i, bk.START_DIST] * (self.spec.max_steps - I[i, bk.STEPS])

    @staticmethod
    def _counts(i: int, trips: _Trips, I) -> dict[str, int]:
        """``SafetyFilter.counts``: the trips' ticks by kind, the torque trips' from the kernel."""
        torque = {"torque_limit": int(I[i, bk.TL_COUNT]), "torque_rate": int(I[i, bk.TR_COUNT])}
        return dict(trips.counts) | {kind: n for kind, n in torque.items() if n}

    def _result(self, i: int, trips: _Trips, I, F, context: float, trace: NDArray, trace_every: int,
                peak_contact: float, data: mujoco.MjData) -> RolloutResult:
        success = bool(I[i, bk.SUCCESS])
        if not success:  # Episode._miss: an episode that ended unseated, charged reward.miss once, after the rest
            F[i, bk.RETURN] -= self.spec.reward.miss
        info = {"context": float(context), "success": success, "aborted": trips.aborted,
                "insertion_time_s": float(F[i, bk.INSERTION]) if success else None, "return": float(F[i, bk.RETURN]),
                "steps": int(I[i, bk.STEPS]), "distance": float(F[i, bk.DIST]), "peak_torque": float(F[i, bk.PEAK]),
                "depth": self.env.depth_of(data), "peak_contact_force": float(peak_contact)}
        events = sorted(trips.events + trips.monitor, key=lambda e: e.tick)
        return RolloutResult(info=info, stiffness_trace=trace[i, :I[i, bk.NTRACE]].tolist(),
                             trace_period_s=trace_every * self.limits.period_s,
                             safety_events=[e.to_dict() for e in events],
                             loop={"ticks": int(I[i, bk.STEPS]), "batched": True,
                                   "safety_counts": self._counts(i, trips, I)})
