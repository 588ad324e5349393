"""Per-robot safety limits, loaded from a TOML file (``safety/robots/<name>.toml`` ships the
Panda's and the planar task's); nothing in the filter hard-codes a limit."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

ROBOTS_DIR = Path(__file__).parent / "robots"
_VECTORS = ("torque_limit", "position_lower", "position_upper", "velocity_limit", "damping_mode_gain")
_OPTIONAL_VECTORS = ("workspace_lower", "workspace_upper")


@dataclass(frozen=True)
class RobotLimits:
    """Limits of one robot: per-joint torque (N m), torque rate (N m/s), position limits (rad)
    with a soft zone, velocity limits (rad/s), the damping mode's gains (N m s/rad), the
    watchdog (ticks without fresh state) and damping-before-zero-torque ticks, an optional
    Cartesian workspace box (m), bounds on parameter sets (largest stiffness and damping
    eigenvalue, ``l^k`` in ``[length_scale_min, length_scale_max]``, at most ``max_components``
    state-dependent components K, attractors ``x^k`` within ``attractor_distance_max`` (m or rad)
    of the goal) and the stability monitor's tolerance (J)."""

    name: str
    period_s: float
    torque_limit: NDArray[np.float64]
    torque_rate_limit: float
    position_lower: NDArray[np.float64]
    position_upper: NDArray[np.float64]
    position_soft_zone: float
    velocity_limit: NDArray[np.float64]
    damping_mode_gain: NDArray[np.float64]
    watchdog_ticks: int
    damping_ticks: int
    stiffness_max: float
    damping_max: float
    length_scale_max: float
    length_scale_min: float
    max_components: int
    attractor_distance_max: float
    lyapunov_tolerance: float
    workspace_lower: NDArray[np.float64] | None = None
    workspace_upper: NDArray[np.float64] | None = None

    @property
    def n_joints(self) -> int:
        """Number of joints the limits describe."""
        return int(self.torque_limit.shape[0])

    @property
    def max_torque_step(self) -> float:
        """Largest change of any joint's torque in one tick (N m)."""
        return self.torque_rate_limit * self.period_s

    @classmethod
    def from_dict(cls, data: dict, source: str = "limits") -> "RobotLimits":
        """Validated limits from a mapping; a bad or missing field is a ValueError naming it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown fields {unknown}")
        required = [f.name for f in fields(cls) if f.name not in _OPTIONAL_VECTORS]
        missing = [k for k in required if k not in data]
        if missing:
            raise ValueError(f"{source}: missing fields {missing}")
        values = dict(data)
        n = len(values["torque_limit"])
        for key in _VECTORS + tuple(k for k in _OPTIONAL_VECTORS if k in values):
            arr = np.asarray(values[key], dtype=float)
            expected = 3 if key.startswith("workspace") else n
            if arr.shape != (expected,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{source}: {key}: expected {expected} finite numbers, got {values[key]!r}")
            values[key] = arr
        for key in ("torque_limit", "velocity_limit", "damping_mode_gain"):
            if np.any(values[key] <= 0):
                raise ValueError(f"{source}: {key}: expected positive values, got {values[key].tolist()}")
        if np.any(values["position_lower"] >= values["position_upper"]):
            raise ValueError(f"{source}: position_lower: expected below position_upper")
        for key in ("period_s", "torque_rate_limit", "stiffness_max", "damping_max", "length_scale_max",
                    "length_scale_min", "attractor_distance_max", "lyapunov_tolerance"):
            value = values[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
                raise ValueError(f"{source}: {key}: expected a positive number, got {value!r}")
        if values["length_scale_min"] >= values["length_scale_max"]:
            raise ValueError(f"{source}: length_scale_min: expected below length_scale_max, got {values['length_scale_min']!r}")
        for key, least in (("watchdog_ticks", 1), ("damping_ticks", 1), ("max_components", 0)):
            value = values[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"{source}: {key}: expected an integer of at least {least}, got {value!r}")
        return cls(**values)


def load_limits(robot_or_path: str | Path) -> RobotLimits:
    """Limits of a shipped robot (``'panda'``, ``'insertion2d'``) or from a TOML file path."""
    path = Path(robot_or_path)
    if not path.suffix:
        path = ROBOTS_DIR / f"{robot_or_path}.toml"
    if not path.is_file():
        shipped = sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))
        raise FileNotFoundError(f"limits: no file {path}; shipped robots: {shipped}")
    with path.open("rb") as f:
        return RobotLimits.from_dict(tomllib.load(f), source=str(path))
