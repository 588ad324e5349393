"""Backends chosen by name (after python-can's interface modules): ``create_backend(kind, robot,
task, **options)``. Each kind names the module and factory that build it, imported on first use,
so a process that drives MuJoCo never imports python-can or Zenoh.

A factory takes the robot's configuration (``robots.RobotConfig``: joint names, limits and the
robot file's ``[backends.<kind>]`` table, which the backend's module parses itself), the task's
name and keyword options from the command line, and returns an UNCONFIGURED ``Backend``.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module
from typing import TYPE_CHECKING, Any

from hal.backend import Backend

if TYPE_CHECKING:
    from robots import RobotConfig

BackendFactory = Callable[..., Backend]

_FACTORIES: dict[str, str] = {
    "mujoco": "hal.mujoco_backend:from_robot",
    "zenoh": "hal.zenoh_backend:from_robot",
}


def backend_kinds() -> tuple[str, ...]:
    """The names ``create_backend`` knows."""
    return tuple(sorted(_FACTORIES))


def register_backend(kind: str, factory_path: str) -> None:
    """Make ``kind`` create backends with ``factory_path`` (``"package.module:function"``)."""
    module, sep, attr = factory_path.partition(":")
    if not (kind and module and sep and attr):
        raise ValueError(f"factory_path: expected 'package.module:function', got {factory_path!r}")
    _FACTORIES[kind] = factory_path


def create_backend(kind: str, robot: "RobotConfig", task: str, **options: Any) -> Backend:
    """A new, unconfigured backend of ``kind`` for ``robot`` running ``task``."""
    try:
        module, _, attr = _FACTORIES[kind].partition(":")
    except KeyError:
        raise ValueError(f"backend: expected one of {list(backend_kinds())}, got {kind!r}") from None
    factory: BackendFactory = getattr(import_module(module), attr)
    return factory(robot, task, **options)
