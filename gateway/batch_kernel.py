"""One tick of N episodes in one compiled call (numba, nopython, ``cache=True``): for each running
episode its measurement, controller, safety filter, stability monitor and reward, the arithmetic of
``gateway.rollout.EpisodeRunner.run`` on a MuJoCo scene, with the very kernels the single path runs
(``rt_controller.kernels``' laws, ``safety.filter_kernel``'s checks and command), so a batched
episode commands the same torques, bit for bit, as the episode run alone.

Per episode ``i`` the kernel, given the state read after its last command (``q``, ``dq``, ``t``,
``contact``):

1. ends it (``END_SAFETY``) if the filter has left its normal mode (the loop's ``until``);
2. measures it (``gateway.episode.Episode.observe``): a fragile part that reached its seat too
   fast ends it (``END_DAMAGED``, the speed in ``F[i, SPEED]``), seated ends it with success, the
   step limit ends it (``END_DONE``); else
3. computes the law's torque (joint IMOGIC, ``joint_torque``; or the Panda law from the model terms
   the caller copied in, ``cartesian_torque``), then the filter (``safety.filter.SafetyFilter.filter``:
   the state's limit checks, the workspace box, a non-finite command, the mode's target bounded by
   ``filter_kernel.command``), writing the command to send in ``out[i]``;
4. every ``monitor_every`` ticks the Lyapunov function (``StabilityMonitor``), every ``trace_every``
   the stiffness norm (thesis Fig. 4.4's trace), then the tick's reward (thesis 4.1, ``Episode.charge``).

What happened this tick is ``I[i, FLAGS]`` (``EV_*`` bits); the caller turns the rare flags into
``SafetyEvent`` s with the values of this tick's arrays, as the filter would. A torque-limit or
torque-rate trip is flagged only on the tick it begins (``SafetyFilter._trip``: one event while it
lasts), its ticks counted in ``I[i, TL_COUNT]``, ``I[i, TR_COUNT]``. Scalars per episode live in
the columns of ``I`` (integers) and ``F`` (floats) named below.

``joint_run`` runs a joint robot's ticks and steps (``sim_backend.batch_step.advance``) in one call
until an episode needs its caller: an event to record or an end.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from rt_controller import kernels
from safety import filter_kernel as fk
from sim_backend.batch_step import advance

# I columns
MODE, FAULT, FAULT_TICKS, FTICK, STEPS, SUCCESS, END, HAS_PREV, NTRACE, FLAGS, CAUSE = range(11)
TL_ACTIVE, TR_ACTIVE, TL_COUNT, TR_COUNT = range(11, 15)  # the torque-limit and torque-rate trips
N_INT = 15
# F columns
RETURN, PEAK, DIST, T0, INSERTION, START_DIST, V_PREV, LARGEST, V_BEFORE, AXIAL, AXIAL_T, SPEED = range(12)
N_FLOAT = 12
END_RUNNING, END_DONE, END_SAFETY, END_DAMAGED = 0, 1, 2, 3
# event flags of a tick, in the order the filter raises them
EV_NONFINITE_STATE, EV_POSITION, EV_VELOCITY, EV_WORKSPACE, EV_TOOL_FAILED = 1, 2, 4, 8, 16
EV_NONFINITE_COMMAND, EV_ZERO_TORQUE, EV_TORQUE_LIMIT, EV_TORQUE_RATE, EV_LYAPUNOV = 32, 64, 128, 256, 512
# fault and cause codes (I[:, FAULT], I[:, CAUSE]): -1 none
CAUSES = ("nonfinite_state", "position_limit", "velocity_limit", "workspace", "tool_position_failed",
          "nonfinite_command")
_FAULT_CAUSES = (0, 4, 5)  # the causes that are faults (damping, then zero torque)


@nb.njit(cache=True, nogil=True)
def _enter(I, i, cause, fault):
    """``SafetyFilter._enter`` on the mode: damping from normal, the first fault kept."""
    if fault and I[i, FAULT] < 0:
        I[i, FAULT] = cause
        I[i, FAULT_TICKS] = 0
    if I[i, MODE] == fk.NORMAL:
        I[i, MODE] = fk.DAMPING
        I[i, CAUSE] = cause


@nb.njit(cache=True, nogil=True)
def _observe(I, F, i, p, goal, to_goal, tol, t, max_steps, damage_speed):
    """``Episode.observe`` on the tool point ``p`` (``damage_speed``: the task's, ``inf`` for a part
    that is not fragile): True when the episode has ended."""
    d = goal.shape[0]
    axial, dist2 = 0.0, 0.0
    for r in range(d):
        e = 0.0
        for c in range(d):
            e += to_goal[r, c] * (p[c] - goal[c])
        dist2 += e * e
        if r == d - 1:
            axial = e
    F[i, DIST] = math.sqrt(dist2)
    if damage_speed < math.inf:
        if I[i, STEPS] > 0 and abs(axial) <= tol and t > F[i, AXIAL_T]:
            speed = abs(axial - F[i, AXIAL]) / (t - F[i, AXIAL_T])
            if speed > damage_speed:
                F[i, SPEED] = speed
                I[i, END] = END_DAMAGED
                return True
        F[i, AXIAL] = axial
        F[i, AXIAL_T] = t
    if I[i, STEPS] > 0 and abs(axial) <= tol and math.sqrt(max(dist2 - axial * axial, 0.0)) <= tol:
        I[i, SUCCESS] = 1
        F[i, INSERTION] = t - F[i, T0]
    if I[i, SUCCESS] == 1 or I[i, STEPS] >= max_steps:
        I[i, END] = END_DONE
        return True
    return False


@nb.njit(cache=True, nogil=True)
def _ends(I, F, i, p, goal, to_goal, tol, t, max_steps, damage_speed):
    """The loop's ``until`` (the filter has left its normal mode) then ``Episode.observe`` on the tool
    point ``p``: True when episode ``i`` ends at this state."""
    I[i, FLAGS] = 0
    if I[i, MODE] != fk.NORMAL:
        I[i, END] = END_SAFETY
        return True
    return _observe(I, F, i, p, goal, to_goal, tol, t, max_steps, damage_speed)


@nb.njit(cache=True, nogil=True)
def _filter(I, F, i, q, dq, tau, hold, p, soft_lower, soft_upper, velocity_limit, workspace, damping_gain,
            torque_limit, max_step, damping_ticks, zero, last, target, clipped, out):
    """``SafetyFilter.filter`` for a well-formed, fresh state (the batch's own), no robot torque."""
    I[i, FTICK] += 1
    flags = 0
    sflags = fk.check_state(q, dq, soft_lower, soft_upper, velocity_limit)
    n = q.shape[0]
    dq_used = np.empty(n)
    for j in range(n):
        dq_used[j] = dq[j]
    if sflags & fk.STATE_NONFINITE:
        flags |= EV_NONFINITE_STATE
        _enter(I, i, 0, True)
        for j in range(n):
            dq_used[j] = dq[j] if math.isfinite(dq[j]) else 0.0
    else:
        if sflags & fk.STATE_POSITION:
            flags |= EV_POSITION
            _enter(I, i, 1, False)
        if sflags & fk.STATE_VELOCITY:
            flags |= EV_VELOCITY
            _enter(I, i, 2, False)
        if workspace.shape[0] == 6:
            if not (math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2])):
                flags |= EV_TOOL_FAILED
                _enter(I, i, 4, True)
            else:
                for k in range(3):
                    if p[k] < workspace[k] or p[k] > workspace[3 + k]:
                        flags |= EV_WORKSPACE
                        _enter(I, i, 3, False)
                        break
    if not fk.all_finite(tau):
        flags |= EV_NONFINITE_COMMAND
        _enter(I, i, 5, True)
    if I[i, FAULT] >= 0:
        I[i, FAULT_TICKS] += 1
        if I[i, FAULT_TICKS] > damping_ticks and I[i, MODE] != fk.ZERO_TORQUE:
            I[i, MODE] = fk.ZERO_TORQUE
            flags |= EV_ZERO_TORQUE
    cflags, largest = fk.command(I[i, MODE], tau, hold, dq_used, damping_gain, torque_limit, zero, zero, last,
                                 max_step, target, clipped, out)
    if cflags & fk.CMD_TORQUE_LIMIT:
        flags |= EV_TORQUE_LIMIT
    if cflags & fk.CMD_TORQUE_RATE:
        flags |= EV_TORQUE_RATE
    F[i, LARGEST] = largest
    for j in range(n):
        last[j] = out[j]
    return flags


