"""The package versions a run's numbers depend on to the digit, recorded in its summary."""

from __future__ import annotations

import platform
from importlib import metadata

VERSIONED = ("numpy", "scipy", "mujoco", "pin", "example-robot-data")  # what a run's numbers depend on to the digit


def package_versions() -> dict[str, str | None]:
    """Python's and ``VERSIONED``'s versions in this process (None: not installed): a learner's
    trajectory amplifies floating-point differences, so a run reproduces to the digit only with the
    same ones (docs/RESULTS.md section 7). Rollouts on a gateway or Ray workers elsewhere may run others."""

    def version(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {"python": platform.python_version(), **{name: version(name) for name in VERSIONED}}
