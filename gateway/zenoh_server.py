"""A robot gateway served over Zenoh (key expressions of DESIGN.md, ``<name>`` the gateway's name):

- ``civic/<name>/rollout``: queryable; a ``RolloutRequest`` in, a ``RolloutReply`` out, one
  episode at a time. A payload that does not parse gets a reply whose ``error`` names the field;
  a request that finds the gateway busy, homing, in fault or e-stopped gets one that says so.
- ``civic/<name>/status``: queryable, and published on every change of the gateway's status.
- ``civic/<name>/telemetry``: published while running, at most every ``telemetry_period`` s of
  robot time (100 Hz): time, q, dq, commanded and safe torque, stiffness norm, safety mode.
- ``civic/<name>/estop``: subscriber; any message stops the robot (the safety layer's damping,
  then zero torque) until a ``recover``.
- ``civic/<name>/recover``: queryable; leaves estopped/fault, replies the status.
- ``civic/<name>/alive``: a liveliness token while the server is up (learners watch it).

Who may do what is Zenoh's access control (``examples/zenoh/gateway.json5``), not this module.
No Zenoh call ever runs on the gateway's 1 kHz loop thread: entities use channel handlers that
the server's own service thread polls; the gateway's status and telemetry callbacks, and the
worker thread that runs episodes, only append to an outbox that the service thread drains, so
every reply and publication happens there.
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

log = logging.getLogger("civic.gateway")

KINDS = ("rollout", "status", "telemetry", "estop", "recover", "alive")
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_MAX_PAYLOAD = 1 << 20


def check_name(name: str) -> str:
    """``name`` if it can be one chunk of a key expression, else a ValueError naming the field."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"name: expected 1-64 letters, digits, '_', '.' or '-' (one key chunk), got {str(name)[:80]!r}")
    return name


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

    def recover(self, source: str) -> None: ...

    def status(self) -> dict: ...


class EpisodeSink(Protocol):
    """Where each episode's telemetry and safety events go (``gateway.recording.McapRecorder``)."""

    def start(self, request: RolloutRequest) -> None: ...

    def telemetry(self, sample: dict) -> None: ...

    def finish(self, reply: RolloutReply) -> None: ...


def parse_request(payload: bytes) -> RolloutRequest:
    """A ``RolloutRequest`` from a query payload (UTF-8 JSON), or a ValueError naming the bad field."""
    if len(payload) > _MAX_PAYLOAD:
        raise ValueError(f"rollout request: expected at most {_MAX_PAYLOAD} bytes, got {len(payload)}")
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"rollout request: expected UTF-8 JSON, {err.reason} at byte {err.start}") from None
    try:
        return RolloutRequest.from_json(text)
    except ValueError:
        raise
    except Exception as err:  # a payload the parser did not anticipate: still an error reply, never a crash
        raise ValueError(f"rollout request: {type(err).__name__}: {str(err)[:200]}") from None


