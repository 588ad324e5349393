"""What an operator-guided session needs of the robot: one small interface, so the session runs
the same against the embedded MuJoCo gateway and a robot gateway.

``SessionRobot``: ``home()`` before each rollout, ``rollout(request)`` (blocks; a refused request
comes back as a reply with ``error``), ``estop(source)`` (thread-safe: callable from the
operator's key listener while a rollout runs), ``recover(source)`` and ``status()``.
``SimulatedParts`` is the extra hook of a simulated robot: ``mount(friction)`` sets the true
friction of the part in the slot (on a real robot the operator's hands do that).

``ZenohRobot`` is a robot gateway over Zenoh (``civic gateway``). ``InProcessRobot`` is the
embedded one: a ``gateway.service.Gateway`` (MuJoCo) in this process,
a state (ready / running / estopped), and the part's true friction: once a simulated operator
has mounted a part the episode's physics run at its friction, whatever context the learner
believes the part has; before that (a person at the terminal driving a simulation) the simulated
part is the one the learner asked for.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace
from typing import Protocol, runtime_checkable

from gateway.protocol import RolloutReply, RolloutRequest
from gateway.service import Gateway
from sim_backend.tasks import check_context


class SessionRobot(Protocol):
    """The robot side of a session (module docstring)."""

    def home(self) -> None: ...

    def rollout(self, request: RolloutRequest) -> RolloutReply: ...

    def estop(self, source: str) -> None: ...

    def recover(self, source: str) -> None: ...

    def status(self) -> dict: ...


@runtime_checkable
class SimulatedParts(Protocol):
    """A simulated robot whose slot holds a part of settable true friction."""

    def mount(self, friction: float) -> None: ...


class InProcessRobot:
    """The embedded MuJoCo robot for ``task`` (module docstring); it can be served over Zenoh
    (``gateway.zenoh_server.GatewayServer``: ``on_status``/``on_telemetry`` are its callbacks)."""

    on_status = None
    on_telemetry = None

    def __init__(self, task: str) -> None:
        self.task = task
        self._gateway = Gateway()
        self._runner = self._gateway.runner(task)
        self._lock = threading.Lock()
        self.state = "ready"
        self.friction: float | None = None
        self.estops: list[str] = []

    def mount(self, friction: float) -> None:
        self.friction = check_context(friction)

    def home(self) -> None:
        """The scene is reset at the start of every episode; homing is a state change here."""
        with self._lock:
            if self.state == "estopped":
                raise RuntimeError("home: the robot is e-stopped; recover first")

    def rollout(self, request: RolloutRequest) -> RolloutReply:
        with self._lock:
            if self.state != "ready":
                return RolloutReply(request_id=request.request_id, error=f"robot is {self.state}")
            self.state = "running"
        try:
            return self._gateway.handle(request if self.friction is None else replace(request, context=self.friction))
        finally:
            with self._lock:
                if self.state == "running":
                    self.state = "ready"

    def estop(self, source: str) -> None:
        with self._lock:
            self.estops.append(source)
            if self.state == "running":
                self._runner.safety.stop(source)
            self.state = "estopped"

    def recover(self, source: str) -> None:
        with self._lock:
            if self.state == "estopped":
                self._runner.safety.recover()
                self.state = "ready"

    def status(self) -> dict:
        with self._lock:
            return {"state": self.state, "friction": self.friction, "estops": len(self.estops)}


class ZenohRobot:
    """A robot gateway (``civic gateway``) named ``name``, reached over the Zenoh ``session``:
    rollouts through ``learner.clients.ZenohClient`` (its liveliness watch and its re-asking of a
    busy gateway), the e-stop as a put on ``civic/<name>/estop``, ``recover`` and ``status`` as
    queries. The gateway homes the arm between episodes itself, so ``home`` waits until it
    reports ready."""

    def __init__(self, name: str, session, *, timeout: float = 120.0, ready_timeout: float = 120.0) -> None:
        from learner.clients import ZenohClient

        self.client = ZenohClient([name], session, timeout=timeout)
        self.name = self.client.gateways[0]
        self.session = session
        self.ready_timeout = ready_timeout
        self._estop_pub = session.declare_publisher(f"civic/{self.name}/estop")

    def _query(self, kind: str, payload: str | None = None) -> dict:
        replies = list(self.session.get(f"civic/{self.name}/{kind}", payload=payload, timeout=10.0))
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            raise RuntimeError(f"{kind}: gateway {self.name} answered {reply.err.payload.to_string()[:200]}")
        raise RuntimeError(f"{kind}: no answer from gateway {self.name} within 10 s")

    def home(self) -> None:
        deadline = time.monotonic() + self.ready_timeout
        while True:
            state = self.status().get("state")
            if state in ("ready", "idle"):
                return
            if state in ("estopped", "fault"):
                raise RuntimeError(f"home: gateway {self.name} is {state}; recover first")
            if time.monotonic() > deadline:
                raise RuntimeError(f"home: gateway {self.name} still {state} after {self.ready_timeout} s")
            time.sleep(0.05)

    def rollout(self, request: RolloutRequest) -> RolloutReply:
        return self.client.run([request])[0]

    def estop(self, source: str, confirm_s: float = 5.0) -> None:
        """Send the e-stop, then wait (up to ``confirm_s``) until the gateway reports it stopped, so
        a ``recover`` that follows cannot overtake it."""
        self._estop_pub.put(source[:80])
        deadline = time.monotonic() + confirm_s
        while time.monotonic() < deadline:
            try:
                if self.status().get("state") == "estopped":
                    return
            except RuntimeError:
                pass
            time.sleep(0.02)

    def recover(self, source: str) -> None:
        self._query("recover", source[:80])

    def status(self) -> dict:
        return self._query("status")

    def close(self) -> None:
        self._estop_pub.undeclare()
        self.client.close()
