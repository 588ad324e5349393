"""Simulated operators the session tests share."""

from __future__ import annotations

from learner.operator import SimulatedOperator


class EstopOnce(SimulatedOperator):
    """A simulated operator who presses the e-stop at the first mount prompt, then recovers."""

    pressed = False

    def mount(self, prompt):
        if not self.pressed:
            self.pressed = True
            return "estop"
        return super().mount(prompt)
