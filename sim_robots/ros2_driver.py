"""``civic driver --sim``: a MuJoCo robot that looks, on Zenoh, like a ros2_control robot running
rmw_zenoh: it publishes ``sensor_msgs/msg/JointState`` on the robot file's ``joint_states`` topic
and applies the ``std_msgs/msg/Float64MultiArray`` effort commands it receives on ``commands``
(in ``command_joints`` order), on rmw_zenoh's key expressions and attachments (``hal.rmw_zenoh``).

Two clocks:

- lockstep (what the tests use): every command received steps the physics once and publishes the
  new state, so an episode through Zenoh is the episode on the MuJoCo backend, step for step;
- its own 1 kHz clock: each period applies the newest command and publishes; with the Panda's
  rule for a silent controller, commands missing for ``watchdog_ticks`` (20) periods stop the arm:
  damping (``-damping_mode_gain * dq``) for ``damping_ticks`` periods, then zero torque.

``compensate_gravity`` (``civic driver --sim --compensate-gravity``; default the robot file's
``backends.zenoh.robot_compensates_gravity``): the driver behaves like franka_ros2, whose libfranka
adds the arm's gravity torque to every effort command. Each applied torque is then the command plus
``g(q)`` of the driver's own MuJoCo model at the state being stepped from (MuJoCo's recursive
Newton-Euler with zero velocity and acceleration): ``tau_c = tau_d + g(q)``, the command clipped to
the torque limits before (the limits bound ``tau_d``, as the Panda's own checks do); the clocked
driver's damping and zero torque keep it too (the robot holds itself up while powered). The
published effort is the torque applied, gravity included (as franka_ros2's measured ``tau_J``).

Until the first command after start or a reset, the brakes hold: the physics does not advance
(states are still published, the same pose each time).

A separate, sim-only queryable ``civic/<robot>/sim`` (JSON, ``"schema": 1``) answers ``{"op":
"info"}``, ``{"op": "state"}`` (publish the current state now; a lockstep driver otherwise only
publishes after a step), ``{"op": "reset", "context": MU}`` (set the friction, put the scene at
the task's start) and ``{"op": "stall", "seconds": S}`` (the command thread takes no command for S
seconds, at most ``sim_backend.stall.MAX_STALL_S``: a simulator thread the OS has not scheduled, as on a loaded
machine; commands wait in the subscriber's queue); the replies carry the sequence number of the
state published. No ROS robot has it: on a real one the operator mounts a part.
"""

from __future__ import annotations

import json
import select
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh
from numpy.typing import NDArray

import sim_backend
from sim_backend.stall import Stall
from hal.rmw_zenoh import EFFORT_COMMAND, JOINT_STATE, Attachment, RosNode, poll
from hal.zenoh_backend import settings_for, sim_key
from hal.zenoh_session import free_endpoint, open_session
from tasks import TaskSpec, load_task

if TYPE_CHECKING:
    from robots import RobotConfig

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"  # where rmw_zenoh nodes expect their router
START_CONTEXT = 1.0


