"""Backends chosen by name (after python-can's interface modules): ``create_backend(kind, robot,
task, **options)``. Each kind names the module and factory that build it, imported on first use,
so a process that drives MuJoCo never imports python-can or Zenoh.

A factory takes the robot's configuration (``robots.RobotConfig``: joint names, limits and the
robot file's ``[backends.<kind>]`` table, which the backend's module parses itself), the task's
name and keyword options from the command line, and returns an UNCONFIGURED ``Backend``.

``loopback(kind, robot, task)`` brings up a kind's simulated device in lockstep on this machine
(the sim driver for ``zenoh``) for benchmarks and tests: the factory's module may define
``loopback(robot, task)``, a context manager yielding the options that point ``create_backend`` at
it; a kind without one needs nothing brought up (``mujoco``; a backend whose default is its
simulated device).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from importlib import import_module
from typing import TYPE_CHECKING, Any

from hal.backend import Backend

if TYPE_CHECKING:
    from robots import RobotConfig

BackendFactory = Callable[..., Backend]

_FACTORIES: dict[str, str] = {
    "mujoco": "hal.mujoco_backend:from_robot",
    "can": "hal.can_backend:from_robot",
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


def _factory(kind: str) -> tuple[str, str]:
    try:
        module, _, attr = _FACTORIES[kind].partition(":")
    except KeyError:
        raise ValueError(f"backend: expected one of {list(backend_kinds())}, got {kind!r}") from None
    return module, attr


def create_backend(kind: str, robot: "RobotConfig", task: str, **options: Any) -> Backend:
    """A new, unconfigured backend of ``kind`` for ``robot`` running ``task``."""
    module, attr = _factory(kind)
    factory: BackendFactory = getattr(import_module(module), attr)
    return factory(robot, task, **options)


def loopback(kind: str, robot: "RobotConfig", task: str) -> AbstractContextManager[dict[str, Any]]:
    """``kind``'s simulated device for ``robot`` and ``task``, in lockstep on loopback while the context
    lasts; yields the ``create_backend`` options that reach it (module docstring)."""
    module, _ = _factory(kind)
    bring_up = getattr(import_module(module), "loopback", None)
    return nullcontext({}) if bring_up is None else bring_up(robot, task)
