"""What an operator-guided session needs of the robot: one small interface, so the session runs
the same against the embedded MuJoCo gateway and a robot gateway.

``SessionRobot``: ``home()`` before each rollout, ``rollout(request)`` (blocks; a refused request
comes back as a reply with ``error``), ``estop(source)`` (thread-safe: callable from the
operator's key listener while a rollout runs), ``recover(source)`` and ``status()``.
``SimulatedParts`` is the extra hook of a simulated robot: ``mount(friction)`` sets the true
friction of the part in the slot (on a real robot the operator's hands do that).

``InProcessRobot`` is the embedded one: a ``gateway.service.Gateway`` (MuJoCo) in this process,
a state (ready / running / estopped), and the part's true friction: once a simulated operator
has mounted a part the episode's physics run at its friction, whatever context the learner
believes the part has; before that (a person at the terminal driving a simulation) the simulated
part is the one the learner asked for.
"""

from __future__ import annotations

import threading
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
    """The embedded MuJoCo robot for ``task`` (module docstring)."""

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