class SimDriver:
    """The driver of ``task``'s MuJoCo scene for ``robot`` (module docstring). ``run()`` serves until
    ``stop()``; ``problems`` keeps the last rejected inputs (bad commands, bad queries)."""

    def __init__(self, robot: "RobotConfig", task: str | TaskSpec, *, listen: Sequence[str] = (DEFAULT_LISTEN,),
                 config_file: str | Path | None = None, lockstep: bool = False,
                 compensate_gravity: bool | None = None, connect: Sequence[str] = ()) -> None:
        self.settings = settings_for(robot)
        self.compensate_gravity = (self.settings.robot_compensates_gravity if compensate_gravity is None
                                   else bool(compensate_gravity))
        self.robot_name = robot.name
        self.spec = load_task(task)
        self.task = self.spec.name
        self.lockstep = lockstep
        limits = robot.limits
        self.period = float(limits.period_s)
        self.watchdog_ticks = int(limits.watchdog_ticks)
        self.damping_ticks = int(limits.damping_ticks)
        self.damping_gain = np.asarray(limits.damping_mode_gain, float)
        self.torque_limit = np.asarray(limits.torque_limit, float)
        self.env = sim_backend.make(self.spec, robot)
        env = self.env
        names = self.settings.joint_names
        if sorted(names) != sorted(env.joint_names):
            raise ValueError(f"robot {robot.name}: joint_names {list(names)} are not the joints of task {self.task!r}'s "
                             f"model {list(env.joint_names)}")
        self._model_index = np.array([env.joint_names.index(j) for j in names])  # robot joint -> scene joint
        self._qpos = env.robot_qpos[self._model_index]
        self._dof = env.robot_dof[self._model_index]
        ros_names = self.settings.ros_joint_names
        self._from_command = np.array([ros_names.index(j) for j in self.settings.command_joints])
        env.reset(self.spec.context.nearest(START_CONTEXT))  # until the first reset asks for one
        self.session = open_session(config_file, list(listen), list(connect))  # connect: a router's clients
        s = self.settings
        self.node = RosNode(self.session, "civic_sim_driver", s.domain, s.namespace, s.distro)
        self._state_pub = self.node.publisher(s.joint_states, JOINT_STATE)
        self._commands = self.node.subscription(s.commands, EFFORT_COMMAND, capacity=1024 if lockstep else 1)
        self._queryable = self.session.declare_queryable(sim_key(robot.name))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._braked = True
        self._missing = 0
        self._tau = np.zeros(len(names))
        self._stall = Stall()
        self.problems: list[str] = []

    # -- physics and publication (under the lock) ------------------------------------------------
    def _publish(self) -> int:
        data = self.env.data
        payload = self.node.codec.encode_joint_state(
            int(round(data.time * 1e9)), self.settings.ros_joint_names, data.qpos[self._qpos], data.qvel[self._dof],
            data.qfrc_actuator[self._dof])
        return self._state_pub.put(payload)

    def gravity(self) -> NDArray[np.float64]:
        """``g(q)`` of the MuJoCo model at the current positions, on the robot's joints in their order
        (``InsertionEnv.gravity_forces``)."""
        return self.env.gravity_forces()[self._model_index]

    def _step(self, tau: NDArray[np.float64]) -> None:
        """Apply joint torques ``tau`` (the robot's joint order; plus ``gravity()`` when the driver
        compensates gravity) for one period, as the MuJoCo backend does, unless the brakes hold;
        publish. The physics runs on past the task's episode length (a robot does not stop at the
        end of an episode)."""
        if not self._braked:
            if self.compensate_gravity:
                tau = tau + self.gravity()
            scene_tau = np.empty_like(tau)
            scene_tau[self._model_index] = tau
            self.env.advance(scene_tau)
        self._publish()

    def _decode_command(self, sample: zenoh.Sample) -> NDArray[np.float64] | None:
        try:
            Attachment.decode(sample.attachment)
            tau = self.node.codec.decode_effort(sample.payload.to_bytes())
            if tau.shape != self._from_command.shape or not np.isfinite(tau).all():
                raise ValueError(f"{self.settings.commands}: expected {self._from_command.size} finite efforts in "
                                 f"{list(self.settings.command_joints)} order, got {str(tau.tolist())[:120]}")
        except ValueError as err:
            self._problem(str(err))
            return None
        return tau

    def _problem(self, message: str) -> None:
        self.problems = (self.problems + [message])[-20:]

    def _apply(self, tau_cmd: NDArray[np.float64]) -> NDArray[np.float64]:
        """Command order -> the robot's joint order, clipped to the robot's torque limits."""
        tau = np.zeros(len(self.settings.joint_names))
        tau[self._from_command] = tau_cmd
        return np.clip(tau, -self.torque_limit, self.torque_limit)

    # -- serving ---------------------------------------------------------------------------------
    def run(self) -> None:
        """Serve until ``stop()`` (the queryable on a thread of its own)."""
        queries = threading.Thread(target=self._serve_queries, name="sim-queries", daemon=True)
        queries.start()
        with self._lock:
            self._publish()
        try:
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_clocked()
        finally:
            self._stop.set()
            queries.join(timeout=1.0)

    def _run_lockstep(self) -> None:
        while not self._stop.is_set():
            sample = poll(self._commands, 0.1)
            tau = self._decode_command(sample) if sample is not None else None
            if tau is None:
                continue
            self._stall.serve()
            with self._lock:
                self._braked = False
                self._step(self._apply(tau))

    def _run_clocked(self) -> None:
        deadline = time.monotonic()
        while not self._stop.is_set():
            self._stall.serve()
            sample = self._commands.try_recv()
            tau = self._decode_command(sample) if sample is not None else None
            with self._lock:
                if tau is not None:
                    self._tau = self._apply(tau)
                    self._missing = 0
                    self._braked = False
                else:
                    self._missing += 1
                missing = self._missing - self.watchdog_ticks
                if missing < 0:
                    applied = self._tau
                elif missing < self.damping_ticks:
                    applied = -self.damping_gain * self.env.data.qvel[self._dof]
                else:
                    applied = np.zeros_like(self._tau)
                self._step(applied)
            deadline += self.period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                deadline = time.monotonic()  # overrun: skip the missed periods

    def _serve_queries(self) -> None:
        while not self._stop.is_set():
            query = poll(self._queryable, 0.1)
            if query is None:
                continue
            with query:
                try:
                    answer = self._answer(query)
                except Exception as err:  # the last guard: any payload gets a reply, the thread lives on
                    message = f"unexpected {type(err).__name__}: {str(err)[:200]}"
                    self._problem(message)
                    answer = {"schema": 1, "error": message}
                query.reply(sim_key(self.robot_name), json.dumps(answer))

    def _answer(self, query: zenoh.Query) -> dict:
        try:
            try:
                request = json.loads(query.payload.to_string()) if query.payload is not None else {}
            except RecursionError:
                raise ValueError("expected a JSON object with \"schema\": 1, got JSON nested too deep to parse") from None
            if not isinstance(request, dict) or request.get("schema") != 1:
                raise ValueError(f"expected a JSON object with \"schema\": 1, got {str(request)[:80]}")
            op = request.get("op")
            if op == "info":
                return {"schema": 1, "robot": self.robot_name, "task": self.task, "lockstep": self.lockstep,
                        "joint_names": list(self.settings.ros_joint_names),
                        "compensates_gravity": self.compensate_gravity}
            if op == "state":
                with self._lock:
                    return {"schema": 1, "seq": self._publish()}
            if op == "reset":
                context = self.spec.check_context(request.get("context"))
                with self._lock:
                    self.env.reset(context)
                    self._braked = True
                    self._missing = 0
                    self._tau = np.zeros_like(self._tau)
                    return {"schema": 1, "seq": self._publish(), "context": context}
            if op == "stall":
                return {"schema": 1, "stalled_s": self._stall.start(request.get("seconds"))}
            raise ValueError(f"op: expected 'info', 'state', 'reset' or 'stall', got {str(op)[:40]!r}")
        except (ValueError, TypeError) as err:
            self._problem(str(err))
            return {"schema": 1, "error": str(err)[:300]}

    def stop(self) -> None:
        """End ``run``."""
        self._stop.set()

    def close(self) -> None:
        """Leave the graph and close the session."""
        self._queryable.undeclare()
        self._commands.undeclare()
        self._state_pub.undeclare()
        self.node.close()
        self.session.close()