class GatewayServer:
    """Serves ``gateway`` on ``session`` as ``name``; ``start`` declares, ``close`` undeclares.

    ``recorder`` (optional) receives each episode's telemetry and its reply, on the service
    thread. ``status()`` adds the request being run (``server.running``); ``counts`` tallies queries: ``rollout_queries``, ``malformed``, ``busy``, ``episodes``
    (requests handed to the gateway), ``estops``, ``recovers``.
    """

    def __init__(self, gateway: ServedGateway, session: zenoh.Session, name: str, *,
                 recorder: EpisodeSink | None = None, telemetry_period: float = 0.01, poll_s: float = 0.001) -> None:
        self.gateway = gateway
        self.session = session
        self.name = check_name(name)
        self.recorder = recorder
        self.telemetry_period = telemetry_period
        self.poll_s = poll_s
        self.counts = dict.fromkeys(("rollout_queries", "malformed", "busy", "episodes", "estops", "recovers"), 0)
        self._outbox: deque[tuple[str, Any]] = deque()
        self._jobs: queue.Queue = queue.Queue()
        self._busy = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._entities: list[Any] = []
        self._last_telemetry_t = -float("inf")
        self._current: str | None = None

    # -- gateway callbacks (any thread but the tick: they only enqueue) --
    def _on_status(self, status: dict) -> None:
        self._outbox.append(("status", status))

    def _on_telemetry(self, sample: dict) -> None:
        self._outbox.append(("telemetry", sample))

    def start(self) -> "GatewayServer":
        """Declare the queryables, subscriber, publishers and liveliness token; start serving."""
        s = self.session
        self._rollout_q = s.declare_queryable(key(self.name, "rollout"), zenoh.handlers.FifoChannel(256))
        self._status_q = s.declare_queryable(key(self.name, "status"), zenoh.handlers.FifoChannel(64))
        self._recover_q = s.declare_queryable(key(self.name, "recover"), zenoh.handlers.FifoChannel(16))
        self._estop_sub = s.declare_subscriber(key(self.name, "estop"), zenoh.handlers.RingChannel(16))
        self._status_pub = s.declare_publisher(key(self.name, "status"), congestion_control=zenoh.CongestionControl.BLOCK)
        self._telemetry_pub = s.declare_publisher(key(self.name, "telemetry"), express=True)
        self._token = s.liveliness().declare_token(key(self.name, "alive"))
        self._entities = [self._rollout_q, self._status_q, self._recover_q, self._estop_sub, self._status_pub,
                          self._telemetry_pub, self._token]
        self.gateway.on_status = self._on_status
        self.gateway.on_telemetry = self._on_telemetry
        for target, label in ((self._serve, "zenoh-service"), (self._work, "rollout-worker")):
            thread = threading.Thread(target=target, name=f"{label}-{self.name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("serving civic/%s/{%s}", self.name, ",".join(KINDS))
        self._outbox.append(("status", self.gateway.status()))
        return self

    def status(self) -> dict:
        """The gateway's status with this server's name, query counts and the request it is running."""
        return {**self.gateway.status(), "name": self.name, "server": {**self.counts, "running": self._current}}

    # -- the service thread: every Zenoh reply and publication happens here --
    def _serve(self) -> None:
        while not self._stop.is_set():
            did = self._poll_estop()
            did |= self._poll_rollout()
            did |= self._poll_queries()
            did |= self._drain_outbox()
            if not did:
                time.sleep(self.poll_s)
        self._drain_outbox()

    def _poll_estop(self) -> bool:
        sample = self._estop_sub.try_recv()
        if sample is None:
            return False
        source = sample.payload.to_bytes()[:80].decode("utf-8", "replace") or "zenoh"
        self.counts["estops"] += 1
        log.warning("e-stop from %s", source)
        self.gateway.estop(f"zenoh estop: {source}")
        return True

    def _poll_rollout(self) -> bool:
        query = self._rollout_q.try_recv()
        if query is None:
            return False
        self.counts["rollout_queries"] += 1
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            request = parse_request(payload)
        except ValueError as err:
            self.counts["malformed"] += 1
            self._finish(query, RolloutReply(request_id="", error=str(err)))
            return True
        if self._busy.is_set():
            self.counts["busy"] += 1
            self._finish(query, RolloutReply(request_id=request.request_id,
                                             error=f"busy: {self.name} is running another episode"))
            return True
        self._busy.set()
        self._current = request.request_id
        self._jobs.put((request, query))  # the worker replies and finalises it
        return True

    def _finish(self, query: zenoh.Query, reply: RolloutReply) -> None:
        """Reply to a rollout query and finalise it (a query not dropped hangs on the querier's side)."""
        try:
            query.reply(key(self.name, "rollout"), reply.to_json())
        finally:
            query.drop()

    def _poll_queries(self) -> bool:
        did = False
        query = self._status_q.try_recv()
        if query is not None:
            with query:
                query.reply(key(self.name, "status"), json.dumps(self.status()))
            did = True
        query = self._recover_q.try_recv()
        if query is not None:
            with query:
                self.counts["recovers"] += 1
                source = (query.payload.to_bytes()[:80].decode("utf-8", "replace") if query.payload else "") or "zenoh"
                try:
                    self.gateway.recover(f"zenoh recover: {source}")
                    query.reply(key(self.name, "recover"), json.dumps(self.status()))
                except Exception as err:  # recover refused (e.g. not estopped): say why
                    query.reply_err(f"recover: {err}"[:300])
            did = True
        return did

    def _drain_outbox(self) -> bool:
        did = False
        while self._outbox:
            kind, item = self._outbox.popleft()
            did = True
            if kind == "status":
                self._status_pub.put(json.dumps({**item, "name": self.name}))
            elif kind == "telemetry":
                if self.recorder is not None:
                    self.recorder.telemetry(item)
                t = float(item.get("t", 0.0))
                if t < self._last_telemetry_t or t - self._last_telemetry_t >= self.telemetry_period - 1e-9:
                    self._last_telemetry_t = t
                    self._telemetry_pub.put(json.dumps(item))
            elif kind == "reply":
                self._finish(*item)
                self._current = None
                self._busy.clear()
            elif kind == "start" and self.recorder is not None:
                self.recorder.start(item)
            elif kind == "finish" and self.recorder is not None:
                self.recorder.finish(item)
        return did

    # -- the worker thread: one episode at a time, off the service thread --
    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                request, query = self._jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            self.counts["episodes"] += 1
            try:
                self._outbox.append(("start", request))
                reply = self.gateway.rollout(request)
            except Exception as err:  # the gateway's contract is to reply, but the server never dies
                log.exception("rollout %s failed", request.request_id)
                reply = RolloutReply(request_id=request.request_id, error=f"gateway: {type(err).__name__}: {err}"[:500])
            self._outbox.append(("finish", reply))
            self._outbox.append(("reply", (query, reply)))

    def close(self, timeout: float = 10.0) -> None:
        """Stop serving (a running episode finishes first, bounded by ``timeout``) and undeclare."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout)
        self.gateway.on_status = None
        self.gateway.on_telemetry = None
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as err:  # a session already closed by the caller
                log.debug("undeclare: %s", err)
        self._entities = []
