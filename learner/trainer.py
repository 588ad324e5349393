"""The thesis's training protocol (4.2): per iteration, ``rollouts`` episodes with contexts from
U[context_min, context_max] (the task's context range by default; ``context_sampling`` may spread
them otherwise: ``training_contexts``), each with parameters sampled from the search distribution and passed through the
stable transformation; a REPS update; then the policy's mean evaluated on ``eval_contexts``
fresh contexts (success rate, mean return). Iteration 0 is the initial policy's evaluation, so
every per-iteration list of the history starts with it (training entries there are None).

Every rollout is a line of ``rollouts.jsonl``; after every iteration a checkpoint holds the
learner's state, the generator's state, the history, the number of log lines and the SHA-256 of
those lines, written atomically (write then rename). A killed run resumes exactly: the log is
cut back to the checkpoint's length first. The checkpoint is checked, not trusted: its fields
and their types, its config against this run's, the learner's arrays against the config's
feature and parameter counts (shapes, finite, covariances positive definite), the history's
length against its iteration, the log's line count and digest against it, every
iteration's train and eval means in the log against the history, and the learner's kept batches
(contexts, features, parameters, returns) against the log's last training batches. A mismatch (a
deleted or truncated log, an edited history, kept batch or ``W``) is a ValueError naming the file and the field, never
a silent resume, and changes no file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gateway.files import write_atomic
from gateway.protocol import RolloutReply, RolloutRequest, new_run_id
from learner.clients import RolloutClient
from learner.features import RBF
from learner.parameterization import VARIANTS, ImpedanceFamily, family_for
from learner.reps import CONTEXT_FITS, CONTEXT_TESTS, CREPS, EREPS, LEAST_CONTEXT_ALPHA, PERMUTATIONS, SHARED_WEIGHTS, SHRINKAGES
from robots import load_robot
from safety import ParamsRejected, validate_params
from tasks import TaskSpec, load_task

ALGOS = ("creps", "ereps")
CREPS_CONTEXT_RIDGE = 0.1  # the default ridge on CREPS's context features (docs/RESULTS.md: the ablation)
CREPS_CONTEXT_FIT = "residual"  # CREPS's default update of its context weights (docs/RESULTS.md section 7)
CREPS_CONTEXT_EPSILON = 0.01  # the default KL bound of the residual fit's context step (docs/RESULTS.md section 7)
CREPS_CONTEXT_ALPHA = 0.01  # the default level of the residual fit's context test (docs/RESULTS.md section 7)
CONTEXT_SAMPLINGS = ("uniform", "stratified", "ends")  # TrainConfig.context_sampling (training_contexts)
KL_GRID_MAX = 10_000  # contexts the step bound may be measured over (TrainConfig.kl_grid)
HISTORY_KEYS = ("eval_success", "eval_return", "train_return", "train_success", "kl", "kl_step", "kappa", "ess")
_CHECKPOINT_KEYS = {"config": dict, "iteration": int, "learner": dict, "rng": dict, "history": dict,
                    "log_lines": int, "log_sha256": str}


@dataclass(frozen=True)
class TrainConfig:
    """One training run: task, algorithm, seed and the protocol's numbers. ``reuse`` earlier
    batches are kept with importance weights; ``bound_step`` holds each update's policy KL to
    ``epsilon``; ``prior_strength`` adds a fixed pull of each fit toward the previous policy;
    ``n_rbf`` radial-basis features (plus a bias) for CREPS; ``family`` the learned subspace of
    eq. 3.1 (``reduced`` or ``full``); ``init_std`` the initial standard deviation of every entry
    of ``z``, ``min_std`` the least the search may shrink to along any direction (an exploration
    floor, at most ``init_std``); ``kl_grid`` > 0 measures CREPS's step bound over that many
    contexts spread over the context range (0: over the samples' contexts; at most
    ``KL_GRID_MAX``, beyond which the mean over the grid no longer changes but every bisection step
    of the bound evaluates it); ``context_ridge`` shrinks CREPS's weights of the context features
    toward zero in every fit (a ridge; None: ``CREPS_CONTEXT_RIDGE`` for CREPS, 0 for EREPS, which
    has no context features: another value is refused for it); ``context_shrinkage`` "loocv"
    chooses that ridge per update by leave-one-out cross-validation instead (``learner.reps``);
    ``dual_context`` false (joint fit only) weighs CREPS's samples by the episodic dual (EREPS's
    weights); ``context_fit`` "residual" (None: ``CREPS_CONTEXT_FIT`` for CREPS, "joint" for EREPS)
    gives CREPS's context-free part EREPS's step (with the default ``shared_weights``) and fits the
    context weights to what it leaves, their own step bounded by ``context_epsilon`` (None:
    ``CREPS_CONTEXT_EPSILON``), "joint" fits both in one step (``learner.reps``); ``context_alpha`` below 1 (residual fit only; None: ``CREPS_CONTEXT_ALPHA`` for
    its default, 1 otherwise) holds the context weights until a permutation test of the kept samples
    at that level has shown a context effect, 1 opens their step from the first update, as before the
    test existed (``learner.reps``); ``context_open_success`` (with the test; None: the test alone)
    opens the context step for good once a training batch seats at least that fraction of its
    rollouts (that batch's own update takes the step), the test or not: the context-free search
    first, the context weights once it seats (docs/RESULTS.md section 7); ``context_test`` the test's
    statistic (``learner.reps``: "episodic", the default's; "halves", the kept samples split at their
    median context; another than "episodic" only with the test); ``context_open_std`` (with the test;
    None: none) widens the covariance to at least that standard deviation in every direction at the
    update whose test opens the context step (``learner.reps``; not with ``context_open_success``, whose
    opening skips the test); ``shared_weights``
    "contextual" (residual fit only) fits the
    context-free part by the contextual dual's weights instead of the episodic dual's (an ablation);
    ``context_sampling`` how a training batch's frictions are drawn (``training_contexts``: "uniform",
    the thesis's; "stratified"; "ends"); ``k0_ref`` (N/m), if given, is the initial mean's stiffness near the goal (a cold start is a small one); ``context_min`` and
    ``context_max`` bound the frictions that training and evaluation draw from (and CREPS's step
    grid spans), within the task's context range (None: its ends): equal, a policy for one part.
    CREPS's features always span the task's range, so a policy from a narrower range is a policy
    of the same shape. ``task`` is a shipped task's name or a task file's path (kept absolute);
    ``spec`` is the loaded task, whose ``name`` the rollout requests carry."""

    task: str
    algo: str
    seed: int
    iterations: int = 25
    rollouts: int = 10
    eval_contexts: int = 10
    epsilon: float = 1.0
    reuse: int = 3
    prior_strength: float = 0.0
    bound_step: bool = True
    family: str = "full"
    n_rbf: int = 2
    rbf_overlap: float = 1.0
    init_std: float = 0.7
    min_std: float = 0.0007
    kl_grid: int = 25
    context_ridge: float | None = None
    context_shrinkage: str = "fixed"
    dual_context: bool = True
    context_fit: str | None = None
    context_epsilon: float | None = None
    context_alpha: float | None = None
    context_open_success: float | None = None
    context_test: str = "episodic"
    context_open_std: float | None = None
    shared_weights: str = "episodic"
    context_sampling: str = "uniform"
    k0_ref: float | None = None
    context_min: float | None = None
    context_max: float | None = None

    def __post_init__(self) -> None:
        spec = load_task(self.task)
        if Path(self.task).suffix or len(Path(self.task).parts) > 1:
            object.__setattr__(self, "task", str(spec.path))
        low, high = spec.context.range
        for name, end in (("context_min", low), ("context_max", high)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, end)
        if self.algo not in ALGOS:
            raise ValueError(f"algo: expected one of {ALGOS}, got {self.algo!r}")
        if self.context_ridge is None:
            object.__setattr__(self, "context_ridge", CREPS_CONTEXT_RIDGE if self.algo == "creps" else 0.0)
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise ValueError(f"seed: expected an integer in [0, 2**63), got {self.seed!r}")
        for name, least, most in (("iterations", 1, None), ("rollouts", 1, None), ("eval_contexts", 1, None),
                                  ("reuse", 0, None), ("kl_grid", 0, KL_GRID_MAX), ("n_rbf", 1, None)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < least or (most is not None and value > most):
                bound = f"of at least {least}" if most is None else f"from {least} to {most}"
                raise ValueError(f"{name}: expected an integer {bound}, got {value!r}")
        for name, positive in (("epsilon", True), ("prior_strength", False), ("rbf_overlap", True),
                               ("init_std", True), ("min_std", True), ("context_ridge", False)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and (value > 0 if positive else value >= 0)):
                raise ValueError(f"{name}: expected a {'positive' if positive else 'non-negative'} finite number, "
                                 f"got {value!r}")
        if self.min_std > self.init_std:
            raise ValueError(f"min_std: expected min_std <= init_std ({self.init_std!r}: the floor of the search's "
                             f"standard deviation cannot lie above its start), got {self.min_std!r}")
        for name in ("bound_step", "dual_context"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected true or false, got {getattr(self, name)!r}")
        if self.context_shrinkage not in SHRINKAGES:
            raise ValueError(f"context_shrinkage: expected one of {list(SHRINKAGES)}, got {self.context_shrinkage!r}")
        if self.context_fit is None:
            object.__setattr__(self, "context_fit", CREPS_CONTEXT_FIT if self.algo == "creps" else "joint")
        if self.context_fit == "residual" and self.context_epsilon is None:
            object.__setattr__(self, "context_epsilon", CREPS_CONTEXT_EPSILON)
        if self.context_fit not in CONTEXT_FITS:
            raise ValueError(f"context_fit: expected one of {list(CONTEXT_FITS)}, got {self.context_fit!r}")
        if self.context_epsilon is not None and not (isinstance(self.context_epsilon, (int, float))
                                                     and not isinstance(self.context_epsilon, bool)
                                                     and math.isfinite(self.context_epsilon) and self.context_epsilon > 0):
            raise ValueError(f"context_epsilon: expected a positive finite KL bound or none, got {self.context_epsilon!r}")
        if self.algo == "ereps" and (self.context_fit != "joint" or self.context_epsilon is not None):
            raise ValueError(f"context_fit, context_epsilon: EREPS has no context features to fit; expected 'joint' "
                             f"and none, got {self.context_fit!r} and {self.context_epsilon!r}")
        if self.algo == "creps" and self.context_fit == "joint" and self.context_epsilon is not None:
            raise ValueError(f"context_epsilon: bounds the context weights' own step of context_fit 'residual' only; "
                             f"expected none with context_fit 'joint', got {self.context_epsilon!r}")
        if self.context_alpha is None:
            residual = self.algo == "creps" and self.context_fit == "residual"
            object.__setattr__(self, "context_alpha", CREPS_CONTEXT_ALPHA if residual else 1.0)
        if not (isinstance(self.context_alpha, (int, float)) and not isinstance(self.context_alpha, bool)
                and (self.context_alpha == 1.0 or (0.0 < self.context_alpha < 1.0 and self.context_fit == "residual"))):
            raise ValueError(f"context_alpha: expected 1 (no test) or a test level in (0, 1) for CREPS's context_fit "
                             f"'residual', got {self.context_alpha!r} ({self.algo}, context_fit {self.context_fit!r})")
        if self.context_alpha < LEAST_CONTEXT_ALPHA:
            raise ValueError(f"context_alpha: expected a test level of at least {LEAST_CONTEXT_ALPHA:g} (the least "
                             f"p-value of the test's {PERMUTATIONS} permutations: a lower level never opens the context "
                             f"step) or 1 (no test), got {self.context_alpha!r}")
        if self.context_open_success is not None and not (
                isinstance(self.context_open_success, (int, float)) and not isinstance(self.context_open_success, bool)
                and 0.0 < self.context_open_success <= 1.0 and self.context_alpha < 1.0):
            raise ValueError(f"context_open_success: expected a batch success fraction in (0, 1] with CREPS's context "
                             f"test (context_alpha below 1: without it the context step is open from the start) or "
                             f"none, got {self.context_open_success!r} ({self.algo}, context_alpha {self.context_alpha!r})")
        if not isinstance(self.context_test, str) or self.context_test not in CONTEXT_TESTS:
            raise ValueError(f"context_test: expected one of {list(CONTEXT_TESTS)}, got {self.context_test!r}")
        if self.context_test != "episodic" and self.context_alpha == 1.0:
            raise ValueError(f"context_test: the statistic of CREPS's context test; expected 'episodic' without the "
                             f"test (context_alpha 1), got {self.context_test!r} ({self.algo}, context_alpha 1)")
        if self.context_open_std is not None and not (
                isinstance(self.context_open_std, (int, float)) and not isinstance(self.context_open_std, bool)
                and math.isfinite(self.context_open_std) and self.context_open_std > 0 and self.context_alpha < 1.0):
            raise ValueError(f"context_open_std: expected a positive standard deviation with CREPS's context test "
                             f"(context_alpha below 1) or none, got {self.context_open_std!r} ({self.algo}, "
                             f"context_alpha {self.context_alpha!r})")
        if self.context_open_std is not None and not 0.0 < float(self.context_open_std) * float(self.context_open_std) < math.inf:
            raise ValueError(f"context_open_std: expected a standard deviation whose square (the floor of every "
                             f"eigenvalue) is a positive finite variance, got {self.context_open_std!r}")
        if self.context_open_std is not None and self.context_open_success is not None:
            raise ValueError(f"context_open_std: widens at the update whose test opens the context step, which a batch's "
                             f"success (context_open_success) opening it first skips; expected none with "
                             f"context_open_success, got {self.context_open_std!r} (context_open_success "
                             f"{self.context_open_success!r})")
        if self.context_fit == "residual" and not self.dual_context:
            raise ValueError(f"dual_context: CREPS's context_fit 'residual' fits the context weights by the contextual "
                             f"dual; expected true with it (or context_fit 'joint'), got {self.dual_context!r}")
        if self.shared_weights not in SHARED_WEIGHTS:
            raise ValueError(f"shared_weights: expected one of {list(SHARED_WEIGHTS)}, got {self.shared_weights!r}")
        if self.shared_weights != "episodic" and self.context_fit != "residual":
            raise ValueError(f"shared_weights: weighs the context-free part of CREPS's context_fit 'residual' only; "
                             f"expected 'episodic' ({self.algo}, context_fit {self.context_fit!r}), "
                             f"got {self.shared_weights!r}")
        if self.algo == "ereps" and self.context_shrinkage != "fixed":
            raise ValueError(f"context_shrinkage: EREPS has no context features to shrink; expected 'fixed' or none "
                             f"given, got {self.context_shrinkage!r}")
        if self.algo == "ereps" and self.context_ridge != 0:
            raise ValueError(f"context_ridge: EREPS has no context features to ridge; expected 0 or none given, "
                             f"got {self.context_ridge!r}")
        if not isinstance(self.context_sampling, str) or self.context_sampling not in CONTEXT_SAMPLINGS:
            raise ValueError(f"context_sampling: expected one of {list(CONTEXT_SAMPLINGS)}, got {self.context_sampling!r}")
        if self.k0_ref is not None:
            if not (isinstance(self.k0_ref, (int, float)) and math.isfinite(self.k0_ref) and self.k0_ref > 0):
                raise ValueError(f"k0_ref: expected a positive stiffness (N/m), got {self.k0_ref!r}")
            _check_initial_controller(self)
        for name in ("context_min", "context_max"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and low <= value <= high):
                raise ValueError(f"{name}: expected a {spec.context.description} in {[low, high]}, got {value!r}")
        if self.context_min > self.context_max:
            raise ValueError(f"context_min: expected at most context_max ({self.context_max!r}), got {self.context_min!r}")
        if self.family not in VARIANTS:
            raise ValueError(f"family: expected one of {VARIANTS}, got {self.family!r}")

    @property
    def spec(self) -> TaskSpec:
        """The task, loaded (``tasks.load_task``: read again only when its file changed)."""
        return load_task(self.task)


# TrainConfig fields only CREPS reads, for its context features and its update (EREPS has no context features)
CREPS_ONLY_FIELDS = ("n_rbf", "rbf_overlap", "kl_grid", "context_ridge", "context_shrinkage", "dual_context",
                     "context_fit", "context_epsilon", "context_alpha", "context_open_success", "context_test",
                     "context_open_std", "shared_weights")


# Fields added to TrainConfig after runs were made, with the value that reproduces what those runs
# did: a checkpoint or manifest without the field is read with it (min_std 0.0007 is 1e-3 of the
# initial 0.7, the floor before the field; kl_grid 0 the step bound over the samples' contexts).
EARLIER_FIELDS = {"min_std": 0.0007, "kl_grid": 0, "context_ridge": 0.0, "context_min": 0.3, "context_max": 1.5,
                  "context_shrinkage": "fixed", "dual_context": True, "context_fit": "joint",
                  "context_epsilon": None, "context_alpha": 1.0, "context_open_success": None, "context_test": "episodic",
                  "context_open_std": None,
                  "shared_weights": "episodic", "context_sampling": "uniform"}


def with_earlier_fields(config: dict) -> dict:
    """``config`` (a stored TrainConfig as a dict) with the fields added since, at their earlier values."""
    return {**{k: v for k, v in EARLIER_FIELDS.items() if k not in config}, **config} if isinstance(config, dict) else config


def training_contexts(config: TrainConfig, rng: np.random.Generator) -> NDArray[np.float64]:
    """The frictions of one training batch of ``config.rollouts`` over ``[context_min, context_max]``:
    "uniform" draws each independently (the thesis's context distribution mu(s), chapter 4); "stratified"
    draws one uniformly within each of ``rollouts`` equal strata of the range, in their order (a
    rollout picked at random from the batch still has a uniform friction, the batch spread evenly);
    "ends" puts half the batch at each end of the range (an odd one at an end drawn at random): the
    design that shows a difference between the ends best."""
    low, high, n = config.context_min, config.context_max, config.rollouts
    if config.context_sampling == "uniform":
        return rng.uniform(low, high, n)
    if config.context_sampling == "stratified":
        return low + (high - low) * (np.arange(n) + rng.uniform(size=n)) / n
    bounds = np.array([low, high], dtype=float)  # frictions also where the range was given as integers
    ends = np.repeat(bounds, n // 2)
    return np.append(ends, rng.choice(bounds)) if n % 2 else ends


def _check_initial_controller(config: TrainConfig) -> None:
    """The initial mean's controller must pass the safety layer of the task's robot, or every
    rollout would be refused (thesis 2.3.2 conditions and the robot's bounds)."""
    try:
        family = family_of(config)
        validate_params(family.to_theta(np.zeros(family.size)), load_robot(config.spec.robot).limits, family.dim)
    except (ParamsRejected, ValueError, FloatingPointError) as err:
        raise ValueError(f"k0_ref: {config.k0_ref!r} N/m makes an initial controller the safety layer refuses "
                         f"({err})") from None


def family_of(config: TrainConfig) -> ImpedanceFamily:
    """The task's learned parameterisation, with the configured initial stiffness."""
    return family_for(config.task, config.family, config.k0_ref)


def update_options(config: TrainConfig, size: int) -> dict:
    """The REPS update's options of ``config`` for a parameter vector of ``size`` entries (the
    context grid and ridge only for CREPS)."""
    options = dict(epsilon=config.epsilon, reuse=config.reuse, prior_strength=config.prior_strength,
                   bound_step=config.bound_step, min_std=np.full(size, config.min_std))
    if config.algo == "creps":
        grid = np.linspace(config.context_min, config.context_max, config.kl_grid) if config.kl_grid else None
        options.update(kl_contexts=grid, context_ridge=config.context_ridge, context_shrinkage=config.context_shrinkage,
                       dual_context=config.dual_context, context_fit=config.context_fit,
                       context_epsilon=config.context_epsilon,
                       context_alpha=None if config.context_alpha == 1.0 else config.context_alpha,
                       shared_weights=config.shared_weights, context_test=config.context_test,
                       context_open_std=config.context_open_std)
    return options


def make_learner(config: TrainConfig) -> CREPS:
    """The configured search distribution over the task's learned parameters."""
    family = family_of(config)
    mean0, cov0 = np.zeros(family.size), config.init_std**2 * np.eye(family.size)
    options = update_options(config, family.size)
    if config.algo == "ereps":
        return EREPS(mean0, cov0, **options)
    features = RBF.spanning(*config.spec.context.range, config.n_rbf, overlap=config.rbf_overlap)
    return CREPS(mean0, cov0, features, **options)


def checked_log_prefix(log_path: Path, lines: int, sha256: str) -> bytes:
    """The first ``lines`` complete lines of a run's rollout log, if their SHA-256 is the checkpoint's
    ``sha256``; a ValueError naming the log and the check it fails otherwise (missing, short, edited)."""
    try:
        held = log_path.read_bytes().splitlines(keepends=True)
    except FileNotFoundError:
        raise ValueError(f"{log_path} is missing; the checkpoint counts {lines} rollouts") from None
    complete = [line for line in held[:lines] if line.endswith(b"\n")]
    if len(complete) < lines:
        raise ValueError(f"{log_path} holds {len(complete)} complete rollouts, the checkpoint counts {lines}")
    prefix = b"".join(complete)
    if hashlib.sha256(prefix).hexdigest() != sha256:
        raise ValueError(f"{log_path}: its first {lines} lines differ from those the checkpoint recorded")
    return prefix


class Trainer:
    """Runs ``config`` through ``client``, writing into ``out_dir``."""

    def __init__(self, config: TrainConfig, client: RolloutClient, out_dir: str | Path) -> None:
        self.config = config
        self.client = client
        self.run_id = new_run_id()  # in front of every request id: ids never repeat across runs (a resume included)
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.family = family_of(config)
        self.learner = make_learner(config)
        self.rng = np.random.default_rng(config.seed)
        self.iteration = 0
        self.history: dict[str, list] = {key: [] for key in HISTORY_KEYS}
        self.log_lines = 0
        self._log_hash = hashlib.sha256()
        self._resume()

    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.json"

    @property
    def log_path(self) -> Path:
        return self.out / "rollouts.jsonl"

    def _resume(self) -> None:
        if not self.checkpoint_path.exists():  # a first iteration cut short: start over, keeping its log
            if self.log_path.is_file() and self.log_path.stat().st_size > 0:
                kept = self.log_path.with_name(f"{self.log_path.name}.{time.strftime('%Y%m%dT%H%M%S')}.without-checkpoint")
                self.log_path.rename(kept)
                logging.getLogger("civic.train").warning("%s has no checkpoint.json: its rollouts were moved to %s "
                                                          "and the seed starts over", self.out, kept.name)
            write_atomic(self.log_path, "")
            return
        state = self._read_checkpoint()
        if with_earlier_fields(state["config"]) != asdict(self.config):
            raise ValueError(f"checkpoint {self.checkpoint_path}: written by config {state['config']}, "
                             f"expected {asdict(self.config)}; use another --out")
        prefix, records = self._verify_log(state)
        try:  # checked against this config's features and parameters before anything is changed
            self.learner.load_state_dict(state["learner"])
        except ValueError as err:
            raise self._corrupt(f"learner.{err}") from None
        self._verify_kept(state, records)
        try:
            self.rng.bit_generator.state = state["rng"]
        except (KeyError, TypeError, ValueError) as err:
            raise self._corrupt(f"generator state unreadable ({type(err).__name__}: {err!s:.80})") from None
        self.iteration = state["iteration"]
        self.history = state["history"]
        self.log_lines = state["log_lines"]
        self._log_hash = hashlib.sha256(prefix)
        with open(self.log_path, "rb+") as log:  # drop the half batch a kill left after the checkpoint
            log.truncate(len(prefix))

    def _corrupt(self, what: str) -> ValueError:
        return ValueError(f"checkpoint {self.checkpoint_path}: {what}; the run directory is inconsistent, "
                          f"resume from a copy you trust or use another --out")

    def _read_checkpoint(self) -> dict:
        try:
            state = json.loads(self.checkpoint_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise self._corrupt(f"unreadable ({type(err).__name__}: {err!s:.80})") from None
        if not isinstance(state, dict):
            raise self._corrupt("expected a JSON object")
        for key, kind in _CHECKPOINT_KEYS.items():
            if key not in state:
                raise self._corrupt(f"missing {key!r}")
            if not isinstance(state[key], kind) or isinstance(state[key], bool):
                raise self._corrupt(f"{key}: expected {kind.__name__}, got {str(state[key])!r:.60}")
        iteration, history = state["iteration"], state["history"]
        if not 0 < iteration <= self.config.iterations + 1:  # evaluations done: iteration 0 and the updates
            raise self._corrupt(f"iteration: expected 1 to {self.config.iterations + 1}, got {iteration}")
        if sorted(history) != sorted(HISTORY_KEYS):
            raise self._corrupt(f"history: expected keys {list(HISTORY_KEYS)}, got {sorted(history)}")
        for key, values in history.items():
            if not isinstance(values, list) or len(values) != iteration:
                raise self._corrupt(f"history.{key}: expected {iteration} values (one per iteration), "
                                    f"got {len(values) if isinstance(values, list) else values!r:.40}")
            first = values[:1] if key.startswith("eval") else [v for v in values[:1] if v is not None]
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in first + values[1:]):
                raise self._corrupt(f"history.{key}: expected numbers (None for training at iteration 0), "
                                    f"got {values!r:.60}")
        per_iteration = self.config.rollouts + self.config.eval_contexts
        expected = self.config.eval_contexts + (iteration - 1) * per_iteration
        if state["log_lines"] != expected:
            raise self._corrupt(f"log_lines: expected {expected} for iteration 0 and {iteration - 1} updates, "
                                f"got {state['log_lines']}")
        return state

    def _verify_log(self, state: dict) -> tuple[bytes, list[dict]]:
        """The log's first ``log_lines`` lines, checked against the checkpoint (count, digest, means), and
        their rows."""
        try:
            prefix = checked_log_prefix(self.log_path, state["log_lines"], state["log_sha256"])
        except ValueError as err:
            raise self._corrupt(str(err)) from None
        records = [json.loads(line) for line in prefix.splitlines()]
        for i in range(state["iteration"]):
            for kind, r_key, s_key in (("train", "train_return", "train_success"), ("eval", "eval_return", "eval_success")):
                batch = [r for r in records if r["iteration"] == i and r["kind"] == kind]
                if i == 0 and kind == "train":  # iteration 0 evaluates the initial policy only
                    if batch or state["history"][r_key][0] is not None or state["history"][s_key][0] is not None:
                        raise self._corrupt(f"history of iteration 0 (the initial policy's evaluation): expected no "
                                            f"training rollouts and None for {r_key}, {s_key}")
                    continue
                returns = float(np.mean([r["return"] for r in batch])) if batch else math.nan
                success = float(np.mean([r["success"] for r in batch])) if batch else math.nan
                if not (math.isclose(returns, state["history"][r_key][i], rel_tol=1e-12)
                        and math.isclose(success, state["history"][s_key][i], rel_tol=1e-12)):
                    raise self._corrupt(f"history of iteration {i} ({r_key} {state['history'][r_key][i]!r:.20}, "
                                        f"{s_key} {state['history'][s_key][i]!r:.20}) does not match its "
                                        f"{kind} rollouts in {self.log_path.name} ({returns:.6g}, {success:.3g})")
        return prefix, records

    def _verify_kept(self, state: dict, records: list[dict]) -> None:
        """The learner's kept batches, as loaded, against the last training batches of the checked log:
        as many as the updates done keep, each one's contexts, parameters and returns those logged
        (its features those of the logged contexts), so an edited or reordered batch is refused."""
        batches = self.learner.kept_batches()
        updates = state["iteration"] - 1
        expected = min(updates, self.learner.reuse + 1)
        if len(batches) != expected:
            raise self._corrupt(f"learner.history: expected {expected} kept batches (the last of {updates} updates), "
                                f"got {len(batches)}")
        for i, (features, params, returns, contexts) in enumerate(batches):
            iteration = updates - expected + 1 + i
            rows = [r for r in records if r["iteration"] == iteration and r["kind"] == "train"]
            try:
                logged = [np.array([r[key] for r in rows], dtype=float) for key in ("context", "z", "return")]
            except (KeyError, TypeError, ValueError) as err:
                raise self._corrupt(f"{self.log_path.name}: iteration {iteration}'s train rollouts unreadable "
                                    f"({type(err).__name__}: {err!s:.60})") from None
            for name, held, log in (("contexts", contexts, logged[0]), ("params", params, logged[1]),
                                    ("returns", returns, logged[2])):
                if held is not None and not (held.shape == log.shape and np.array_equal(held, log)):
                    raise self._corrupt(f"learner.history[{i}].{name}: expected iteration {iteration}'s train "
                                        f"rollouts in {self.log_path.name}, got {held.tolist()!r:.60}")
            logged_features = self.learner._psi(logged[0])
            if features.shape != logged_features.shape or not np.allclose(features, logged_features, rtol=1e-12, atol=1e-12):
                raise self._corrupt(f"learner.history[{i}].features: expected the features of iteration {iteration}'s "
                                    f"train contexts in {self.log_path.name}")

    def _checkpoint(self) -> None:
        with self.log_path.open("rb") as log:  # the lines the checkpoint counts are on disk before it
            os.fsync(log.fileno())
        state = {"config": asdict(self.config), "iteration": self.iteration, "learner": self.learner.state_dict(),
                 "rng": self.rng.bit_generator.state, "history": self.history, "log_lines": self.log_lines,
                 "log_sha256": self._log_hash.hexdigest()}
        write_atomic(self.checkpoint_path, json.dumps(state))

    def _rollouts(self, kind: str, contexts: np.ndarray, z: np.ndarray) -> list[RolloutReply]:
        requests = [RolloutRequest(task=self.config.spec.name, context=float(c), params=self.family.to_theta(zi).to_dict(),
                                   request_id=f"{self.run_id}-{self.config.seed}-{self.iteration}-{kind}-{i}",
                                   seed=self.config.seed)
                    for i, (c, zi) in enumerate(zip(contexts, z))]
        replies = self.client.run(requests)
        errors = [r.error for r in replies if r.error and r.aborted is None]
        if errors:
            raise RuntimeError(f"gateway refused rollouts: {errors[0]}")
        with self.log_path.open("a") as log:
            for c, zi, reply in zip(contexts, z, replies):
                line = json.dumps({
                    "iteration": self.iteration, "kind": kind, "context": float(c), "z": zi.tolist(),
                    **self.family.summary(zi), "return": reply.return_, "success": reply.success,
                    "insertion_time_s": reply.insertion_time_s, "aborted": reply.aborted,
                    "peak_torque": reply.peak_torque}) + "\n"
                log.write(line)
                self._log_hash.update(line.encode())
                self.log_lines += 1
        return replies

    def _evaluate(self, record: dict) -> dict:
        """Roll out the policy's mean on fresh contexts; complete and store ``record``, checkpoint."""
        eval_contexts = self.rng.uniform(self.config.context_min, self.config.context_max, self.config.eval_contexts)
        eval_z = np.atleast_2d(self.learner.mean(eval_contexts))
        eval_replies = self._rollouts("eval", eval_contexts, eval_z)
        record = {"eval_success": float(np.mean([r.success for r in eval_replies])),
                  "eval_return": float(np.mean([r.return_ for r in eval_replies])), **record}
        for key in HISTORY_KEYS:
            self.history[key].append(record[key])
        self.iteration += 1
        self._checkpoint()
        return record

    def step(self) -> dict:
        """One iteration: sample, roll out, update, evaluate, checkpoint (iteration 0: evaluate only)."""
        if self.iteration == 0:
            return self._evaluate(dict.fromkeys(HISTORY_KEYS[2:]))
        contexts = training_contexts(self.config, self.rng)
        z = self.learner.sample(contexts, self.rng)
        replies = self._rollouts("train", contexts, z)
        returns = np.array([r.return_ for r in replies])
        success = float(np.mean([r.success for r in replies]))
        if self.config.context_open_success is not None and success >= self.config.context_open_success:
            self.learner.context_open = True
        info = self.learner.update(contexts, z, returns)
        return self._evaluate({"train_return": float(returns.mean()), "train_success": success,
                               "kl": info.kl, "kl_step": info.kl_step, "kappa": info.kappa, "ess": info.ess})

    def run(self, on_iteration=None) -> dict:
        """Iterate until ``config.iterations`` updates are done (resuming where a checkpoint left off)."""
        while self.iteration <= self.config.iterations:
            record = self.step()
            if on_iteration is not None:
                on_iteration(self.iteration, record)
        return self.history

    def policy_gains(self, contexts) -> list[dict]:
        """The readable gains (``ImpedanceFamily.summary``) of the policy's mean at each context."""
        return [self.family.summary(z) for z in np.atleast_2d(self.learner.mean(np.asarray(contexts, dtype=float)))]
