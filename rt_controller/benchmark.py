"""``civic bench tick``: per-tick compute of the Panda torque law beside a bare reference.

One tick is ``PandaModel.update`` (one ``computeAllTerms`` plus the tool frame) and
``CartesianImogicLaw.torque`` (the compiled kernel) with K state-dependent components. The
reference, timed in the same process on the same states, is one ``computeAllTerms``, the tool
frame's pose and Jacobian, and a plain Cartesian PD on position and orientation plus ``nle``.
The numpy reference implementation of the law (``reference_torque``) is timed beside them at
the headline K. Timings are medians and 99th percentiles over many ticks, with the garbage
collector off as in the loop; the kernels were compiled (or loaded from numba's cache) at
import, ``kernel_load_s``.

``robot_compensates_gravity`` times the same ticks with the robot adding g(q) itself
(``hal.Backend.compensates_gravity``): the law's kernel with its flag, and the loop's compute
(model update, law, safety filter) with and without the filter deciding on command + g(q).
"""

from __future__ import annotations

import gc
import time
from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin

from hal.backend import JointState
from robots import load_robot
from rt_controller import kernels
from rt_controller.panda_model import PANDA_READY_Q, PandaModel
from rt_controller.params import ParamSpace
from rt_controller.torque_law import CartesianImogicLaw, Goal
from safety import SafetyFilter


@dataclass(frozen=True)
class TickTiming:
    """Per-tick compute of one configuration, microseconds."""

    n_components: int
    median_us: float
    p99_us: float


def _percentiles(samples_ns: np.ndarray) -> tuple[float, float]:
    median, p99 = np.percentile(samples_ns, [50, 99]) / 1e3
    return float(median), float(p99)


def _states(model: PandaModel, n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """A smooth joint trajectory around the ready pose, so every tick sees a new state."""
    t = np.arange(n)[:, None] * 1e-3
    amplitude, freq = rng.uniform(0.05, 0.2, 7), rng.uniform(0.2, 1.0, 7)
    q = PANDA_READY_Q + amplitude * np.sin(2 * np.pi * freq * t)
    dq = amplitude * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t)
    return list(zip(q, dq))


def _reference_tick(model: PandaModel, goal: Goal, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """computeAllTerms + tool pose and Jacobian + a plain Cartesian PD with nle."""
    pin.computeAllTerms(model.model, model.data, q, dq)
    pin.updateFramePlacement(model.model, model.data, model.tool_frame_id)
    J = pin.getFrameJacobian(model.model, model.data, model.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
    pose = model.data.oMf[model.tool_frame_id]
    twist = J @ dq
    error = np.concatenate((pose.translation - goal.position, goal.rotation @ pin.log3(goal.rotation.T @ pose.rotation)))
    wrench = -np.array([300.0, 300.0, 300.0, 30.0, 30.0, 30.0]) * error - np.array([35.0, 35.0, 35.0, 2.0, 2.0, 2.0]) * twist
    return J.T @ wrench + model.data.nle


def _time_ticks(step, states) -> np.ndarray:
    samples = np.empty(len(states), dtype=np.int64)
    clock = time.perf_counter_ns
    for i, (q, dq) in enumerate(states):
        t0 = clock()
        step(q, dq)
        samples[i] = clock() - t0
    return samples


def run_tick_benchmark(ticks: int = 20000, components: tuple[int, ...] = (1, 2, 3, 4), seed: int = 0) -> dict:
    """Median and p99 per-tick compute for each K, the reference's, and their ratio at K = 2."""
    if ticks < 100:
        raise ValueError(f"ticks: expected at least 100, got {ticks}")
    rng = np.random.default_rng(seed)
    model = PandaModel()
    pose = model.tool_pose(PANDA_READY_Q)
    goal = Goal(pose.translation + np.array([0.05, -0.03, -0.1]), pose.rotation)
    law = CartesianImogicLaw(goal)
    states = _states(model, ticks, rng)
    thetas = {
        K: ParamSpace(3, K, stiffness_ref=300.0, damping_ref=35.0, length_ref=1e-3, attractor_scale=0.05).to_theta(
            rng.normal(scale=0.3, size=ParamSpace(3, K).size))
        for K in components
    }
    gc_was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        warm = states[: min(1000, ticks)]
        _time_ticks(lambda q, dq: _reference_tick(model, goal, q, dq), warm)
        reference = _percentiles(_time_ticks(lambda q, dq: _reference_tick(model, goal, q, dq), states))
        timings = []
        for K, theta in thetas.items():
            def tick(q, dq, theta=theta):
                return law.torque(theta, model.update(q, dq), dq)
            _time_ticks(tick, warm)
            timings.append(TickTiming(K, *_percentiles(_time_ticks(tick, states))))
        theta = thetas[2 if 2 in thetas else components[0]]

        def numpy_tick(q, dq):
            return law.reference_torque(theta, model.update(q, dq), dq)
        _time_ticks(numpy_tick, warm)
        numpy_reference = _percentiles(_time_ticks(numpy_tick, states))
        gravity_mode = _gravity_mode_timings(model, goal, theta, states, warm)
    finally:
        if gc_was_enabled:
            gc.enable()
    headline = next((t for t in timings if t.n_components == 2), timings[0])
    return {
        "benchmark": "tick",
        "ticks": ticks,
        "n_components": headline.n_components,
        "tick_median_us": headline.median_us,
        "tick_p99_us": headline.p99_us,
        "reference_median_us": reference[0],
        "reference_p99_us": reference[1],
        "ratio": headline.median_us / reference[0],
        "numpy_law_median_us": numpy_reference[0],
        "numpy_law_p99_us": numpy_reference[1],
        "kernel_load_s": kernels.compile_seconds,
        "components": [asdict(t) | {"ratio": t.median_us / reference[0]} for t in timings],
        "robot_compensates_gravity": gravity_mode,
    }


def _gravity_mode_timings(model: PandaModel, goal: Goal, theta, states, warm) -> dict:
    """Median and p99 (us) of the law, and of the loop's compute (update, law, safety filter), with
    civic compensating gravity and with the robot compensating it (module docstring)."""
    limits = load_robot("panda").limits
    out: dict[str, dict[str, float]] = {}
    for name, robot in (("civic", False), ("robot", True)):
        law = CartesianImogicLaw(goal, robot_compensates_gravity=robot)

        def law_tick(q, dq, law=law):
            return law.torque(theta, model.update(q, dq), dq)
        _time_ticks(law_tick, warm)
        law_us = _percentiles(_time_ticks(law_tick, states))
        safety = SafetyFilter(limits, robot_torque=model.gravity if robot else None)
        seq = [0]

        def loop_tick(q, dq, law=law, safety=safety, robot=robot):
            kin = model.update(q, dq)
            tau = law.torque(theta, kin, dq)
            seq[0] += 1
            return safety.filter(tau, JointState(seq[0] * 1e-3, q, dq, q, seq[0]), hold=None if robot else kin.gravity)
        for timed in (warm, states):  # a fresh run each time: the watchdog's memory starts again
            safety.reset(np.zeros(7) if robot else model.gravity(timed[0][0]))
            seq[0] = 0
            samples = _time_ticks(loop_tick, timed)
        loop_us = _percentiles(samples)
        out[name] = {"law_median_us": law_us[0], "law_p99_us": law_us[1], "loop_compute_median_us": loop_us[0],
                     "loop_compute_p99_us": loop_us[1]}
    return out
