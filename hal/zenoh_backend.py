"""The Zenoh backend: civic as a ROS 2 node on rmw_zenoh, driving any ros2_control robot that runs it.

It subscribes to the robot's ``sensor_msgs/msg/JointState`` and publishes ``std_msgs/msg/Float64MultiArray``
effort commands to a forward effort controller's ``commands`` topic, on rmw_zenoh's key expressions
with its attachment (``hal.rmw_zenoh``). Topics, domain and joints come from the robot file's
``[backends.zenoh]`` table (``hal.zenoh_settings``). Joints are matched by name (``ros_joint_names``),
in both directions: the state's ``name`` field orders the incoming arrays, ``command_joints`` the
outgoing one; joints the robot file does not drive (a gripper's) are ignored.

The robot's publisher is the one whose sample first passes every check after configure (an
rmw_zenoh attachment, CDR of a JointState naming every joint, finite positions and velocities):
its GID is then the only one taken; a malformed publisher never takes the lock, and samples of
any other GID are counted (``foreign``) and ignored. A recover (activate after a stop or an
error) re-locks on that same GID while the publishers rmw_zenoh's graph showed alive at the lock
are all still alive (the robot did not restart), so a second publisher started meanwhile, however
plausible its pose, cannot take the robot's place; only when one of them has gone (a restarted
driver has a new GID) is the first valid sample's GID taken again.

Freshness feeds the watchdog (``safety``): a read returns a new ``JointState.seq`` (the attachment's
sequence number) only for a sample from the robot's publisher whose sequence number and source
timestamp both move forward. A missing sample
(none within ``state_timeout_s``), a repeated or an out-of-order one leaves the previous state,
seq unchanged, so the filter counts it stale; malformed ones are counted and skipped, the loop keeps
running. ``statistics()`` reports the counts and the latency from a fresh state's arrival to the
command published after it.

``wait_for_state`` (default): a read after a write waits for a state newer than the last (the
robot paces the loop: a lockstep sim driver answers each command with one, a ros2_control robot's
broadcaster streams at 1 kHz); a second read without a write between takes what is there. False:
a read returns the newest state at once (a real-time clock paces the loop).

Pointed at ``civic driver --sim`` (found by its sim-only queryable ``civic/<robot>/sim``), the
backend is a ``SimulatedScene``: ``reset(context)`` asks the driver to set the friction and put the
scene at the task's start. A real robot has no such verb (the operator mounts a part).

``compensates_gravity`` is the robot file's ``backends.zenoh.robot_compensates_gravity`` (true for
a Panda under franka_ros2, whose libfranka adds g(q) to every effort command).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from hal.backend import Backend, BackendInfo, JointState
from hal.rmw_zenoh import EFFORT_COMMAND, JOINT_STATE, Attachment, RosNode, poll
from hal.zenoh_session import open_session, session_config
from hal.zenoh_settings import ZenohSettings

if TYPE_CHECKING:
    from robots import RobotConfig

LATENCY_WINDOW = 1 << 16  # latency samples kept (the newest)
LOCKSTEP_TIMEOUT_S = 1.0  # a lockstep sim driver's answer to a command, at the most
SAMPLES_KEPT = 16  # joint states waiting between reads (the newest kept), each checked for freshness


def sim_key(robot: str) -> str:
    """Key of the sim driver's sim-only queryable (friction context, scene reset)."""
    return f"civic/{robot}/sim"


RECONNECT = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


def open_backend_session(config_file: str | Path | None, listen: Sequence[str], connect: Sequence[str]) -> zenoh.Session:
    """civic's session (``hal.zenoh_session``) for a backend: unless the configuration says otherwise,
    a lost robot is retried every 0.1 to 0.5 s (Zenoh's default backs off to 4 s), so ``recover``
    finds a restarted driver within its ``configure_timeout_s``."""
    config = session_config(config_file, list(listen), list(connect))
    if json.loads(config.get_json("connect/retry")) is None:
        config.insert_json5("connect/retry", json.dumps(RECONNECT))
    return open_session(config)


def _percentiles_us(ns: NDArray[np.int64]) -> dict[str, float]:
    if ns.size == 0:
        return {}
    p50, p90, p99, p100 = np.percentile(ns / 1e3, [50, 90, 99, 100])
    return {"median": float(p50), "p90": float(p90), "p99": float(p99), "max": float(p100)}


