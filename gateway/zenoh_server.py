"""A robot gateway served over Zenoh (key expressions of DESIGN.md, ``<name>`` the gateway's name):

- ``civic/<name>/rollout``: queryable; a ``RolloutRequest`` in, a ``RolloutReply`` out, one
  episode at a time. A payload that does not parse gets a reply whose ``error`` names the field;
  a request that finds the gateway busy, homing, in fault or e-stopped gets one that says so.
- ``civic/<name>/status``: queryable, and published on every change of the gateway's status.
- ``civic/<name>/telemetry``: published while running, at most every ``telemetry_period`` s of
  robot time (100 Hz): time, q, dq, commanded and safe torque, stiffness norm, safety mode; a
  sample that changes the state, the safety mode or whether any torque is applied (a stop's
  damping, its zero torque) is published whatever the period, and with congestion control
  ``BLOCK`` (the others ``DROP``): a loaded transport may drop samples between, never those.
- ``civic/<name>/estop``: subscriber; any message stops the robot (the safety layer's damping,
  then zero torque) until a ``recover``.
- ``civic/<name>/recover``: queryable; leaves estopped/fault, replies the status.
- ``civic/<name>/home``: queryable; homes the arm to the task's start (blocks until homing has
  finished), replies ``{"ok", "error", "status"}``: ``ok`` only once the arm is at the start.
- ``civic/<name>/alive/<zid>``: a liveliness token while the server is up, ``<zid>`` the Zenoh id of
  the serving session (``alive_key``): learners watch it and take replies only from that session.

Who may do what is Zenoh's access control (``examples/zenoh/gateway.json5``), not this module.
No Zenoh call ever runs on the gateway's 1 kHz loop thread. Each entity has a channel handler
(a ring channel for the e-stop: the newest stops count, a FIFO for queries) that a thread of the
server blocks on (``recv`` releases the GIL, so an idle server costs the loop nothing); the
gateway's status and telemetry callbacks only append to an outbox that the publishing thread
drains; episodes run on a worker thread, which replies when its episode is over.
"""

from __future__ import annotations

import json
import logging
import queue
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import zenoh

from gateway.protocol import RolloutReply, RolloutRequest
from safety.filter import describe

log = logging.getLogger("civic.gateway")

