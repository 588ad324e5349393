"""Controllers the loop runs: a parameter set ``theta`` and a torque law, from a ``JointState``.

Both hold the running ``ImogicParams``; ``set_params`` swaps it between ticks (the gateway
validates a new set with ``safety`` before it gets here). Every per-tick quantity (torque,
stiffness, Lyapunov function) comes from the compiled kernels of ``rt_controller.kernels``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from hal.backend import JointState
from rt_controller import kernels
from rt_controller.panda_model import PandaModel, TickKinematics
from rt_controller.params import ImogicParams
from rt_controller.torque_law import CartesianGains, CartesianImogicLaw, Compensation, Goal, JointImogicLaw


class Controller(Protocol):
    """What the loop needs of a controller."""

    theta: ImogicParams
    dim: int

    def torque(self, state: JointState) -> NDArray[np.float64]:
        """Joint torques for ``state``."""

    def hold_torque(self) -> NDArray[np.float64]:
        """The command that holds the robot against gravity at the state of the last ``torque`` call:
        ``g(q)``, or zero where the robot compensates gravity itself (``hal.Backend.compensates_gravity``)."""

    def stiffness(self, state: JointState) -> NDArray[np.float64]:
        """The state-varying stiffness ``S_bar`` at ``state`` (thesis Fig. 4.4)."""

    def stiffness_norm(self, state: JointState) -> float:
        """``||S_bar||_2`` at ``state``: the stiffness trace's value (thesis Fig. 4.4)."""

    def lyapunov(self, state: JointState) -> float:
        """The storage function of the closed loop at ``state`` (thesis 2.3.2)."""

    def set_params(self, theta: ImogicParams) -> None:
        """Run ``theta`` from the next tick."""


def _check_dim(theta: ImogicParams, dim: int) -> ImogicParams:
    if theta.dim != dim:
        raise ValueError(f"theta: expected state dimension {dim}, got {theta.dim}")
    return theta


class JointImogicController:
    """IMOGIC on the joints (the planar task), ``tau = f(q - goal, dq)``; ``mass`` (kg) for ``lyapunov``."""

    def __init__(self, theta: ImogicParams, goal: NDArray[np.float64], mass: float = 1.0) -> None:
        self.law = JointImogicLaw(goal)
        self.dim = self.law.goal.shape[0]
        self.theta = _check_dim(theta, self.dim)
        self.mass = mass
        self._zero = np.zeros(self.dim)
        self._weights = np.empty(self.theta.S.shape[0])

    def torque(self, state: JointState) -> NDArray[np.float64]:
        return self.law.torque(self.theta, state.q, state.dq)

    def hold_torque(self) -> NDArray[np.float64]:
        return self._zero

    def stiffness(self, state: JointState) -> NDArray[np.float64]:
        theta = self.theta
        S_bar = np.empty((self.dim, self.dim))
        kernels.imogic_stiffness(theta.S, theta.Sx_attractor, theta.l, state.q - self.law.goal, self._weights, S_bar)
        return S_bar

    def stiffness_norm(self, state: JointState) -> float:
        theta = self.theta
        return kernels.imogic_stiffness_norm(theta.S, theta.Sx_attractor, theta.l, state.q - self.law.goal, self._weights)

    def lyapunov(self, state: JointState) -> float:
        theta = self.theta
        V = kernels.imogic_potential(theta.S, theta.Sx_attractor, theta.l, state.q - self.law.goal)
        return V + 0.5 * self.mass * float(state.dq @ state.dq)

    def set_params(self, theta: ImogicParams) -> None:
        self.theta = _check_dim(theta, self.dim)
        if self._weights.shape[0] < theta.S.shape[0]:
            self._weights = np.empty(theta.S.shape[0])


class CartesianImogicController:
    """Operational-space IMOGIC on the Panda (``rt_controller.torque_law.CartesianImogicLaw``).

    The model terms of a state are computed once (``PandaModel.current``): ``torque``,
    ``stiffness``, ``lyapunov`` and ``tool_position`` for that same tick share them.
    ``robot_compensates_gravity`` (the backend's ``compensates_gravity``): the robot adds ``g(q)`` to
    every command, so the torque leaves it out and the hold torque is zero.
    """

    def __init__(self, theta: ImogicParams, goal: Goal, model: PandaModel | None = None,
                 gains: CartesianGains = CartesianGains(), compensation: Compensation = "nle",
                 robot_compensates_gravity: bool = False) -> None:
        self.model = model or PandaModel()
        self.law = CartesianImogicLaw(goal, gains, compensation, robot_compensates_gravity)
        self.robot_compensates_gravity = self.law.robot_compensates_gravity
        self.dim = 3
        self.theta = _check_dim(theta, 3)
        self._hold = np.zeros(self.model.nq)
        self._weights = np.empty(self.theta.S.shape[0])

    def kinematics(self, state: JointState) -> TickKinematics:
        """The model terms at ``state``, computed once per state (``PandaModel.current``)."""
        return self.model.current(state.q, state.dq)

    def torque(self, state: JointState) -> NDArray[np.float64]:
        kin = self.kinematics(state)
        if not self.robot_compensates_gravity:
            self._hold = kin.gravity
        return self.law.torque(self.theta, kin, state.dq)

    def hold_torque(self) -> NDArray[np.float64]:
        return self._hold

    def tool_position(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """The tool frame's position at ``q`` (from this tick's model terms when ``q`` is theirs)."""
        return self.model.tool_position(q)

    def _x(self, state: JointState) -> NDArray[np.float64]:
        goal = self.law.goal
        return goal.rotation.T @ (self.kinematics(state).position - goal.position)

    def stiffness(self, state: JointState) -> NDArray[np.float64]:
        theta = self.theta
        S_bar = np.empty((3, 3))
        kernels.imogic_stiffness(theta.S, theta.Sx_attractor, theta.l, self._x(state), self._weights, S_bar)
        return S_bar

    def stiffness_norm(self, state: JointState) -> float:
        theta = self.theta
        return kernels.imogic_stiffness_norm(theta.S, theta.Sx_attractor, theta.l, self._x(state), self._weights)

    def lyapunov(self, state: JointState) -> float:
        kin = self.kinematics(state)
        return 0.5 * kernels.upper_quadratic(kin.mass_upper, state.dq) + self.law.storage(self.theta, kin)

    def set_params(self, theta: ImogicParams) -> None:
        self.theta = _check_dim(theta, 3)
        if self._weights.shape[0] < theta.S.shape[0]:
            self._weights = np.empty(theta.S.shape[0])


def fixed_gain_params(stiffness: float, mass: float, dim: int, damping_ratio: float = 1.0) -> ImogicParams:
    """A fixed-gain impedance as IMOGIC with K = 0: ``S^0 = k I``, ``D^0 = 2 zeta sqrt(k m) I``."""
    if not (np.isfinite(stiffness) and stiffness > 0):
        raise ValueError(f"stiffness: expected a positive finite number (N/m), got {stiffness!r}")
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass: expected a positive finite number (kg), got {mass!r}")
    eye = np.eye(dim)
    return ImogicParams(S=[stiffness * eye], D=[2.0 * damping_ratio * np.sqrt(stiffness * mass) * eye],
                        x=np.zeros((0, dim)), l=np.zeros(0))