class ZenohBackend(Backend):
    """A ros2_control robot over rmw_zenoh (module docstring)."""

    def __init__(self, robot_name: str, settings: ZenohSettings, info: BackendInfo, *, connect: Sequence[str] = (),
                 listen: Sequence[str] | None = None, config_file: str | Path | None = None,
                 wait_for_state: bool = True, session: zenoh.Session | None = None) -> None:
        super().__init__(info)
        self.robot_name = robot_name
        self.settings = settings
        self.compensates_gravity = settings.robot_compensates_gravity  # the robot adds g(q) (hal.backend.Backend)
        self.wait_for_state = wait_for_state
        self._session_args = (config_file, [] if listen is None else list(listen), list(connect or settings.connect))
        self._session = session
        self._node: RosNode | None = None
        self._sub: zenoh.Subscriber | None = None
        self._pub = None
        self._locked = False
        self._trusted_gid: bytes | None = None  # the robot's publisher, validated at the last lock
        self._lock_tokens: frozenset[str] = frozenset()  # the publishers' liveliness tokens alive at that lock
        names = settings.ros_joint_names
        self._command_index = np.array([names.index(j) for j in settings.command_joints])
        self._state_index: dict[tuple[str, ...], NDArray[np.intp]] = {}
        self._latency = np.zeros(LATENCY_WINDOW, dtype=np.int64)
        self._reset_tracking()

    # -- session and freshness ---------------------------------------------------------------
    @property
    def session(self) -> zenoh.Session:
        """The backend's Zenoh session (opened on first use, kept across reconfigures)."""
        if self._session is None:
            self._session = open_backend_session(*self._session_args)
        return self._session

    def _reset_tracking(self) -> None:
        self._gid: bytes | None = None
        self._last_seq = -1  # none yet: a peer may number from 0 (rmw_zenoh itself starts at 1)
        self._last_stamp = 0
        self._last: JointState | None = None
        self._unread: JointState | None = None  # taken by configure or reset, not yet returned by read
        self._written = False  # a command went out since the last read
        self._fresh_ns = 0
        self._n_latency = 0
        self.counts = {"fresh": 0, "superseded": 0, "missing": 0, "repeated_or_out_of_order": 0, "skipped_seq": 0,
                       "foreign": 0, "malformed": 0}
        self.last_problem: str | None = None

    def _indices(self, names: tuple[str, ...]) -> NDArray[np.intp]:
        index = self._state_index.get(names)
        if index is None:
            where = {name: i for i, name in enumerate(names)}
            missing = [j for j in self.settings.ros_joint_names if j not in where]
            if missing:
                raise ValueError(f"{self.settings.joint_states}: joints {missing} missing from name={list(names)[:12]}")
            index = np.array([where[j] for j in self.settings.ros_joint_names])
            if len(self._state_index) >= 8:  # a publisher whose name lists keep changing: do not grow
                self._state_index.clear()
            self._state_index[names] = index
        return index

    def _accept(self, sample: zenoh.Sample) -> JointState | None:
        """The sample as a fresh JointState, or None (counted) when it is not fresh or not valid."""
        try:
            att = Attachment.decode(sample.attachment)
        except ValueError as err:
            self.counts["malformed"] += 1
            self.last_problem = str(err)
            return None
        expected = self._gid if self._gid is not None else self._trusted_gid
        if expected is not None and att.gid != expected:
            self.counts["foreign"] += 1
            self.last_problem = f"{self.settings.joint_states}: sample from a second publisher (gid {att.gid.hex()})"
            return None
        if att.seq <= self._last_seq or att.source_timestamp_ns <= self._last_stamp:
            self.counts["repeated_or_out_of_order"] += 1
            return None
        try:
            msg = self._node.codec.decode_joint_state(sample.payload.to_bytes())
            index = self._indices(msg.names)
            n = len(msg.names)
            if msg.position.shape != (n,) or msg.velocity.shape != (n,):
                raise ValueError(f"{self.settings.joint_states}: expected position and velocity for each of {n} "
                                 f"names, got {msg.position.size} and {msg.velocity.size}")
            if not (np.all(np.isfinite(msg.position[index])) and np.all(np.isfinite(msg.velocity[index]))):
                raise ValueError(f"{self.settings.joint_states}: expected finite positions and velocities, got "
                                 f"{msg.position[index].tolist()[:8]}, {msg.velocity[index].tolist()[:8]}")
        except ValueError as err:
            self.counts["malformed"] += 1
            self.last_problem = str(err)
            return None
        if self._gid is None:  # the first valid sample: its publisher is the robot's
            self._gid = att.gid
        if self._last_seq >= 0 and att.seq > self._last_seq + 1:
            self.counts["skipped_seq"] += att.seq - self._last_seq - 1
        self._last_seq, self._last_stamp = att.seq, att.source_timestamp_ns
        effort = msg.effort[index] if msg.effort.shape == (n,) else np.full(index.size, np.nan)
        self.counts["fresh"] += 1
        return JointState(t=msg.stamp_ns * 1e-9, q=msg.position[index], dq=msg.velocity[index], tau_measured=effort,
                          seq=att.seq)

    def _take(self, timeout: float) -> JointState | None:
        """The newest fresh state among those waiting, else the first that arrives within ``timeout`` s
        (polled, never a callback); every sample passes the freshness checks in arrival order."""
        deadline = time.perf_counter() + timeout
        newest = None
        while True:
            sample = self._sub.try_recv()
            if sample is None:
                if newest is not None:
                    return newest
                sample = poll(self._sub, max(0.0, deadline - time.perf_counter()))
                if sample is None:
                    return None
            state = self._accept(sample)
            if state is not None:
                if newest is not None:
                    self.counts["superseded"] += 1
                newest = state

    # -- lifecycle -----------------------------------------------------------------------------
    def _on_configure(self) -> None:
        s = self.settings
        if self._node is None:
            self._node = RosNode(self.session, s.node, s.domain, s.namespace, s.distro)
            self._sub = self._node.subscription(s.joint_states, JOINT_STATE, capacity=SAMPLES_KEPT)
            self._pub = self._node.publisher(s.commands, EFFORT_COMMAND)
            self._robot_alive = self._node.publishers(s.joint_states, JOINT_STATE)
        self._lock_on_robot()

    def _on_activate(self) -> None:
        if not self._locked:  # deactivated or errored since configure: the robot may be another process now
            self._lock_on_robot()

    def _lock_on_robot(self) -> None:
        """Wait for the robot's first valid state (its GID is then the only one taken): the publisher
        validated at the last lock while every publisher alive then still is, else any (module docstring)."""
        s = self.settings
        self._reset_tracking()
        if self._trusted_gid is not None and not self._lock_tokens <= self._robot_alive.tokens():
            self._trusted_gid = None  # a publisher of the last lock has gone: the robot restarted, its GID is new
        self._request_state()
        state = self._take(s.configure_timeout_s)
        if state is None:
            problem = f" (last problem: {self.last_problem})" if self.last_problem else ""
            raise TimeoutError(f"{self.info.name}: no {JOINT_STATE} on {self._node.key(s.joint_states, JOINT_STATE)} "
                               f"within {s.configure_timeout_s} s{problem}; is the robot's driver up and the router "
                               f"reachable at {self._session_args[2]}?")
        self._last = self._unread = state
        self._locked = True
        self._trusted_gid, self._lock_tokens = self._gid, self._robot_alive.tokens()

    def _request_state(self) -> None:
        """Hook: a robot streams its states; the lockstep sim driver is asked for one."""

    def _state_timeout(self) -> float:
        """How long a read after a write waits for the answering state."""
        return self.settings.state_timeout_s

    def _on_deactivate(self) -> None:
        self._locked = False
        self._pub.put(self._node.codec.encode_effort(np.zeros(self.info.n_joints)))

    def _on_error(self, reason: str) -> None:
        self._locked = False
        if self._pub is not None:
            try:
                self._pub.put(self._node.codec.encode_effort(np.zeros(self.info.n_joints)))
            except zenoh.ZError:
                pass  # the session is gone; the robot's own command timeout stops it

    def close(self) -> None:
        """Withdraw civic's node from the graph and close the session."""
        if self._node is not None:
            self._sub.undeclare()
            self._pub.undeclare()
            self._robot_alive.undeclare()
            self._node.close()
            self._node = None
        if self._session is not None:
            self._session.close()
            self._session = None

    # -- read and write -------------------------------------------------------------------------
    def _read(self) -> JointState:
        state, self._unread = self._unread, None
        if state is None:
            wait = self.wait_for_state and self._written and self._robot_alive.alive() is not False
            state = self._take(self._state_timeout() if wait else 0.0)
        self._written = False
        if state is None:
            self.counts["missing"] += 1
            return self._last  # same seq: the watchdog counts it stale
        self._last = state
        self._fresh_ns = time.perf_counter_ns()
        return state

    def _write(self, tau: NDArray[np.float64]) -> None:
        self._pub.put(self._node.codec.encode_effort(tau[self._command_index]))
        self._written = True
        if self._fresh_ns:
            self._latency[self._n_latency % LATENCY_WINDOW] = time.perf_counter_ns() - self._fresh_ns
            self._n_latency += 1
            self._fresh_ns = 0

    def statistics(self) -> dict[str, Any]:
        """Sample counts since configure and the latency (us) from a fresh state read to the command
        published after it."""
        latency = self._latency[:min(self._n_latency, LATENCY_WINDOW)]
        return {"state_to_command_us": _percentiles_us(latency), "samples": dict(self.counts),
                "last_problem": self.last_problem}


