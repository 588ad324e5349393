"""A trained policy as a file: the CREPS search distribution (thesis 2.1.3, ``N(W^T psi(s),
Sigma)``), its context features and the learned parameterisation it lives in, so that a session on
a robot can start from "a better initialization ... obtained from simulation results" (thesis
ch. 5). ``civic train`` writes ``policy.json`` (the seed with the best final evaluation return)
and ``seed_<n>/policy.json``; ``load_policy`` takes such a file or a directory holding one (or a
seed directory's ``checkpoint.json``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gateway.files import write_atomic
from gateway.protocol import RolloutReply, RolloutRequest
from learner.clients import RolloutClient
from learner.features import RBF
from learner.files import read_json_object
from learner.parameterization import ImpedanceFamily, family_for
from learner.reps import CREPS, EREPS, checked_array, checked_covariance
from learner.trainer import ALGOS, CREPS_ONLY_FIELDS, TrainConfig, Trainer, make_learner, with_earlier_fields
from robots import load_robot
from safety import ParamsRejected, validate_params
from tasks import TaskSpec, load_task

KIND = "civic.policy"
SCHEMA = 1
MAX_STD = 100.0  # the widest search a policy file may hold: SAMPLE_REACH x MAX_STD stays below exp's overflow at 709
SAMPLE_REACH = 7
CHECKED_FRICTIONS = 25  # frictions over the task's range at which a loaded policy's mean must pass the safety layer
CREPS_ONLY_OPTIONS = ("kl_contexts", *CREPS_ONLY_FIELDS)  # the update options EREPS has no use for


@dataclass(frozen=True)
class Policy:
    """``W`` (m, d) and ``cov`` (d, d) of the search distribution; ``centers``/``width`` its RBF
    features (None: EREPS, one Gaussian); ``family`` the parameterisation's fields; ``source``
    where it came from (task, algo, seed, run)."""

    task: str
    algo: str
    W: tuple
    cov: tuple
    centers: tuple | None
    width: float | None
    family: dict
    source: dict

    def to_dict(self) -> dict:
        return {"schema": SCHEMA, "kind": KIND, **asdict(self)}

    @classmethod
    def from_dict(cls, data: dict, where: str = "policy") -> "Policy":
        """Validate ``data``: a bad field is a ValueError naming ``where``, the field, its value (cut
        short) and what was expected. ``W`` (m, d) must have as many columns as ``family`` learns
        parameters and a row per feature (the bias and one per RBF centre; EREPS: the bias only),
        ``cov`` be a positive-definite (d, d) matrix, all finite."""
        if not isinstance(data, dict) or data.get("kind") != KIND:
            raise ValueError(f"{where}: expected a civic policy (kind {KIND!r}, schema {SCHEMA}), "
                             f"got kind {data.get('kind') if isinstance(data, dict) else data!r:.40}")
        if type(data.get("schema")) is not int or data["schema"] != SCHEMA:  # true == 1 in Python, not in JSON
            raise ValueError(f"{where}.schema: expected {SCHEMA} (this civic reads schema {SCHEMA} policies), "
                             f"got {data.get('schema')!r:.40}")
        for name in ("task", "algo", "W", "cov", "family"):
            if name not in data:
                raise ValueError(f"{where}.{name}: missing")
        if not isinstance(data["task"], str):
            raise ValueError(f"{where}.task: expected a task name, got {data['task']!r:.40}")
        try:
            spec = load_task(data["task"])
        except (OSError, ValueError) as err:  # its message starts with "task: " or with the task file's path
            raise ValueError(f"{where}.task: {str(err).removeprefix('task: ')}") from None
        if not isinstance(data.get("source", {}), dict):
            raise ValueError(f"{where}.source: expected an object (where the policy came from), got {data['source']!r:.40}")
        algo, fields = data["algo"], data["family"]
        if algo not in ALGOS:
            raise ValueError(f"{where}.algo: expected one of {ALGOS}, got {algo!r:.40}")
        if not isinstance(fields, dict) or sorted(fields) != ["k0", "task", "variant"]:
            raise ValueError(f"{where}.family: expected an object with task, variant and k0, got {fields!r:.60}")
        if fields["task"] != data["task"]:
            raise ValueError(f"{where}.family.task: expected the policy's task {data['task']!r:.40}, "
                             f"got {fields['task']!r:.40}")
        try:
            family = family_for(**fields)
        except ValueError as err:  # its message starts with the field: task, variant or k0
            raise ValueError(f"{where}.family.{err}") from None
        W = checked_array(data["W"], f"{where}.W", (None, None))
        if W.shape[1] != family.size:
            raise ValueError(f"{where}.family.variant: {fields['variant']!r} learns {family.size} parameters, but W "
                             f"{W.shape} has {W.shape[1]} columns; expected a variant and a W of one size")
        centers = data.get("centers")
        if (centers is None) != (algo == "ereps"):
            raise ValueError(f"{where}.centers: expected {'none' if algo == 'ereps' else 'RBF centres'} for algo "
                             f"{algo!r}, got {centers!r:.60}")
        if centers is not None:
            centers = checked_array(centers, f"{where}.centers", (W.shape[0] - 1,))
            width = data.get("width")
            if not (isinstance(width, (int, float)) and not isinstance(width, bool) and math.isfinite(width) and width > 0):
                raise ValueError(f"{where}.width: expected a positive finite RBF width, got {width!r:.40}")
        elif W.shape[0] != 1:
            raise ValueError(f"{where}.W: expected one row (EREPS: the bias only), got shape {W.shape}")
        cov = checked_covariance(data["cov"], f"{where}.cov", family.size)
        widest = float(np.sqrt(np.linalg.eigvalsh(cov).max()))
        if widest > MAX_STD:
            raise ValueError(f"{where}.cov: expected standard deviations of at most {MAX_STD:g} (a sample "
                             f"{SAMPLE_REACH} of them out must stay within the exponentials' range), got {widest:.3g}")
        policy = cls(task=data["task"], algo=algo, W=tuple(map(tuple, W.tolist())), cov=tuple(map(tuple, cov.tolist())),
                     centers=None if centers is None else tuple(centers.tolist()),
                     width=None if centers is None else float(width), family=dict(fields),
                     source=dict(data.get("source", {})))
        frictions = np.linspace(*spec.context.range, CHECKED_FRICTIONS)
        limits = load_robot(spec.robot).limits
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # an overflowing mean is the error below, not a warning
                for theta in policy.controllers_at(frictions):
                    validate_params(theta, limits, family.dim)
        except (ParamsRejected, ValueError, FloatingPointError, np.linalg.LinAlgError) as err:
            raise ValueError(f"{where}.W: expected a mean that is a controller the safety layer accepts at every "
                             f"friction of {list(spec.context.range)}, got {W.tolist()!s:.60} ({err!s:.80})") from None
        return policy

    @property
    def spec(self) -> TaskSpec:
        """The policy's task, loaded (``task``: a shipped task's name or a task file's path)."""
        return load_task(self.task)

    def impedance_family(self) -> ImpedanceFamily:
        """The family the policy lives in, from its ``task``, ``variant`` and initial ``k0``."""
        return family_for(**self.family)

    def controller_at(self, context: float):
        """The controller (eq. 3.1's ``theta``) of the policy's mean at friction ``context``."""
        return self.controllers_at([context])[0]

    def controllers_at(self, contexts: Sequence[float]) -> list:
        """The controllers of the policy's mean at each friction of ``contexts`` (one family, one
        learner for all)."""
        family = self.impedance_family()
        return [family.to_theta(z) for z in self.learner().mean(np.asarray(contexts, dtype=float))]

    def learner(self, **options) -> CREPS:
        """A fresh learner whose search distribution is this policy's (no reused batches), with
        the update's ``options`` (``learner.trainer.update_options``; EREPS takes no context grid,
        ridge, fit or test: a CREPS session's options start it too). With a context test
        (``context_alpha``) the step starts closed whatever the run that wrote the policy had shown:
        a new run tests its own batches, and the policy's context weights stay as they are until then."""
        W, cov = np.asarray(self.W), np.asarray(self.cov)
        if self.centers is None:
            options = {k: v for k, v in options.items() if k not in CREPS_ONLY_OPTIONS}
            learner: CREPS = EREPS(W[0], cov, **options)
        else:
            learner = CREPS(W[0], cov, RBF(self.centers, self.width), **options)
        learner.W = W.copy()
        return learner


