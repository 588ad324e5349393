"""The stability monitor: in free space, under the law's own command, the Lyapunov function of
the running parameter set (thesis 2.3.2) must not rise by more than a tolerance per tick."""

from __future__ import annotations

from safety.events import SafetyEvent


class StabilityMonitor:
    """Watches ``V`` tick by tick; a rise above ``tolerance`` (J) in free space is an event."""

    def __init__(self, tolerance: float) -> None:
        if not tolerance >= 0:
            raise ValueError(f"tolerance: expected a non-negative number (J), got {tolerance!r}")
        self.tolerance = tolerance
        self.events: list[SafetyEvent] = []
        self.breaches = 0
        self._previous: float | None = None

    def reset(self) -> None:
        """Forget the previous value (a new parameter set or episode)."""
        self._previous = None

    def update(self, t: float, tick: int, V: float, checkable: bool) -> bool:
        """Record ``V``; ``checkable`` is false in contact or when the filter changed the command.
        Returns whether this tick was a breach."""
        previous, self._previous = self._previous, (V if checkable else None)
        if previous is None or not checkable:
            return False
        if V - previous > self.tolerance:
            self.breaches += 1
            self.events.append(SafetyEvent(t, tick, "lyapunov_increase", {"V_previous": previous, "V": V}))
            return True
        return False
