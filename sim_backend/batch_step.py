"""Many MuJoCo scenes stepped from compiled code: MuJoCo's C API (``mj_step``, ``mj_setState``,
``mj_getState``, ``mju_copy``) from the very library the ``mujoco`` package loaded, as ctypes
functions that numba's nopython code calls (``numba`` passes them as arguments, so the callers
stay cached), and ``advance``: one step of every running scene of a batch, its controls written
and its time, joint state and sensors read back into the caller's arrays.

Why not ``mujoco.batch.Batch``: measured on Insertion2D training (civic's batches of 10, most ticks
with a few stragglers running), its per-call Python (id checks, about 20 us) cost as much as the
physics of those ticks, and a call from Python per tick is what a joint robot's batch no longer
needs (``gateway.batch_kernel.joint_run`` runs ticks and steps in one compiled call). Each scene
is its own ``MjModel`` and ``MjData`` (``InsertionEnv.replica``), stepped by ``mj_step`` as a loop
in Python would: the same states, bit for bit.
"""

from __future__ import annotations

import ctypes
import os
from typing import NamedTuple

import mujoco
import numba as nb
import numpy as np
from numpy.typing import NDArray

from sim_backend.env import CONTACT_SENSORS_SIZE, contacts_of

STATE = int(mujoco.mjtState.mjSTATE_TIME) | int(mujoco.mjtState.mjSTATE_QPOS) | int(mujoco.mjtState.mjSTATE_QVEL)
CTRL = int(mujoco.mjtState.mjSTATE_CTRL)


def _library() -> ctypes.CDLL:
    """The MuJoCo shared library the ``mujoco`` package ships and has loaded."""
    here = os.path.dirname(mujoco.__file__)
    path = os.path.join(here, f"libmujoco.so.{mujoco.__version__}")
    if not os.path.exists(path):
        raise RuntimeError(f"batched stepping: MuJoCo's library not found at {path!r} (the mujoco package's own)")
    return ctypes.CDLL(path)


def _function(library: ctypes.CDLL, name: str, *argtypes) -> ctypes._CFuncPtr:
    """``name`` with pointers as ``size_t`` (numba passes addresses as integers)."""
    function = getattr(library, name)
    function.argtypes = list(argtypes)
    function.restype = None
    return function


class MuJoCoC(NamedTuple):
    """The C functions ``advance`` calls."""

    step: ctypes._CFuncPtr
    set_state: ctypes._CFuncPtr
    get_state: ctypes._CFuncPtr
    copy: ctypes._CFuncPtr


def _functions() -> MuJoCoC:
    lib, ptr = _library(), ctypes.c_size_t
    return MuJoCoC(step=_function(lib, "mj_step", ptr, ptr),
                   set_state=_function(lib, "mj_setState", ptr, ptr, ptr, ctypes.c_int),
                   get_state=_function(lib, "mj_getState", ptr, ptr, ptr, ctypes.c_int),
                   copy=_function(lib, "mju_copy", ptr, ptr, ctypes.c_int))


C = _functions()


class Scenes:
    """The addresses ``advance`` steps: each scene's model, data and contact sensors' block."""

    def __init__(self, scenes: list[tuple[mujoco.MjModel, mujoco.MjData]], sensors_at: int) -> None:
        self.scenes = scenes  # kept alive: the addresses are theirs
        self.models = np.array([m._address for m, _ in scenes], dtype=np.uint64)
        self.datas = np.array([d._address for _, d in scenes], dtype=np.uint64)
        self.sensors = np.array([d.sensordata[sensors_at:].ctypes.data for _, d in scenes], dtype=np.uint64)
        model = scenes[0][0]
        self.state_size = int(mujoco.mj_stateSize(model, STATE))
        self.qpos_at, self.qvel_at = 1, 1 + model.nq  # in the STATE vector: time, qpos, qvel


@nb.njit(cache=True, nogil=True)
def advance(c, running, models, datas, sensors, out, state, sensor_rows, qpos_at, qvel_at, qidx, didx, q, dq, t,
            contact, peak):
    """One ``mj_step`` of each scene ``running`` under its command ``out[i]``, then its time, robot
    joint positions (``qidx``) and velocities (``didx``) into ``t``, ``q``, ``dq``, whether anything
    touches (``contact``) and the peg's peak contact normal force (``peak``): what a loop of
    ``data.ctrl[:] = out[i]; mj_step(model, data)`` then reading ``data`` gives."""
    for idx in range(running.shape[0]):
        i = running[idx]
        c.set_state(models[i], datas[i], out[i].ctypes.data, CTRL)
        c.step(models[i], datas[i])
        row = state[i]
        c.get_state(models[i], datas[i], row.ctypes.data, STATE)
        for j in range(qidx.shape[0]):
            q[i, j] = row[qpos_at + qidx[j]]
            dq[i, j] = row[qvel_at + didx[j]]
        t[i] = row[0]
        block = sensor_rows[i]
        c.copy(block.ctypes.data, sensors[i], CONTACT_SENSORS_SIZE)
        touching, force = contacts_of(block)
        contact[i] = touching
        if touching:
            peak[i] = max(peak[i], force)