def policy_of(config: TrainConfig, learner: CREPS, source: dict | None = None) -> Policy:
    """The policy ``learner`` holds, trained under ``config``."""
    features = getattr(learner, "features", None)
    rbf = features if isinstance(features, RBF) else None
    return Policy(task=config.task, algo=config.algo, W=tuple(map(tuple, learner.W.tolist())),
                  cov=tuple(map(tuple, learner.cov.tolist())), centers=None if rbf is None else rbf.centers,
                  width=None if rbf is None else rbf.width,
                  family={"task": config.task, "variant": config.family, "k0": config.k0_ref},
                  source={"task": config.task, "algo": config.algo, "seed": config.seed, **(source or {})})


def export_trainer(trainer: Trainer, path: str | Path, source: dict | None = None) -> Policy:
    """Write ``trainer``'s current policy to ``path``, atomically (a kill leaves the old file or the new one)."""
    policy = policy_of(trainer.config, trainer.learner, {"iteration": trainer.iteration, **(source or {})})
    write_atomic(path, json.dumps(policy.to_dict(), indent=1))
    return policy


def load_policy(path: str | Path) -> Policy:
    """A policy file, a directory with ``policy.json`` (a ``civic train`` run or seed directory),
    or a seed directory with only ``checkpoint.json``."""
    path = Path(path)
    if path.is_dir():
        if (path / "policy.json").is_file():
            path = path / "policy.json"
        elif (path / "checkpoint.json").is_file():
            return _checkpoint_policy(path / "checkpoint.json", read_json_object(path / "checkpoint.json", "init"))
        else:
            raise FileNotFoundError(f"init: {path} holds neither policy.json nor checkpoint.json "
                                    f"(expected a civic train run directory or a policy file)")
    if not path.is_file():
        raise FileNotFoundError(f"init: no such policy file or run directory: {path}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
        raise ValueError(f"init: {path}: expected a JSON policy file, {str(err)[:120]}") from None
    return Policy.from_dict(data, str(path))


def _checkpoint_policy(path: Path, state: dict) -> Policy:
    """The policy in a seed's ``checkpoint.json`` at ``path`` (its contents ``state``), its config read
    as ``Trainer`` reads it (fields added since at their earlier values) and its learner state
    checked against that config."""
    try:
        config = TrainConfig(**with_earlier_fields(state.get("config")))
    except (TypeError, ValueError) as err:
        raise ValueError(f"init: {path}: config: {err!s:.120}") from None
    learner = make_learner(config)
    try:
        learner.load_state_dict(state.get("learner"))
    except (TypeError, ValueError) as err:
        raise ValueError(f"init: {path}: learner.{err!s:.160}") from None
    policy = policy_of(config, learner, {"run": str(path.parent), "iteration": state.get("iteration")})
    return Policy.from_dict(policy.to_dict(), f"init: {path}: learner")  # the checks a policy file gets


def seed_policies(run: str | Path) -> list[Policy]:
    """The final policy of every ``seed_<n>`` of a ``civic train`` run directory, by seed; a run
    without one, a seed directory that holds no policy, or a seed not finished (a checkpoint short
    of its iterations, no ``policy.json``) is a ValueError naming it."""
    seeds = sorted((p for p in Path(run).glob("seed_*") if p.is_dir() and p.name[5:].isdigit() and p.name[5:].isascii()),
                   key=lambda p: int(p.name[5:]))
    if not seeds:
        raise ValueError(f"run: {run} holds no seed_<n> directory (expected a civic train run directory)")
    # a seed still training (or cut short) has a checkpoint but no final policy yet: each read once
    checkpoints = {seed: read_json_object(seed / "checkpoint.json", "run") for seed in seeds
                   if not (seed / "policy.json").is_file() and (seed / "checkpoint.json").is_file()}
    for seed, state in checkpoints.items():
        config = state.get("config")
        total = config.get("iterations") if isinstance(config, dict) else None
        if not isinstance(total, int) or state.get("iteration") != total + 1:
            raise ValueError(f"run: {seed} has not finished (its checkpoint at iteration "
                             f"{state.get('iteration')!r:.20} of {total!r:.20}, no policy.json); expected a "
                             f"finished seed's final policy")
    try:
        return [_checkpoint_policy(seed / "checkpoint.json", checkpoints[seed]) if seed in checkpoints
                else load_policy(seed) for seed in seeds]
    except OSError as err:
        raise ValueError(str(err)) from None


def tasks_of(policies: Sequence[Policy]) -> tuple[TaskSpec, ...]:
    """The tasks ``policies`` roll out on, one per name, for a client that serves them (a task file's
    variant included); two different task files of one name are a ValueError naming both."""
    tasks: dict[str, TaskSpec] = {}
    for policy in policies:
        spec = policy.spec
        known = tasks.setdefault(spec.name, spec)
        if known.identity != spec.identity:
            raise ValueError(f"task: two different task files named {spec.name!r}: {known.path} and {spec.path}; "
                             f"expected one file per task name")
    return tuple(tasks.values())


def policy_rollouts(policy: Policy, client: RolloutClient, frictions: Sequence[float],
                    fed: Sequence[float] | None = None) -> list[RolloutReply]:
    """Roll out ``policy``'s mean for the context ``fed[i]`` (default: the friction itself) where
    the friction truly is ``frictions[i]``, one episode each, through ``client``. A friction (true
    or fed) outside the policy's task's range is a ValueError before any rollout, and so is a
    rollout the gateway refused (its reply has no return)."""
    fed = frictions if fed is None else fed
    spec = policy.spec
    for mu in (*frictions, *fed):
        spec.check_context(float(mu))
    replies = client.run([RolloutRequest(task=spec.name, context=float(mu), params=theta.to_dict())
                          for mu, theta in zip(frictions, policy.controllers_at(fed), strict=True)])
    for reply in replies:
        if reply.return_ is None:
            raise ValueError(f"rollout: refused, {reply.error}")
    return replies
