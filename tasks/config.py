"""A task is one file, ``tasks/<name>.toml``; ``load_task`` reads and validates it.

Fields (the shipped files comment each number with where it was measured): ``name`` (the task's
identity: rollout requests, gateways and run directories carry it) and ``description``;
``[robot]`` (``name``: a shipped robot or a robot file's path relative to the task file;
``poses``: the robot file's ``[tasks.<poses>]`` table, which holds the start and seated poses,
homing's via-points and the learned family's references); ``[episode]`` (``max_steps``,
``success_tolerance`` m, and optionally ``damage_speed`` m/s: a fragile part, damaged when it
reaches its seat faster than that; ``gateway.episode``); ``[reward]`` (thesis 4.1's ``alpha``, ``beta``, ``eps``,
and optionally ``miss``: a charge, in the reward's units, once at the end of every episode that does
not end seated; absent: 0); ``[context]``
(``name``, ``description``, ``units``, ``range = [low, high]``); ``[scene]`` (``kind``: the
simulated scene that builds it, ``timestep`` s, and the scene's design tables, e.g. ``[scene.slot]``,
whose field names the simulator checks); ``[baseline]`` (the hand-tuned fixed gains: the
``effective_mass`` kg of critical damping, ``stiffnesses`` N/m at ``contexts``); ``[search]``
(the learner's search scales, ``SearchSpec``). Every error names
the file and the field (``<file>: reward.beta: ...``), the value and what was expected.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from robots.fields import identifier, load_toml, number, resolve_file, table

TASKS_DIR = Path(__file__).parent
SCENE_KINDS = ("insertion2d", "insertion_panda")
DAMAGED = "damaged:"  # how an episode's ``aborted`` reason says its fragile part broke (TaskSpec.damage_reason)
MAX_STEPS = 10_000_000  # 2.8 h at 1 kHz: beyond any episode, below what a step counter or a reply can hold


@dataclass(frozen=True)
class RewardSpec:
    """Constants of the thesis 4.1 reward: ``alpha`` (1/m per step), ``beta`` (1/N per step), ``eps`` (m);
    ``miss`` (the return's units, >= 0): charged once, at its end, to an episode that does not end
    seated (timed out, a damaged part, an abort): a part not seated in its cycle (``gateway.episode``)."""

    alpha: float
    beta: float
    eps: float
    miss: float = 0.0


@dataclass(frozen=True)
class ContextSpec:
    """The context a policy is conditioned on: its ``name``, a ``description`` that error messages
    use ("a friction coefficient"), its ``units`` and the range ``[low, high]`` it is drawn from."""

    name: str
    description: str
    units: str
    low: float
    high: float

    @property
    def range(self) -> tuple[float, float]:
        """``(low, high)``."""
        return (self.low, self.high)

    @property
    def middle(self) -> float:
        """The middle of the range (0.9 for the shipped friction range)."""
        return (self.low + self.high) / 2

    def grid(self, n: int) -> tuple[float, ...]:
        """``n`` contexts evenly over the range, rounded to 12 digits (labels of figures and tables:
        (0.3, 0.9, 1.5) for 3 on the shipped range)."""
        return tuple(round(float(mu), 12) for mu in np.linspace(self.low, self.high, n))

    def nearest(self, value: float) -> float:
        """The context in the range nearest to ``value`` (a scene's default friction before any episode)."""
        return float(min(max(value, self.low), self.high))

    def check(self, value: Any) -> float:
        """``value`` as a float in the range, or a ValueError naming ``context`` and the range."""
        expected = f"context: expected a {self.description} in {list(self.range)}"
        if isinstance(value, bool):
            raise ValueError(f"{expected}, got {value!r}")
        try:
            mu = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{expected}, got {value!r:.60}") from None
        if not (self.low <= mu <= self.high):
            raise ValueError(f"{expected}, got {value!r:.60}")
        return mu


@dataclass(frozen=True)
class SceneSpec:
    """The simulated scene: ``kind`` (the builder in ``sim_backend``), ``timestep`` (s) and its design
    tables (``design["slot"]``: field -> number; plain dicts, so a task pickles to pool workers, not
    to be changed), which the builder validates against its own fields."""

    kind: str
    timestep: float
    design: Mapping[str, Mapping[str, float]]


@dataclass(frozen=True)
class SearchSpec:
    """The learner's part of a task's initial controller and search (``learner.parameterization``):
    ``d1`` (N s/m) the damping of ``S^1``, ``attractor_scale`` (m) one unit of the search for
    ``x^1``, the plane of the approach (``approach_axes``: the lateral and the insertion axis) in
    which the reduced family moves ``x^1`` and tilts ``S^0``, and ``damping_ratio_max``: the
    reduced family's damping ratio of ``D^0`` lies in ``(1 / max, max)``; ``cold_start_k0`` (N/m)
    the initial stiffness near the goal of ``civic reproduce``'s cold start (an initial policy
    that seats at most 20 % of contexts)."""

    d1: float
    attractor_scale: float
    approach_axes: tuple[int, int]
    damping_ratio_max: float
    cold_start_k0: float


@dataclass(frozen=True)
class TaskSpec:
    """One task, as its file describes it (see the module docstring). ``path`` is the file;
    ``robot`` the robot's name or its file's absolute path; ``poses`` the robot file's task table."""

    name: str
    path: Path
    description: str
    robot: str
    poses: str
    max_steps: int
    success_tolerance: float
    reward: RewardSpec
    context: ContextSpec
    scene: SceneSpec
    effective_mass: float
    baseline_contexts: tuple[float, ...]
    baseline_stiffnesses: tuple[float, ...]
    search: SearchSpec
    digest: str  # SHA-256 of the file's bytes: two tasks of one name but other contents differ in it
    # m/s: the part is damaged when it reaches its seat's depth (within success_tolerance along the
    # insertion axis) moving faster than this along the axis (gateway.episode); None: not fragile
    damage_speed: float | None = None

    def damage_reason(self, speed: float) -> str:
        """The ``aborted`` reason of an episode that damaged this task's fragile part at ``speed`` m/s
        (it starts with ``DAMAGED``; the one wording of ``gateway.episode``, the batch and MuJoCo's
        own measurement)."""
        return f"{DAMAGED} the part reached its seat at {speed:.4f} m/s, above its {self.damage_speed:g} m/s"

    @property
    def identity(self) -> tuple[str, str]:
        """What makes two loaded tasks one: the name and the file's contents (a task named or given by
        its file's path is the same task; an edited copy that kept the name is not)."""
        return self.name, self.digest

    def check_context(self, value: Any) -> float:
        """``value`` as a context of this task (``ContextSpec.check``)."""
        return self.context.check(value)

    def baseline_stiffness(self, context: float) -> float:
        """The hand-tuned fixed stiffness for ``context``, log-interpolated between tuned contexts."""
        mu = self.check_context(context)
        return float(np.exp(np.interp(mu, self.baseline_contexts, np.log(self.baseline_stiffnesses))))


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip() or not value.isprintable() or len(value) > 200:
        raise ValueError(f"{where}: expected a printable text of at most 200 characters, got {value!r:.60}")
    return value


def _numbers(value: Any, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where}: expected a non-empty list of numbers, got {value!r:.80}")
    return tuple(number(v, f"{where}[{i}]") for i, v in enumerate(value))


def _robot(data: Any, src: str, directory: Path) -> tuple[str, str]:
    data = table(data, f"{src}: robot", ("name", "poses"))
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ValueError(f"{src}: robot.name: expected a shipped robot's name or a robot file's path, got {name!r:.60}")
    path = Path(name)
    if path.suffix or len(path.parts) > 1:  # a file, relative to the task file
        path = path if path.is_absolute() else directory / path
        if not path.is_file():
            raise ValueError(f"{src}: robot.name: no robot file {path}")
        name = str(path.resolve())
    else:
        identifier(name, f"{src}: robot.name")
    return name, identifier(data["poses"], f"{src}: robot.poses")


def _episode(data: Any, src: str) -> tuple[int, float, float | None]:
    data = table(data, f"{src}: episode", ("max_steps", "success_tolerance"), ("damage_speed",))
    steps = data["max_steps"]
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
        raise ValueError(f"{src}: episode.max_steps: expected an integer from 1 to {MAX_STEPS}, got {steps!r:.60}")
    damage = data.get("damage_speed")
    if damage is not None:
        try:
            damage = number(damage, f"{src}: episode.damage_speed")
        except ValueError:
            raise ValueError(f"{src}: episode.damage_speed: expected a positive finite speed in m/s (the fastest the "
                             f"part may reach its seat), got {damage!r:.60}") from None
    return steps, number(data["success_tolerance"], f"{src}: episode.success_tolerance"), damage


def _reward(data: Any, src: str) -> RewardSpec:
    data = table(data, f"{src}: reward", ("alpha", "beta", "eps"), ("miss",))
    miss = data.get("miss", 0.0)
    expected = (f"{src}: reward.miss: expected a finite charge >= 0 in the reward's units (once, to an episode "
                f"that does not end seated), got {miss!r:.60}")
    try:
        miss = number(miss, f"{src}: reward.miss", positive=False)
    except ValueError:
        raise ValueError(expected) from None
    if miss < 0:
        raise ValueError(expected)
    return RewardSpec(alpha=number(data["alpha"], f"{src}: reward.alpha"),
                      beta=number(data["beta"], f"{src}: reward.beta", positive=False),
                      eps=number(data["eps"], f"{src}: reward.eps", positive=False), miss=miss)


def _context(data: Any, src: str) -> ContextSpec:
    data = table(data, f"{src}: context", ("name", "description", "units", "range"))
    bounds = data["range"]
    if not isinstance(bounds, list) or len(bounds) != 2:
        raise ValueError(f"{src}: context.range: expected [low, high], got {bounds!r:.60}")
    low, high = (number(v, f"{src}: context.range", positive=False) for v in bounds)
    if not low < high:
        raise ValueError(f"{src}: context.range: expected low < high, got {bounds!r:.60}")
    return ContextSpec(name=identifier(data["name"], f"{src}: context.name"),
                       description=_text(data["description"], f"{src}: context.description"),
                       units=_text(data["units"], f"{src}: context.units"), low=low, high=high)


def _scene(data: Any, src: str) -> SceneSpec:
    if not isinstance(data, dict):
        raise ValueError(f"{src}: scene: expected a table, got {data!r:.60}")
    designs = sorted(k for k, v in data.items() if isinstance(v, dict))
    data = table(data, f"{src}: scene", ("kind", "timestep"), tuple(designs))
    kind = data["kind"]
    if kind not in SCENE_KINDS:
        raise ValueError(f"{src}: scene.kind: expected one of {list(SCENE_KINDS)}, got {kind!r:.60}")
    timestep = number(data["timestep"], f"{src}: scene.timestep")
    design = {}
    for group in designs:
        design[group] = {field: number(value, f"{src}: scene.{group}.{field}") for field, value in data[group].items()}
    return SceneSpec(kind=kind, timestep=timestep, design=design)


def _baseline(data: Any, src: str, context: ContextSpec) -> tuple[float, tuple[float, ...], tuple[float, ...]]:
    data = table(data, f"{src}: baseline", ("effective_mass", "contexts", "stiffnesses"))
    contexts = _numbers(data["contexts"], f"{src}: baseline.contexts")
    stiffnesses = _numbers(data["stiffnesses"], f"{src}: baseline.stiffnesses")
    if len(stiffnesses) != len(contexts):
        raise ValueError(f"{src}: baseline.stiffnesses: expected {len(contexts)} values (one per baseline.contexts), "
                         f"got {len(stiffnesses)}")
    if any(b <= a for a, b in zip(contexts, contexts[1:])) or not (context.low <= contexts[0] and contexts[-1] <= context.high):
        raise ValueError(f"{src}: baseline.contexts: expected increasing values in context.range "
                         f"{list(context.range)}, got {list(contexts)}")
    return number(data["effective_mass"], f"{src}: baseline.effective_mass"), contexts, stiffnesses


def _search(data: Any, src: str) -> SearchSpec:
    data = table(data, f"{src}: search", ("d1", "attractor_scale", "approach_axes", "damping_ratio_max", "cold_start_k0"))
    axes = data["approach_axes"]
    if not (isinstance(axes, list) and len(axes) == 2 and all(type(a) is int and 0 <= a < 3 for a in axes)
            and axes[0] != axes[1]):
        raise ValueError(f"{src}: search.approach_axes: expected two distinct axes of the goal frame (0, 1 or 2), "
                         f"got {axes!r:.60}")
    ratio = number(data["damping_ratio_max"], f"{src}: search.damping_ratio_max")
    if ratio <= 1.0:
        raise ValueError(f"{src}: search.damping_ratio_max: expected a ratio above 1, got {ratio!r}")
    return SearchSpec(d1=number(data["d1"], f"{src}: search.d1"),
                      attractor_scale=number(data["attractor_scale"], f"{src}: search.attractor_scale"),
                      approach_axes=(axes[0], axes[1]), damping_ratio_max=ratio,
                      cold_start_k0=number(data["cold_start_k0"], f"{src}: search.cold_start_k0"))


@lru_cache(maxsize=64)
def _load(path: Path, mtime_ns: int, size: int) -> TaskSpec:
    del mtime_ns, size  # the cache key: an edited file is read again
    src = str(path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    data = table(load_toml(path), src, ("name", "description", "robot", "episode", "reward", "context", "scene",
                                        "baseline", "search"))
    context = _context(data["context"], src)
    robot, poses = _robot(data["robot"], src, path.parent)
    max_steps, tolerance, damage_speed = _episode(data["episode"], src)
    mass, contexts, stiffnesses = _baseline(data["baseline"], src, context)
    return TaskSpec(name=identifier(data["name"], f"{src}: name"), path=path, digest=digest,
                    description=_text(data["description"], f"{src}: description"), robot=robot, poses=poses,
                    max_steps=max_steps, success_tolerance=tolerance, reward=_reward(data["reward"], src),
                    context=context, scene=_scene(data["scene"], src), effective_mass=mass,
                    baseline_contexts=contexts, baseline_stiffnesses=stiffnesses, search=_search(data["search"], src),
                    damage_speed=damage_speed)


def load_task(task: "str | Path | TaskSpec") -> TaskSpec:
    """The task named ``task`` (a shipped file ``tasks/<name>.toml``), in the TOML file at that path,
    or ``task`` itself if already loaded; a bad file is a ValueError naming it and the field, a
    missing one a FileNotFoundError listing the shipped tasks."""
    if isinstance(task, TaskSpec):
        return task
    if not isinstance(task, (str, Path)) or not str(task):
        raise ValueError(f"task: expected a task's name or a task file's path, got {task!r:.60}")
    path = Path(task)
    if not (path.suffix or len(path.parts) > 1) and not (TASKS_DIR / f"{task}.toml").is_file():
        raise ValueError(f"task: expected one of {shipped_names()} or a task file's path, got {str(task)!r:.60}")
    path = resolve_file(task, TASKS_DIR, "task").resolve()
    stat = path.stat()
    return _load(path, stat.st_mtime_ns, stat.st_size)


def shipped_names() -> list[str]:
    """The names of the tasks shipped in ``tasks/``, sorted."""
    return sorted(p.stem for p in TASKS_DIR.glob("*.toml"))


def shipped_tasks() -> tuple[TaskSpec, ...]:
    """Every task shipped in ``tasks/``, by name."""
    return tuple(load_task(name) for name in shipped_names())
