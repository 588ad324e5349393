"""``sim_backend.batch_step``: MuJoCo's library is found under the names the ``mujoco`` package ships it
by (``libmujoco.so.<version>`` on Linux, ``libmujoco.<version>.dylib`` on macOS, ``mujoco.dll`` on
Windows; a build whose version string is not its file's), so batched stepping loads wherever the
package does."""

from __future__ import annotations

import ctypes
import os

import mujoco
import pytest

from sim_backend import batch_step

LIBRARY = os.path.join(os.path.dirname(mujoco.__file__), f"libmujoco.so.{mujoco.__version__}")


@pytest.mark.parametrize("name, version", [(f"libmujoco.so.{mujoco.__version__}", mujoco.__version__),
                                           (f"libmujoco.{mujoco.__version__}.dylib", mujoco.__version__),
                                           ("mujoco.dll", mujoco.__version__),
                                           (f"libmujoco.so.{mujoco.__version__}", f"{mujoco.__version__}-dev")])
def test_the_library_is_found_under_each_platforms_name(tmp_path, monkeypatch, name, version):
    (tmp_path / name).symlink_to(LIBRARY)
    (tmp_path / "libmujoco_filament.so").symlink_to(LIBRARY)  # the renderer's library beside it: not MuJoCo's
    monkeypatch.setattr(mujoco, "__file__", str(tmp_path / "__init__.py"))
    monkeypatch.setattr(mujoco, "__version__", version)
    library = batch_step._library()
    assert ctypes.cast(library.mj_step, ctypes.c_void_p).value == int(batch_step.C[batch_step.STEP])


def test_no_library_is_an_error_naming_the_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(mujoco, "__file__", str(tmp_path / "__init__.py"))
    with pytest.raises(RuntimeError, match=str(tmp_path)):
        batch_step._library()
