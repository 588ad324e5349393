"""The one interface every backend implements (after python-can's ``BusABC`` and
ros2_control's hardware_interface): an explicit lifecycle, ``read`` and ``write``.

Lifecycle: ``UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE --deactivate--> INACTIVE``;
``error(reason)`` from any state goes to ``ERROR``, from which only ``configure`` recovers.
``read`` and ``write`` are valid only while ``ACTIVE``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray


class Lifecycle(Enum):
    """Backend lifecycle states."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"


@dataclass(frozen=True)
class JointState:
    """One joint-state sample: time ``t`` (s, the backend's clock), positions ``q`` (rad or m),
    velocities ``dq``, measured torques ``tau_measured`` (N m or N), ``seq``, a counter the
    backend increments for every fresh sample (a frozen ``seq`` means stale data), and
    ``contact``: whether the robot touches anything (None where the backend cannot tell)."""

    t: float
    q: NDArray[np.float64]
    dq: NDArray[np.float64]
    tau_measured: NDArray[np.float64]
    seq: int
    contact: bool | None = None


@dataclass(frozen=True)
class BackendInfo:
    """What a backend drives: joint names and limits (position, velocity, effort), its period (s)."""

    name: str
    joint_names: tuple[str, ...]
    position_lower: NDArray[np.float64]
    position_upper: NDArray[np.float64]
    velocity_limit: NDArray[np.float64]
    effort_limit: NDArray[np.float64]
    period: float

    @property
    def n_joints(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)


@runtime_checkable
class SimulatedScene(Protocol):
    """A backend whose world is simulated (MuJoCo, the sim driver, the simulated motor board): it
    sets the friction context and puts the scene back at the task's start. A real robot has no
    such verb: the operator mounts a part and the gateway homes the arm."""

    def reset(self, context: float) -> None:
        """Start an episode with friction coefficient ``context`` from the task's start pose."""


class LifecycleError(RuntimeError):
    """An operation was asked of a backend in a state that does not allow it."""


class Backend(ABC):
    """Base class of backends. Subclasses implement ``_read``, ``_write`` and may hook the transitions.

    ``compensates_gravity``: whether the robot behind the backend adds its own gravity torque
    ``g(q)`` to every command it receives (franka_ros2's effort interface: libfranka's ``tau_d`` is
    the torque *without* gravity). False (the default: MuJoCo, the CAN motors): a command is the
    whole joint torque and whoever commands must compensate gravity. Everything above ``hal`` that
    puts ``g(q)`` into a command (the control law, the safety filter's hold, homing, teaching) and
    the episode's effort term read it from here.
    """

    compensates_gravity: bool = False

    def __init__(self, info: BackendInfo) -> None:
        self.info = info
        self.state = Lifecycle.UNCONFIGURED
        self.error_reason: str | None = None

    def _require(self, *allowed: Lifecycle, action: str) -> None:
        if self.state not in allowed:
            raise LifecycleError(f"{self.info.name}: cannot {action} while {self.state.value}; "
                                 f"expected {' or '.join(s.value for s in allowed)}")

    def configure(self) -> None:
        """Prepare the backend (open connections, load models)."""
        self._require(Lifecycle.UNCONFIGURED, Lifecycle.INACTIVE, Lifecycle.ERROR, action="configure")
        self._on_configure()
        self.error_reason = None
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Start exchanging state and commands."""
        self._require(Lifecycle.INACTIVE, action="activate")
        self._on_activate()
        self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """Stop commanding (the backend holds zero torque)."""
        self._require(Lifecycle.ACTIVE, action="deactivate")
        self._on_deactivate()
        self.state = Lifecycle.INACTIVE

    def error(self, reason: str) -> None:
        """Enter ``ERROR`` with ``reason``; commands stop."""
        self.error_reason = reason
        self._on_error(reason)
        self.state = Lifecycle.ERROR

    def read(self) -> JointState:
        """The latest joint state."""
        self._require(Lifecycle.ACTIVE, action="read")
        return self._read()

    def write(self, tau: ArrayLike) -> None:
        """Command joint torques ``tau`` (shape ``(n_joints,)``, finite)."""
        self._require(Lifecycle.ACTIVE, action="write")
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.info.n_joints,):
            raise ValueError(f"tau: expected shape ({self.info.n_joints},), got {tau.shape}")
        self._write(tau)

    def statistics(self) -> dict:
        """What the backend measured of its link (counts, latencies); empty where there is no link."""
        return {}

    def _on_configure(self) -> None:
        """Hook for ``configure``."""

    def _on_activate(self) -> None:
        """Hook for ``activate``."""

    def _on_deactivate(self) -> None:
        """Hook for ``deactivate``."""

    def _on_error(self, reason: str) -> None:
        """Hook for ``error``."""

    @abstractmethod
    def _read(self) -> JointState:
        """Backend-specific read."""

    @abstractmethod
    def _write(self, tau: NDArray[np.float64]) -> None:
        """Backend-specific write of a validated command."""
