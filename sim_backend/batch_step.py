"""Many MuJoCo scenes stepped from compiled code: MuJoCo's C API (``mj_step``, ``mj_setState``,
``mj_getState``, ``mju_copy``) from the very library the ``mujoco`` package loaded, called from
numba's nopython code through their addresses (``C``, passed as an argument, so the callers stay
cached; ``c_call``), and ``advance``: one step of every running scene of a batch, its controls
written and its time, joint state and sensors read back into the caller's arrays.

Why not ``mujoco.batch.Batch``: measured on Insertion2D training (civic's batches of 10, most ticks
with a few stragglers running), its per-call Python (id checks, about 20 us) cost as much as the
physics of those ticks, and a call from Python per tick is what a joint robot's batch no longer
needs (``gateway.batch_kernel.joint_run`` runs ticks and steps in one compiled call). Nor ctypes
function objects as numba arguments: each call unboxes them (about 2 us each). Each scene is its
own ``MjModel`` and ``MjData`` (``InsertionEnv.replica``), stepped by ``mj_step`` as a loop in
Python would: the same states, bit for bit.
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco
import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from sim_backend.env import contacts_of

STATE = int(mujoco.mjtState.mjSTATE_TIME) | int(mujoco.mjtState.mjSTATE_QPOS) | int(mujoco.mjtState.mjSTATE_QVEL)
CTRL = int(mujoco.mjtState.mjSTATE_CTRL)
STEP, SET_STATE, GET_STATE, COPY = range(4)  # C's entries
FUNCTIONS = ("mj_step", "mj_setState", "mj_getState", "mju_copy")


LIBRARY_NAMES = ("libmujoco.so.{version}", "libmujoco.{version}.dylib", "mujoco.dll")  # Linux, macOS, Windows
LIBRARY_PATTERNS = ("libmujoco.so.*", "libmujoco.*.dylib")  # a build whose version string is not its file's


def _library() -> ctypes.CDLL:
    """The MuJoCo shared library the ``mujoco`` package ships and has loaded: in the package's folder,
    by its platform's name of this version, else the one file of a MuJoCo library name there."""
    folder = os.path.dirname(mujoco.__file__)
    for name in LIBRARY_NAMES:
        path = os.path.join(folder, name.format(version=mujoco.__version__))
        if os.path.exists(path):
            return ctypes.CDLL(path)
    found = sorted({path for pattern in LIBRARY_PATTERNS for path in glob.glob(os.path.join(folder, pattern))})
    if len(found) != 1:
        raise RuntimeError(f"batched stepping: MuJoCo's library not found in {folder!r} (the mujoco package's own): "
                           f"expected one of {LIBRARY_NAMES} for version {mujoco.__version__}, found {found}")
    return ctypes.CDLL(found[0])


_LIBRARY = _library()  # loaded once and kept: the addresses below are into it
C = np.array([ctypes.cast(getattr(_LIBRARY, name), ctypes.c_void_p).value for name in FUNCTIONS], dtype=np.uint64)


@intrinsic
def c_call(typingctx, address, args):
    """``void f(args...)`` for the C function at ``address``: ``uint64`` arguments are pointers, other
    integers C ``int`` s (MuJoCo's signatures of ``FUNCTIONS``)."""
    if address != types.uint64 or not isinstance(args, types.BaseTuple):
        return None

    def codegen(context, builder, signature, llargs):
        pointer, c_int = ir.IntType(8).as_pointer(), ir.IntType(32)
        values = []
        for k, ty in enumerate(signature.args[1]):
            value = builder.extract_value(llargs[1], k)
            if ty == types.uint64:
                values.append(builder.inttoptr(value, pointer))
            elif isinstance(ty, types.Integer):
                if ty.bitwidth > 32:
                    value = builder.trunc(value, c_int)
                elif ty.bitwidth < 32:
                    value = builder.sext(value, c_int)
                values.append(value)
            else:
                raise TypeError(f"c_call: argument {k}: expected an address (uint64) or an int, got {ty}")
        function = ir.FunctionType(ir.VoidType(), [v.type for v in values])
        builder.call(builder.inttoptr(llargs[0], function.as_pointer()), values)
        return context.get_dummy_value()

    return types.void(address, args), codegen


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
    """One ``mj_step`` (``c``: ``C``) of each scene ``running`` under its command ``out[i]``, then its
    time, robot joint positions (``qidx``) and velocities (``didx``) into ``t``, ``q``, ``dq``, whether anything
    touches (``contact``) and the peg's peak contact normal force (``peak``): what a loop of
    ``data.ctrl[:] = out[i]; mj_step(model, data)`` then reading ``data`` gives."""
    for idx in range(running.shape[0]):
        i = running[idx]
        m, d = models[i], datas[i]
        c_call(c[SET_STATE], (m, d, out[i].ctypes.data, CTRL))
        c_call(c[STEP], (m, d))
        row = state[i]
        c_call(c[GET_STATE], (m, d, row.ctypes.data, STATE))
        for j in range(qidx.shape[0]):
            q[i, j] = row[qpos_at + qidx[j]]
            dq[i, j] = row[qvel_at + didx[j]]
        t[i] = row[0]
        block = sensor_rows[i]
        c_call(c[COPY], (block.ctypes.data, sensors[i], block.shape[0]))  # the caller's row: never past it
        touching, force = contacts_of(block)
        contact[i] = touching
        if touching:
            peak[i] = max(peak[i], force)


