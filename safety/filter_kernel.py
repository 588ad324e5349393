"""The safety filter's per-tick arithmetic, compiled (numba, nopython, ``cache=True``), with its
numpy reference.

``SafetyFilter`` (``safety.filter``) keeps the decisions that happen rarely in Python (events,
mode changes, the watchdog's counter) and hands the arithmetic of every tick to two kernels:

- ``check_state(q, dq, soft_lower, soft_upper, velocity_limit) -> flags``: ``STATE_NONFINITE``
  (NaN/inf in ``q`` or ``dq``), ``STATE_POSITION`` (a joint inside a soft zone),
  ``STATE_VELOCITY`` (a joint above its speed limit);
- ``command(mode, tau, hold, dq, damping_gain, torque_limit, offset, last_offset, last, max_step,
  target, clipped, out) -> (flags, largest)``: the mode's target (``tau``; ``hold - K_d dq`` in
  damping; zero), brought within the torque limits by scaling its part beyond ``hold`` as a whole,
  then within one rate step of ``last`` by scaling the whole change. Writes the target, the
  saturated target and the output; ``flags`` has ``CMD_TORQUE_LIMIT`` when saturation changed the
  target, ``CMD_TORQUE_RATE`` when the rate step did; ``largest`` is the largest change asked.
  ``offset`` is the torque the robot adds to this command itself (its gravity compensation; zero
  for a robot that adds nothing), ``last_offset`` what it added to ``last``: both limits apply to
  the joint torque, command plus offset, and the outputs are commands again (offset removed). The
  zero-torque mode commands zero and ignores the offsets (the robot's own torque stays its own).

``reference_check_state`` and ``reference_command`` (the mode's target, then ``bound_command``)
are the same in numpy, the reference the tests hold the kernels to. Both kernels have explicit signatures: they compile or load from
the cache at import, never inside the loop.
"""

from __future__ import annotations

import math
import time

import numba as nb
import numpy as np
from numpy.typing import NDArray

_t0 = time.perf_counter()

NORMAL, DAMPING, ZERO_TORQUE = 0, 1, 2
STATE_NONFINITE, STATE_POSITION, STATE_VELOCITY = 1, 2, 4
CMD_TORQUE_LIMIT, CMD_TORQUE_RATE = 1, 2
_MAX = float(np.finfo(np.float64).max)

_V = nb.float64[:]
_R = nb.types.Array(nb.float64, 1, "A", readonly=True)


@nb.njit(nb.int64(_R, _R, _R, _R, _R), cache=True, nogil=True)
def check_state(q: NDArray, dq: NDArray, soft_lower: NDArray, soft_upper: NDArray, velocity_limit: NDArray) -> int:
    """Flags of a state sample (module docstring); position and speed are only checked when finite."""
    n = q.shape[0]
    for i in range(n):
        if not (math.isfinite(q[i]) and math.isfinite(dq[i])):
            return STATE_NONFINITE
    flags = 0
    for i in range(n):
        if q[i] < soft_lower[i] or q[i] > soft_upper[i]:
            flags |= STATE_POSITION
        if abs(dq[i]) > velocity_limit[i]:
            flags |= STATE_VELOCITY
    return flags


