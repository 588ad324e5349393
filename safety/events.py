"""Safety events: every trip is recorded with its time, kind and values."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum


class SafetyMode(Enum):
    """What the filter lets through: the controller's command, a damping command, or zero torque."""

    NORMAL = "normal"
    DAMPING = "damping"
    ZERO_TORQUE = "zero_torque"


@dataclass(frozen=True)
class SafetyEvent:
    """One trip: time ``t`` (s, backend clock), ``tick``, ``kind`` (e.g. ``torque_limit``,
    ``stale_state``), and the values that tripped it."""

    t: float
    tick: int
    kind: str
    values: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"t": self.t, "tick": self.tick, "kind": self.kind, "values": self.values}
