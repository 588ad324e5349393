"""A controller demo: one IMOGIC reach on the Panda, integrated with Pinocchio's ABA.

The tool starts laterally away from the goal; the closed loop (gravity compensated) runs at
1 kHz for ``duration`` seconds with semi-implicit Euler steps; the result is what a user
checks first: the final error, the peak torque and the energy that was never gained.
"""

from __future__ import annotations

import numpy as np

from rt_controller.panda_model import PANDA_READY_Q, PandaModel
from rt_controller.params import ParamSpace
from rt_controller.torque_law import CartesianImogicLaw, Goal
from rt_controller import imogic


def run_reach_demo(duration: float = 2.0, dt: float = 1e-3, offset=(0.1, 0.08, -0.12), seed: int = 0) -> dict:
    """Reach a goal ``offset`` (m) from the ready pose with a random stable IMOGIC controller."""
    if not (duration > 0 and dt > 0):
        raise ValueError(f"duration, dt: expected positive numbers, got {duration}, {dt}")
    model = PandaModel()
    start = model.tool_pose(PANDA_READY_Q)
    goal = Goal(start.translation + np.asarray(offset, dtype=float), start.rotation)
    law = CartesianImogicLaw(goal, compensation="gravity")
    space = ParamSpace(3, 2, stiffness_ref=[150.0, 60.0, 60.0], damping_ref=[30.0, 2.0, 2.0], length_ref=1e-3,
                       attractor_scale=0.05)
    theta = space.to_theta(np.random.default_rng(seed).normal(scale=0.3, size=space.size))
    q, dq = PANDA_READY_Q.copy(), np.zeros(7)
    energy0 = None
    peak_torque = 0.0
    stiffness_norms = []
    for _ in range(int(round(duration / dt))):
        kin = model.update(q, dq)
        tau = law.torque(theta, kin, dq)
        energy = model.kinetic_energy(q, dq) + law.storage(theta, kin)
        energy0 = energy if energy0 is None else energy0
        peak_torque = max(peak_torque, float(np.abs(tau - kin.gravity).max()))
        stiffness_norms.append(float(np.linalg.norm(imogic.stiffness(theta, law.state(kin)[0]), 2)))
        dq = dq + dt * model.forward_dynamics(q, dq, tau)
        q = q + dt * dq
    kin = model.update(q, dq)
    x, _ = law.state(kin)
    return {
        "initial_distance_m": float(np.linalg.norm(offset)),
        "final_distance_m": float(np.linalg.norm(x)),
        "final_speed_m_s": float(np.linalg.norm(kin.twist[:3])),
        "peak_torque_nm": peak_torque,
        "initial_energy_j": float(energy0),
        "final_energy_j": float(model.kinetic_energy(q, dq) + law.storage(theta, kin)),
        "stiffness_norm_start": stiffness_norms[0],
        "stiffness_norm_end": stiffness_norms[-1],
        "duration_s": duration,
    }