@nb.njit(cache=True, nogil=True)
def _track(I, i, flags):
    """The torque-limit and torque-rate trips' bookkeeping (``SafetyFilter._trip``): each tick counted,
    flagged only when it begins; the next tick without ends it."""
    for bit, active, count in ((EV_TORQUE_LIMIT, TL_ACTIVE, TL_COUNT), (EV_TORQUE_RATE, TR_ACTIVE, TR_COUNT)):
        if flags & bit:
            I[i, count] += 1
            if I[i, active]:
                flags &= ~bit
            I[i, active] = 1
        else:
            I[i, active] = 0
    return flags


@nb.njit(cache=True, nogil=True)
def _monitor(I, F, i, V, checkable, tolerance):
    """``StabilityMonitor.update``: True on a breach (its event's values: ``F[i, V_BEFORE]`` and
    ``F[i, V_PREV]``, the previous and this value)."""
    breach = I[i, HAS_PREV] == 1 and checkable and V - F[i, V_PREV] > tolerance
    F[i, V_BEFORE] = F[i, V_PREV]
    F[i, V_PREV] = V
    I[i, HAS_PREV] = 1 if checkable else 0
    return breach


@nb.njit(cache=True, nogil=True)
def _charge(I, F, i, tau_law, out, bias, alpha, beta, eps):
    """``Episode.charge``: thesis 4.1's reward of this tick's command."""
    n = tau_law.shape[0]
    action = tau_law if fk.all_finite(tau_law) else out
    s = 0.0
    for j in range(n):
        d = action[j] - bias[j]
        s += d * d
    effort = math.sqrt(s)
    dist = F[i, DIST]
    reward = -(alpha * dist + (beta * effort if dist <= eps else 0.0))
    I[i, STEPS] += 1
    F[i, RETURN] += reward
    F[i, PEAK] = max(F[i, PEAK], effort)


