"""The simulated CAN rig: ``civic``'s CAN backend on python-can virtual buses with the simulated MIT
motor board (``sim_backend.can_board``: the firmware's decode, MuJoCo behind the buses) answering.
``hal.registry`` builds it for kind ``can`` when the robot file's buses are all ``virtual``
(``hal.can_backend.simulated``); the hardware backend in ``hal`` knows nothing of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

import sim_backend
from hal.backend import Lifecycle
from hal.can_backend import CanBackend
from hal.can_settings import CanSettings, parse_can_settings
from hal.mit_protocol import ENTER_MOTOR_MODE
from robots import RobotConfig, RobotLimits
from sim_backend.can_board import BoardMotor, MotorBoard
from tasks import TaskSpec

BOARD_STALL_S = 30.0  # lockstep: how long the simulated board may take to handle a round


class SimulatedCanBackend(CanBackend):
    """A ``CanBackend`` on virtual buses with the simulated motor board ``board`` answering
    (``sim_backend.can_board``); ``reset(context)`` puts the board's scene at the task's start,
    ``set_context(context)`` only sets the friction (``hal.SimulatedScene``, ``gateway.rollout.ContextScene``).

    ``lockstep``: the board steps its physics once per command round, so time is the count of
    fresh samples times the period, and the host waits for the board to have handled every frame
    it sent (``MotorBoard.wait_seen``) before taking the replies: whatever has not answered then
    never will, so a silent motor costs no timeout and a stalled simulator thread (a loaded
    machine) no stale sample. The reply timeout of the robot file is for a real bus. ``reset`` and
    ``set_context`` wait the same way first, so a command still in flight (the last one of a homing,
    the board's thread not yet scheduled) steps the scene it was meant for, never the next one."""

    lockstep = True

    def __init__(self, settings: CanSettings, limits: RobotLimits, joint_names: Sequence[str], board: MotorBoard,
                 name: str = "can:sim") -> None:
        super().__init__(settings, limits, joint_names, name)
        self.board = board

    def reset(self, context: float) -> None:
        """Friction ``context``, the task's start pose; while active the motors are polled (a
        frame they all answer) so the next read is the new scene."""
        self._board_settled()
        self.board.reset(context)
        if self.state is Lifecycle.ACTIVE:
            self._special_round(ENTER_MOTOR_MODE, self._patient_s)

    def _board_settled(self) -> None:
        """Wait until the board has handled every frame sent (each reply it will send is on the bus)."""
        if not self.board.wait_seen(self._frames_sent, BOARD_STALL_S):
            raise TimeoutError(f"{self.info.name}: the simulated board did not take its frames within {BOARD_STALL_S} s")

    def _collect(self, which: NDArray[np.bool_], timeout_s: float) -> NDArray[np.bool_]:
        self._board_settled()
        return super()._collect(which, 0.0)

    def set_context(self, context: float) -> None:
        """Friction ``context`` from now on, the robot where it is (an episode after homing)."""
        self._board_settled()
        self.board.set_context(context)

    def close(self) -> None:
        """Shut the buses and stop the board."""
        super().close()
        self.board.stop()


def board_motors(settings: CanSettings, joint_names: Sequence[str]) -> tuple[BoardMotor, ...]:
    """The simulated board's motors as built per ``settings`` (the robot file describes the hardware)."""
    return tuple(BoardMotor(joint=list(joint_names).index(m.joint), channel=m.bus, motor_id=m.motor_id,
                            p=m.ranges.p, v=m.ranges.v, kp=m.ranges.kp, kd=m.ranges.kd, t=m.ranges.t,
                            direction=m.direction, gear_ratio=m.gear_ratio, zero_angle=m.zero_offset,
                            reply_length=m.reply_length) for m in settings.motors)


def from_robot(robot: RobotConfig, task: str | TaskSpec, **options: Any) -> SimulatedCanBackend:
    """The simulated rig of ``robot``'s ``[backends.can]`` table on a new MuJoCo scene of ``task``
    (``hal.registry``'s simulated factory of kind ``can``); ``options`` go to ``sim_backend.make``."""
    settings = parse_can_settings(robot.backend_table("can"), robot.joint_names, str(robot.path))
    env = sim_backend.make(task, robot, **options)
    board = MotorBoard(env, board_motors(settings, env.joint_names), master_id=settings.master_id)
    board.start()
    return SimulatedCanBackend(settings, robot.limits, robot.joint_names, board, name=f"can:sim:{robot.name}")