KINDS = ("rollout", "status", "telemetry", "estop", "recover", "home", "alive")
NAME_CHECK_S = 1.0  # how long start() asks whether the name's liveliness token is already alive
RECORDING_WAIT_S = 60.0  # at most this long a reply waits for its episode's file to be closed (a stuck disk)
ESTOP_LOG_PERIOD_S = 1.0  # at most one e-stop WARNING line per this period
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def check_name(name: str, field: str = "name") -> str:
    """``name`` if it can be one chunk of a key expression, else a ValueError naming ``field``."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{field}: expected 1-64 letters, digits, '_', '.' or '-' (one key chunk), got {str(name)[:80]!r}")
    return name


ALIVE_PATTERN = "civic/*/alive/*"  # every gateway's token


def alive_key(name: str, zid: str = "*") -> str:
    """The liveliness token of gateway ``name`` served by the Zenoh session ``zid`` (``*``: any session's)."""
    return f"{key(name, 'alive')}/{zid}"


def token_holder(token_key: str) -> tuple[str, str] | None:
    """(name, zid) of a token key ``civic/<name>/alive/<zid>``, else None."""
    parts = str(token_key).split("/")
    if len(parts) != 4 or parts[0] != "civic" or parts[2] != "alive" or not _NAME.match(parts[1]) or not parts[3]:
        return None
    return parts[1], parts[3]


def key(name: str, kind: str) -> str:
    """The key expression of ``kind`` (one of ``KINDS``) for the gateway ``name``."""
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    return f"civic/{check_name(name)}/{kind}"


class ServedGateway(Protocol):
    """What the server needs of a gateway (``gateway.robot_gateway.RobotGateway``)."""

    on_status: Callable[[dict], None] | None
    on_telemetry: Callable[[dict], None] | None

    def rollout(self, request: RolloutRequest) -> RolloutReply: ...

    def estop(self, source: str) -> None: ...

    def recover(self, source: str, estop_generation: int | None = None) -> dict: ...

    def home(self) -> dict: ...

    def status(self) -> dict: ...


class EpisodeSink(Protocol):
    """Where each episode's telemetry and safety events go (``gateway.recording.McapRecorder``)."""

    def start(self, request: RolloutRequest) -> None: ...

    def telemetry(self, sample: dict) -> None: ...

    def finish(self, reply: RolloutReply) -> None: ...


def parse_request(payload: bytes) -> RolloutRequest:
    """A ``RolloutRequest`` from a query payload (``gateway.protocol``'s strict, bounded parser),
    or a ValueError naming the bad field; never another exception."""
    try:
        return RolloutRequest.from_json(payload)
    except ValueError:
        raise
    except Exception as err:  # a payload the parser did not anticipate: still an error reply, never a crash
        raise ValueError(f"rollout request: unreadable: {describe(err)}") from None


def parse_recover(payload: bytes) -> tuple[str, int | None]:
    """A recover query's ``(source, estop_generation)``: a payload that is not a JSON object is the
    source's name (at most 80 characters shown; empty: "zenoh") and clears the e-stops received so
    far; ``{"source": str, "estop_generation": int}`` clears only up to that generation (the
    status's ``estop_generation`` the operator saw). A ValueError naming the field otherwise."""
    if not payload.lstrip().startswith(b"{"):
        return payload[:80].decode("utf-8", "replace") or "zenoh", None
    if len(payload) > 1024:
        raise ValueError(f"recover: expected at most 1024 bytes of JSON, got {len(payload)}")
    try:
        data = json.loads(payload)
    except (ValueError, RecursionError) as err:
        raise ValueError(f"recover: unreadable JSON ({describe(err, 80)})") from None
    source, generation = data.get("source", "zenoh"), data.get("estop_generation")
    if not isinstance(source, str):
        raise ValueError(f"recover: source: expected a string, got {type(source).__name__}")
    if generation is not None and (type(generation) is not int or generation < 0):
        raise ValueError(f"recover: estop_generation: expected an integer >= 0, got {str(generation)[:40]!r}")
    return source[:80] or "zenoh", generation


class GatewayServer:
    """Serves ``gateway`` as ``name`` on ``session``, which it owns from ``start`` on: ``close``
    closes it (the one way to end the threads blocked on its channels).

    ``recorder`` (optional) receives each episode's telemetry and its reply on the publishing
    thread; the reply is sent once the recorder has finished and closed the episode's file.
    ``status()`` is the gateway's status plus this server's: the request being run (``server.running``) and ``counts`` of ``rollout_queries``, ``malformed``, ``busy``,
    ``episodes`` (requests handed to the gateway), ``estops``, ``recovers`` and ``homes``.
    """

    def __init__(self, gateway: ServedGateway, session: zenoh.Session, name: str, *,
                 recorder: EpisodeSink | None = None, telemetry_period: float = 0.01) -> None:
        self.gateway = gateway
        self.session = session
        self.name = check_name(name)
        self.recorder = recorder
        self.telemetry_period = telemetry_period
        self.counts = dict.fromkeys(("rollout_queries", "malformed", "busy", "episodes", "estops", "recovers", "homes"), 0)
        self._outbox: deque[tuple[str, Any]] = deque()
        self._wake = threading.Event()
        self._jobs: queue.Queue = queue.Queue()
        self._busy = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._last_telemetry_t = -float("inf")
        self._last_phase: tuple | None = None
        self._current: str | None = None
        self._estop_logged_at = -float("inf")
        self._estops_unlogged = 0

    def _post(self, kind: str, item: Any) -> None:
        """Hand ``item`` to the publishing thread (thread-safe; wakes it)."""
        self._outbox.append((kind, item))
        self._wake.set()

    # -- gateway callbacks (any thread but the tick: they only enqueue) --
    def _on_status(self, status: dict) -> None:
        self._post("status", status)

    def _on_telemetry(self, sample: dict) -> None:
        self._post("telemetry", sample)

    def start(self) -> "GatewayServer":
        """Declare the queryables, subscriber, publishers and liveliness token; start serving. A name
        whose token is already alive (another gateway serving it: one request would move two robots)
        is a ValueError, and nothing is declared."""
        s = self.session
        taken = [str(reply.ok.key_expr) for reply in s.liveliness().get(alive_key(self.name), timeout=NAME_CHECK_S)
                 if reply.ok is not None]
        if taken:
            raise ValueError(f"name: a gateway named {self.name!r} already serves on this Zenoh network (its token "
                             f"{taken[0]} is alive); one name is one robot: choose another --name")
        rollout = s.declare_queryable(key(self.name, "rollout"), zenoh.handlers.FifoChannel(256))
        status = s.declare_queryable(key(self.name, "status"), zenoh.handlers.FifoChannel(64))
        recover = s.declare_queryable(key(self.name, "recover"), zenoh.handlers.FifoChannel(16))
        home = s.declare_queryable(key(self.name, "home"), zenoh.handlers.FifoChannel(16))
        estop = s.declare_subscriber(key(self.name, "estop"), zenoh.handlers.RingChannel(16))
        self._status_pub = s.declare_publisher(key(self.name, "status"), congestion_control=zenoh.CongestionControl.BLOCK)
        self._telemetry_pub = s.declare_publisher(key(self.name, "telemetry"), express=True)
        # a phase change (the state, the safety mode, the torque reaching zero: an e-stop's damping and
        # its end) is never dropped by a congested transport, the samples between may be
        self._phase_pub = s.declare_publisher(key(self.name, "telemetry"), express=True,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        self._token = s.liveliness().declare_token(alive_key(self.name, str(s.zid())))
        self.gateway.on_status = self._on_status
        self.gateway.on_telemetry = self._on_telemetry
        for label, target in (("estop", lambda: self._receive(estop, self._estop)),
                              ("rollout", lambda: self._receive(rollout, self._rollout)),
                              ("status", lambda: self._receive(status, self._status)),
                              ("recover", lambda: self._receive(recover, self._recover)),
                              ("home", lambda: self._receive(home, self._home)),
                              ("publish", self._publish), ("worker", self._work)):
            thread = threading.Thread(target=target, name=f"civic-{self.name}-{label}", daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("serving civic/%s/{%s}", self.name, ",".join(KINDS))
        self._post("status", self.gateway.status())
        return self

    def status(self) -> dict:
        """The gateway's status with this server's name, query counts and the request it is running."""
        return {**self.gateway.status(), "name": self.name, "server": {**self.counts, "running": self._current}}

    def _receive(self, channel, handle: Callable[[Any], None]) -> None:
        """Block on ``channel`` and ``handle`` each item until the session closes."""
        while True:
            try:
                item = channel.recv()
            except zenoh.ZError:  # the channel closed with the session
                return
            try:
                handle(item)
            except Exception:  # one bad message must not end the thread that serves the next
                log.exception("serving %s", getattr(item, "key_expr", item))

    def _estop(self, sample: zenoh.Sample) -> None:
        """Stop the gateway; log a WARNING, at most one per ``ESTOP_LOG_PERIOD_S`` (a flood of e-stops
        is one line a second, each saying how many came since the last)."""
        source = sample.payload.to_bytes()[:80].decode("utf-8", "replace") or "zenoh"
        self.gateway.estop(f"zenoh estop: {source}")
        self.counts["estops"] += 1
        now = time.monotonic()
        if now - self._estop_logged_at < ESTOP_LOG_PERIOD_S:
            self._estops_unlogged += 1
            return
        more = f" ({self._estops_unlogged} more e-stops since the last line)" if self._estops_unlogged else ""
        log.warning("e-stop from %s%s", source, more)
        self._estop_logged_at, self._estops_unlogged = now, 0

    def _rollout(self, query: zenoh.Query) -> None:
        self.counts["rollout_queries"] += 1
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            request = parse_request(payload)
        except ValueError as err:
            self.counts["malformed"] += 1
            self._answer(query, RolloutReply(request_id="", error=str(err)))
            return
        if self._stop.is_set() or not self._busy.acquire(blocking=False):
            self.counts["busy"] += 1
            why = "stopping" if self._stop.is_set() else "is running another episode"
            self._answer(query, RolloutReply(request_id=request.request_id, error=f"busy: {self.name} {why}"))
            return
        self._current = request.request_id
        self._jobs.put((request, query))  # the worker replies and finalises it, then releases _busy

    def _answer(self, query: zenoh.Query, reply: RolloutReply, served_s: float = 0.0) -> None:
        """Reply to a rollout query and finalise it (a query not dropped hangs on the querier's side).
        The attachment carries ``served_s``, the wall time the gateway spent on the request, so a
        learner can tell the episode from the transport."""
        try:
            query.reply(key(self.name, "rollout"), reply.to_json(), attachment=json.dumps({"served_s": served_s}))
        finally:
            query.drop()

    def _status(self, query: zenoh.Query) -> None:
        with query:
            query.reply(key(self.name, "status"), json.dumps(self.status()))

    def _recover(self, query: zenoh.Query) -> None:
        """Leave estopped or fault; the reply is ``{"ok", "error", "status"}`` (blocks this thread
        only: the gateway's loop recovers the filter and the backend). The payload is the source's
        name, or ``parse_recover``'s JSON naming the e-stop generation it clears."""
        with query:
            self.counts["recovers"] += 1
            try:
                source, generation = parse_recover(query.payload.to_bytes() if query.payload else b"")
            except ValueError as err:
                result = {"ok": False, "error": str(err)}
            else:
                result = self.gateway.recover(f"zenoh recover: {source}", generation)
            query.reply(key(self.name, "recover"), json.dumps({**result, "status": self.status()}))

    def _home(self, query: zenoh.Query) -> None:
        """Home the arm (blocks this thread only); the reply is ``{"ok", "error", "status"}``."""
        with query:
            self.counts["homes"] += 1
            try:
                result = self.gateway.home()
            except Exception as err:  # a gateway that refuses by raising: still an answer
                result = {"ok": False, "error": f"home: {describe(err)}"}
            query.reply(key(self.name, "home"), json.dumps({**result, "status": self.status()}))

    def _publish(self) -> None:
        """Publish the outbox (status, telemetry at most every ``telemetry_period`` of robot time)
        and feed the recorder, until stopped and drained."""
        while not (self._stop.is_set() and not self._outbox):
            if not self._outbox:
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            kind, item = self._outbox.popleft()
            try:
                self._publish_one(kind, item)
            except Exception:  # a closed session or a full disk: log, keep serving
                log.exception("publishing %s", kind)

    def _publish_one(self, kind: str, item: Any) -> None:
        if kind == "status":
            self._status_pub.put(json.dumps({**item, "name": self.name}))
        elif kind == "telemetry":
            if self.recorder is not None:
                self.recorder.telemetry(item)
            t = float(item.get("t", 0.0))
            phase = (item.get("state"), item.get("safety_mode"), any(item.get("tau_safe") or ()))
            changed = phase != self._last_phase
            if changed or t < self._last_telemetry_t or t - self._last_telemetry_t >= self.telemetry_period - 1e-9:
                self._last_telemetry_t, self._last_phase = t, phase
                (self._phase_pub if changed else self._telemetry_pub).put(json.dumps(item))
        elif kind == "start":
            if self.recorder is not None:
                self.recorder.start(item)
        else:  # finish: the reply, and the event the worker waits on before sending it
            reply, recorded = item
            try:
                if self.recorder is not None:
                    self.recorder.finish(reply)
            finally:
                recorded.set()

    def _work(self) -> None:
        """Run one episode at a time, off every Zenoh thread; reply when it is over."""
        while True:
            job = self._jobs.get()
            if job is None:
                return
            request, query = job
            self.counts["episodes"] += 1
            if self.recorder is not None:
                self._post("start", request)
            t0 = time.perf_counter()
            try:
                reply = self.gateway.rollout(request)
            except Exception as err:  # the gateway's contract is to reply, but the server never dies
                log.exception("rollout %s failed", request.request_id)
                reply = RolloutReply(request_id=request.request_id, error=f"gateway: {type(err).__name__}: {err}"[:500])
            served = time.perf_counter() - t0
            if self.recorder is not None:  # the episode's file is complete and closed before its reply goes
                recorded = threading.Event()
                self._post("finish", (reply, recorded))
                if not recorded.wait(RECORDING_WAIT_S):
                    log.error("rollout %s: its recording did not finish within %g s; replying anyway",
                              request.request_id, RECORDING_WAIT_S)
            self._current = None
            self._busy.release()  # free before the reply leaves: the learner's next request may follow at once
            try:
                self._answer(query, reply, served)
            except Exception:
                log.exception("replying to %s", request.request_id)

    def close(self, timeout: float = 10.0) -> None:
        """Stop serving: the running episode's reply goes out, the outbox is published, the
        liveliness token goes, the session closes, the threads end (each within ``timeout``)."""
        self._stop.set()
        self._jobs.put(None)
        self._wake.set()
        for thread in self._threads:
            if thread.name.endswith(("worker", "publish")):
                thread.join(timeout)
        self.gateway.on_status = None
        self.gateway.on_telemetry = None
        try:
            self._token.undeclare()
        finally:
            self.session.close()
        for thread in self._threads:
            thread.join(timeout)