@nb.njit(cache=True, nogil=True)
def _same(a, b):
    for j in range(a.shape[0]):
        if a[j] != b[j]:
            return False
    return True


@nb.njit(cache=True, nogil=True)
def joint_tick(running, q, dq, t, contact, S, D, Sxa, l, goal, to_goal, mass, tol, max_steps, damage_speed, soft_lower,
               soft_upper,
               velocity_limit, damping_gain, torque_limit, max_step, damping_ticks, lyapunov_tolerance, monitor_every,
               trace_every, alpha, beta, eps, I, F, last, tau_law, target, clipped, out, trace, w):
    """One tick of the episodes ``running`` of a 'point' robot (joint-space IMOGIC, no gravity; the
    module docstring)."""
    n = q.shape[1]
    zero = np.zeros(n)
    no_box = np.empty(0)
    x = np.empty(n)
    for idx in range(running.shape[0]):
        i = running[idx]
        if _ends(I, F, i, q[i], goal, to_goal, tol, t[i], max_steps, damage_speed):
            continue
        kernels.joint_torque(S[i], D[i], Sxa[i], l[i], q[i], goal, dq[i], w, tau_law[i])
        flags = _filter(I, F, i, q[i], dq[i], tau_law[i], zero, no_box, soft_lower, soft_upper, velocity_limit, no_box,
                        damping_gain, torque_limit, max_step, damping_ticks, zero, last[i], target[i], clipped[i],
                        out[i])
        flags = _track(I, i, flags)
        tick = I[i, STEPS]
        for j in range(n):
            x[j] = q[i, j] - goal[j]
        if tick % monitor_every == 0:
            kinetic = 0.0
            for j in range(n):
                kinetic += dq[i, j] * dq[i, j]
            V = kernels.imogic_potential(S[i], Sxa[i], l[i], x) + 0.5 * mass * kinetic
            if _monitor(I, F, i, V, not contact[i] and _same(out[i], tau_law[i]), lyapunov_tolerance):
                flags |= EV_LYAPUNOV
        if tick % trace_every == 0:
            trace[i, I[i, NTRACE]] = kernels.imogic_stiffness_norm(S[i], Sxa[i], l[i], x, w)
            I[i, NTRACE] += 1
        _charge(I, F, i, tau_law[i], out[i], zero, alpha, beta, eps)
        I[i, FLAGS] = flags