@contextmanager
def spawn_driver(robot: str, task: str | TaskSpec, *, lockstep: bool = True, endpoint: str | None = None,
                 startup_timeout: float = 60.0, compensate_gravity: bool | None = None,
                 ) -> Iterator[tuple[str, subprocess.Popen]]:
    """Run ``civic driver --sim`` for ``robot`` and ``task`` (a name, a file or a ``TaskSpec``) in a process of its own on ``endpoint``
    (default a free loopback port); yields ``(endpoint, process)`` once it listens, ends it after.
    ``compensate_gravity`` None: as the robot file says; True/False: ``--[no-]compensate-gravity``."""
    endpoint = endpoint or free_endpoint()
    task_file = str(load_task(task).path)  # a task variant's file reaches the driver too
    command = [sys.executable, "-m", "civic", "driver", "--sim", "--robot", robot, "--task", task_file, "--listen", endpoint]
    if compensate_gravity is not None:
        command.append("--compensate-gravity" if compensate_gravity else "--no-compensate-gravity")
    process = subprocess.Popen(command + (["--lockstep"] if lockstep else []), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([process.stdout], [], [], startup_timeout)
        line = process.stdout.readline() if ready else ""
        if not line.startswith("civic driver:"):
            process.kill()
            raise RuntimeError(f"civic driver did not start within {startup_timeout} s: {line}"
                               f"{process.communicate(timeout=10)[1][-600:]}")
        yield endpoint, process
    finally:
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


@contextmanager
def loopback(robot: "RobotConfig", task: str | TaskSpec) -> Iterator[dict[str, Any]]:
    """``civic driver --sim --lockstep`` for ``robot`` and ``task`` in a process of its own on a free
    loopback port (``hal.registry.loopback`` of kind ``zenoh``); yields the options that connect a
    Zenoh backend to it."""
    with spawn_driver(str(getattr(robot, "path", robot.name)), task, lockstep=True) as (endpoint, _):
        yield {"connect": [endpoint], "sim": True}