class SimZenohBackend(ZenohBackend):
    """The Zenoh backend pointed at ``civic driver --sim``: also a ``SimulatedScene``. A lockstep driver
    answers each command with a state; a read waits up to ``LOCKSTEP_TIMEOUT_S`` for it (a shared
    machine's stall must not make the episode differ from MuJoCo's), unless the driver's publisher
    token has vanished (it was killed), then not at all."""

    def __init__(self, *args: Any, lockstep: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.lockstep = lockstep  # the gateway picks its clock by this: lockstep, the simulated one

    def _query(self, request: dict) -> dict:
        """The driver's answer to ``request``; asked again until ``configure_timeout_s`` while no driver
        is reachable (a restarted one is being reconnected)."""
        payload = json.dumps({"schema": 1, **request})
        timeout = self.settings.configure_timeout_s
        deadline = time.monotonic() + timeout
        while True:
            for reply in self.session.get(sim_key(self.robot_name), payload=payload,
                                          timeout=max(0.1, deadline - time.monotonic())):
                if reply.ok is not None:
                    answer = json.loads(reply.ok.payload.to_string())
                    if "error" in answer:
                        raise ValueError(f"sim driver: {answer['error']}")
                    return answer
                raise ValueError(f"sim driver: {reply.err.payload.to_string()[:200]}")
            if time.monotonic() >= deadline:
                raise TimeoutError(f"sim driver: no answer on {sim_key(self.robot_name)} within {timeout} s")
            time.sleep(0.05)

    def _request_state(self) -> None:
        self._query({"op": "state"})

    def _state_timeout(self) -> float:
        return max(self.settings.state_timeout_s, LOCKSTEP_TIMEOUT_S) if self.lockstep else self.settings.state_timeout_s

    def reset(self, context: float) -> None:
        """Set friction ``context`` and put the driver's scene at the task's start; the next read is
        the first state after the reset. A lockstep driver first answers the last command written
        (its command thread may not have stepped with it yet), so that command moves the scene it was
        meant for, never the reset one: waited for up to ``configure_timeout_s`` as the reset is (a
        stall may outlast a read's ``LOCKSTEP_TIMEOUT_S``), a TimeoutError then, not at all once the
        driver's publisher token has vanished (it died)."""
        if self.lockstep and self._written:
            timeout = self.settings.configure_timeout_s
            deadline, answer = time.monotonic() + timeout, None
            while answer is None and self._robot_alive.alive() is not False and time.monotonic() < deadline:
                answer = self._take(min(self._state_timeout(), max(0.0, deadline - time.monotonic())))
            if answer is None and self._robot_alive.alive() is not False:
                raise TimeoutError(f"sim driver: no state answering the last command within {timeout} s before the "
                                   f"reset (a lockstep driver answers every command; that one would step the reset scene)")
            self._last = answer or self._last
            self._written = False
        seq = int(self._query({"op": "reset", "context": float(context)})["seq"])
        deadline = time.monotonic() + self.settings.configure_timeout_s
        while self._last is None or self._last.seq < seq:
            state = self._take(self.settings.state_timeout_s)
            if state is not None:
                self._last = state
            elif time.monotonic() > deadline:
                raise TimeoutError(f"sim driver: no state after reset (seq {seq}) within "
                                   f"{self.settings.configure_timeout_s} s")
        self._unread = self._last


def probe_sim_driver(session: zenoh.Session, robot: str, connect_timeout: float = 5.0,
                     timeout: float = 1.0) -> dict | None:
    """The sim driver's info if one answers on ``civic/<robot>/sim`` within ``timeout`` s once the session
    has a peer or router (waited for up to ``connect_timeout`` s), else None."""
    deadline = time.monotonic() + connect_timeout
    while not (list(session.info.peers_zid()) or list(session.info.routers_zid())) and time.monotonic() < deadline:
        time.sleep(0.02)
    for reply in session.get(sim_key(robot), payload=json.dumps({"schema": 1, "op": "info"}), timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string())
    return None


def settings_for(robot: "RobotConfig") -> ZenohSettings:
    """``robot``'s ``[backends.zenoh]`` table, parsed."""
    return ZenohSettings.from_table(robot.backends.get("zenoh", {}), tuple(robot.joint_names), _source(robot))


def _source(robot: "RobotConfig") -> str:
    """The robot file's name, as errors about its fields name it."""
    return str(getattr(robot, "path", None) or f"robots/{robot.name}.toml")


def from_robot(robot: "RobotConfig", task: str, *, connect: Sequence[str] = (), listen: Sequence[str] | None = None,
               config_file: str | Path | None = None, wait_for_state: bool = True, sim: bool | None = None,
               **unknown: Any) -> ZenohBackend:
    """An unconfigured Zenoh backend for ``robot`` (``hal.registry`` factory). ``connect`` replaces the
    file's router endpoints; ``sim`` None asks whether a sim driver answers (then ``reset`` works), True
    requires one, False does not ask."""
    del task  # the robot's topics are the same for every task
    if unknown:
        raise ValueError(f"zenoh backend options: unknown {sorted(unknown)}, expected some of "
                         f"['connect', 'listen', 'config_file', 'wait_for_state', 'sim']")
    settings = settings_for(robot)
    limits = robot.limits
    info = BackendInfo(name=f"zenoh:{robot.name}", joint_names=settings.joint_names,
                       position_lower=np.asarray(limits.position_lower, float),
                       position_upper=np.asarray(limits.position_upper, float),
                       velocity_limit=np.asarray(limits.velocity_limit, float),
                       effort_limit=np.asarray(limits.torque_limit, float), period=float(limits.period_s))
    session = open_backend_session(config_file, [] if listen is None else list(listen), list(connect or settings.connect))
    driver = probe_sim_driver(session, robot.name, settings.configure_timeout_s) if sim is not False else None
    if sim and driver is None:
        session.close()
        raise TimeoutError(f"sim driver: none answers on {sim_key(robot.name)} through {list(connect or settings.connect)}")
    if driver is not None and bool(driver.get("compensates_gravity", False)) != settings.robot_compensates_gravity:
        session.close()
        raise ValueError(f"{_source(robot)}: backends.zenoh.robot_compensates_gravity: expected what the sim driver on "
                         f"{sim_key(robot.name)} does ({str(bool(driver.get('compensates_gravity'))).lower()}: it "
                         f"{'adds' if driver.get('compensates_gravity') else 'does not add'} g(q) to every command), "
                         f"got {str(settings.robot_compensates_gravity).lower()}: gravity would be compensated "
                         f"{'twice' if driver.get('compensates_gravity') else 'by nobody'}")
    common = dict(connect=connect, listen=listen, config_file=config_file, wait_for_state=wait_for_state, session=session)
    if driver is not None:
        return SimZenohBackend(robot.name, settings, info, lockstep=bool(driver.get("lockstep")), **common)
    return ZenohBackend(robot.name, settings, info, **common)