@nb.njit(cache=True, nogil=True)
def cartesian_tick(running, q, dq, t, contact, S, D, Sxa, l, position, rotation, J, nle, g, mass_upper, goal_p,
                   goal_R, gains, joint_damping, to_goal, tol, max_steps, damage_speed, soft_lower, soft_upper, velocity_limit,
                   workspace, damping_gain, torque_limit, max_step, damping_ticks, lyapunov_tolerance, monitor_every,
                   trace_every, alpha, beta, eps, I, F, last, tau_law, target, clipped, out, trace, w):
    """One tick of the episodes ``running`` of a URDF robot under the Panda law, from the model terms
    of this tick's state (``position``, ``rotation``, ``J``, ``nle``, ``g``, ``mass_upper``: Pinocchio's,
    copied in by the caller; the module docstring). MuJoCo's robot adds no torque of its own."""
    n = q.shape[1]
    zero = np.zeros(n)
    x = np.empty(3)
    for idx in range(running.shape[0]):
        i = running[idx]
        if _ends(I, F, i, position[i], goal_p, to_goal, tol, t[i], max_steps, damage_speed):
            continue
        kernels.cartesian_torque(S[i], D[i], Sxa[i], l[i], position[i], rotation[i], J[i], dq[i], nle[i], g[i], False,
                                 goal_p, goal_R, gains, joint_damping, w, tau_law[i])
        flags = _filter(I, F, i, q[i], dq[i], tau_law[i], g[i], position[i], soft_lower, soft_upper, velocity_limit,
                        workspace, damping_gain, torque_limit, max_step, damping_ticks, zero, last[i], target[i],
                        clipped[i], out[i])
        flags = _track(I, i, flags)
        tick = I[i, STEPS]
        if tick % monitor_every == 0:
            V = 0.5 * kernels.upper_quadratic(mass_upper[i], dq[i]) + kernels.cartesian_storage(
                S[i], Sxa[i], l[i], position[i], rotation[i], goal_p, goal_R, gains[0])
            if _monitor(I, F, i, V, not contact[i] and _same(out[i], tau_law[i]), lyapunov_tolerance):
                flags |= EV_LYAPUNOV
        if tick % trace_every == 0:
            for r in range(3):
                s = 0.0
                for c in range(3):
                    s += goal_R[c, r] * (position[i, c] - goal_p[c])
                x[r] = s
            trace[i, I[i, NTRACE]] = kernels.imogic_stiffness_norm(S[i], Sxa[i], l[i], x, w)
            I[i, NTRACE] += 1
        _charge(I, F, i, tau_law[i], out[i], nle[i], alpha, beta, eps)
        I[i, FLAGS] = flags


@nb.njit(cache=True, nogil=True)
def triage(running, I):
    """After a tick of the episodes ``running``: those whose tick the caller turns into
    ``SafetyEvent`` s (flags raised), those that ended, and those still running, each in
    ``running``'s order."""
    m = running.shape[0]
    noted, ended, still = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
    a, b, c = 0, 0, 0
    for idx in range(m):
        i = running[idx]
        if I[i, FLAGS] != 0:
            noted[a] = i
            a += 1
        if I[i, END] != END_RUNNING:
            ended[b] = i
            b += 1
        else:
            still[c] = i
            c += 1
    return noted[:a], ended[:b], still[:c]


@nb.njit(cache=True, nogil=True)
def joint_run(running, I, tick, c, step):
    """``joint_tick(running, *tick)`` then ``advance(c, still, *step)`` (``c``: the C functions),
    tick after tick, until a tick leaves an episode for the caller (an event to turn into
    ``SafetyEvent`` s, or an end) or none runs: that tick's ``triage``, its survivors not yet
    stepped."""
    while True:
        joint_tick(running, *tick)
        noted, ended, still = triage(running, I)
        if noted.shape[0] or ended.shape[0] or still.shape[0] == 0:
            return noted, ended, still
        advance(c, still, *step)
        running = still