@nb.njit(nb.boolean(_R), cache=True, nogil=True)
def all_finite(a: NDArray) -> bool:
    """Whether every entry of ``a`` is finite (``np.isfinite(a).all()`` without its temporaries)."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


def reference_check_state(q: NDArray, dq: NDArray, soft_lower: NDArray, soft_upper: NDArray,
                          velocity_limit: NDArray) -> int:
    """``check_state`` in numpy."""
    if not (np.isfinite(q).all() and np.isfinite(dq).all()):
        return STATE_NONFINITE
    flags = STATE_POSITION if ((q < soft_lower) | (q > soft_upper)).any() else 0
    return flags | (STATE_VELOCITY if (np.abs(dq) > velocity_limit).any() else 0)


@nb.njit(nb.float64(nb.float64), cache=True, nogil=True)
def _finite(v: float) -> float:
    """``np.nan_to_num`` of one value."""
    if v != v:
        return 0.0
    if v == math.inf:
        return _MAX
    if v == -math.inf:
        return -_MAX
    return v


@nb.njit(nb.float64(nb.float64), cache=True, nogil=True)
def _finite_or_zero(v: float) -> float:
    return v if math.isfinite(v) else 0.0


@nb.njit(nb.types.Tuple((nb.int64, nb.float64))(nb.int64, _R, _R, _R, _R, _R, _R, _R, _R, nb.float64, _V, _V, _V),
         cache=True, nogil=True)
def command(mode: int, tau: NDArray, hold: NDArray, dq: NDArray, damping_gain: NDArray, torque_limit: NDArray,
            offset: NDArray, last_offset: NDArray, last: NDArray, max_step: float, target: NDArray, clipped: NDArray,
            out: NDArray) -> tuple[int, float]:
    """The safe command of one tick (module docstring). A NaN/inf entry of ``hold`` counts as zero;
    ``dq`` must be finite (the filter zeroes a non-finite state's speeds) and so must ``tau`` in
    ``NORMAL`` (a non-finite command switches the filter to damping first), and the offsets."""
    n = tau.shape[0]
    robot = mode != ZERO_TORQUE  # whether the offsets count
    within = True
    for i in range(n):
        if mode == DAMPING:
            t = _finite(_finite_or_zero(hold[i]) - damping_gain[i] * dq[i])
        elif mode == ZERO_TORQUE:
            t = 0.0
        else:
            t = tau[i]
        target[i] = t
        o = offset[i] if robot else 0.0
        if not abs(t + o) <= torque_limit[i]:
            within = False
    flags = 0
    if within:
        for i in range(n):
            clipped[i] = target[i]
    else:
        flags |= CMD_TORQUE_LIMIT
        room = math.inf
        for i in range(n):
            lim = torque_limit[i]
            o = offset[i] if robot else 0.0
            h = min(max(_finite_or_zero(hold[i]) + o, -lim), lim)
            extra = target[i] + o - h
            if extra > 0:
                r = (lim - h) / extra
            elif extra < 0:
                r = (-lim - h) / extra
            else:
                r = math.inf
            if r < room:
                room = r
        scale = min(max(room, 0.0), 1.0)
        for i in range(n):
            lim = torque_limit[i]
            o = offset[i] if robot else 0.0
            h = min(max(_finite_or_zero(hold[i]) + o, -lim), lim)
            clipped[i] = min(max(h + scale * (target[i] + o - h), -lim), lim) - o
    largest = 0.0
    for i in range(n):
        o, lo = (offset[i], last_offset[i]) if robot else (0.0, 0.0)
        d = abs((clipped[i] + o) - (last[i] + lo))
        if d > largest:
            largest = d
    if largest > max_step:
        flags |= CMD_TORQUE_RATE
        ratio = max_step / largest
        for i in range(n):
            o, lo = (offset[i], last_offset[i]) if robot else (0.0, 0.0)
            out[i] = (last[i] + lo) + ((clipped[i] + o) - (last[i] + lo)) * ratio - o
    else:
        for i in range(n):
            out[i] = clipped[i]
    return flags, largest


def bound_command(target: NDArray[np.float64], hold: NDArray[np.float64], last: NDArray[np.float64],
                  limit: NDArray[np.float64], step: float) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """The limit arithmetic in numpy, on well-formed float arrays of one shape: ``target`` within
    the torque ``limit`` (the part beyond ``hold`` scaled as a whole, keeping the commanded
    wrench's direction, then each joint clipped as a backstop), then the change from ``last``
    scaled as a whole to at most ``step`` on any joint. Returns ``(command, saturated target,
    largest change before rate limiting)``; ``saturated is target`` when no torque limit was hit."""
    clipped = target
    if not (np.abs(target) <= limit).all():
        hold = np.clip(hold, -limit, limit)
        extra = target - hold
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            room = np.where(extra > 0, (limit - hold) / extra, np.where(extra < 0, (-limit - hold) / extra, np.inf))
        scale = float(np.clip(np.min(room), 0.0, 1.0))
        clipped = np.clip(hold + scale * extra, -limit, limit)
    delta = clipped - last
    largest = float(np.abs(delta).max())
    # scale the whole change, so the command keeps its direction while it ramps
    command = last + delta * (step / largest) if largest > step else clipped
    return command, clipped, largest


def reference_command(mode: int, tau: NDArray, hold: NDArray, dq: NDArray, damping_gain: NDArray,
                      torque_limit: NDArray, offset: NDArray, last_offset: NDArray, last: NDArray, max_step: float,
                      target: NDArray, clipped: NDArray, out: NDArray) -> tuple[int, float]:
    """``command`` in numpy: the mode's target, then ``bound_command`` on the joint torque (command
    plus ``offset``; the zero-torque mode without offsets), the offset removed again."""
    if not np.isfinite(hold).all():
        hold = np.nan_to_num(hold, nan=0.0, posinf=0.0, neginf=0.0)
    if mode == DAMPING:
        with np.errstate(over="ignore", invalid="ignore"):  # absurd speeds saturate at the clip below
            target[:] = np.nan_to_num(hold - damping_gain * dq)
    elif mode == ZERO_TORQUE:
        target[:] = 0.0
    else:
        target[:] = tau
    if mode == ZERO_TORQUE:
        offset = last_offset = np.zeros_like(target)
    joint = target + offset
    command_, clipped_, largest = bound_command(joint, hold + offset, last + last_offset, torque_limit, max_step)
    clipped[:] = clipped_ - offset
    out[:] = command_ - offset
    return (CMD_TORQUE_LIMIT if clipped_ is not joint else 0) | (CMD_TORQUE_RATE if largest > max_step else 0), largest


compile_seconds = time.perf_counter() - _t0
