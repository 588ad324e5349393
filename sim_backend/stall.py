"""A stalled simulator thread, injected: the OS not scheduling it for a while, as on a loaded
machine (``MotorBoard.stall``, the sim driver's ``stall`` op). Frames and commands wait where they
are (on the bus, in the subscriber's queue); none is lost."""

from __future__ import annotations

import time

MAX_STALL_S = 10.0  # the longest stall asked for (a finite one beyond about 9.2e9 s overflows time.sleep)


class Stall:
    """The stall a thread serves before it takes its next frame or command."""

    def __init__(self) -> None:
        self._until = 0.0

    def start(self, seconds: float) -> float:
        """Stall for ``seconds`` from now (returned as a float); a ValueError for a duration that is
        not a number of seconds in [0, ``MAX_STALL_S``]."""
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0 <= seconds <= MAX_STALL_S:
            raise ValueError(f"seconds: expected a number of seconds in [0, {MAX_STALL_S}], got {str(seconds)[:40]}")
        self._until = time.monotonic() + float(seconds)
        return float(seconds)

    def serve(self) -> None:
        """Sleep out what is left of the stall (nothing when there is none)."""
        if (left := self._until - time.monotonic()) > 0:
            time.sleep(left)
