"""The thesis's training protocol (4.2): per iteration, ``rollouts`` episodes with contexts from
U[0.3, 1.5], each with parameters sampled from the search distribution and passed through the
stable transformation; a REPS update; then the policy's mean evaluated on ``eval_contexts``
fresh contexts (success rate, mean return). Iteration 0 is the initial policy's evaluation, so
every per-iteration list of the history starts with it (training entries there are None).

Every rollout is a line of ``rollouts.jsonl``; after every iteration a checkpoint holds the
learner's state, the generator's state and the history, from which a killed run resumes
exactly (the log is cut back to the checkpoint's length first).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gateway.protocol import RolloutReply, RolloutRequest
from learner.clients import RolloutClient
from learner.features import RBF
from learner.parameterization import VARIANTS, ImpedanceFamily, family_for
from learner.reps import CREPS, EREPS
from sim_backend.tasks import CONTEXT_RANGE, task_spec

ALGOS = ("creps", "ereps")
HISTORY_KEYS = ("eval_success", "eval_return", "train_return", "train_success", "kl", "kl_step", "kappa", "ess")


@dataclass(frozen=True)
class TrainConfig:
    """One training run: task, algorithm, seed and the protocol's numbers. ``reuse`` earlier
    batches are kept with importance weights; ``bound_step`` holds each update's policy KL to
    ``epsilon``; ``prior_strength`` adds a fixed pull of each fit toward the previous policy;
    ``n_rbf`` radial-basis features (plus a bias) for CREPS; ``family`` the learned subspace of
    eq. 3.1 (``reduced`` or ``full``); ``init_std`` the initial standard deviation of every entry
    of ``z``; ``k0_ref`` (N/m), if given, is the initial mean's stiffness near the goal (a cold
    start is a small one)."""

    task: str
    algo: str
    seed: int
    iterations: int = 25
    rollouts: int = 10
    eval_contexts: int = 10
    epsilon: float = 1.0
    reuse: int = 3
    prior_strength: float = 3.0
    bound_step: bool = True
    family: str = "reduced"
    n_rbf: int = 2
    rbf_overlap: float = 1.0
    init_std: float = 0.7
    k0_ref: float | None = None

    def __post_init__(self) -> None:
        task_spec(self.task)
        if self.algo not in ALGOS:
            raise ValueError(f"algo: expected one of {ALGOS}, got {self.algo!r}")
        for name in ("iterations", "rollouts", "eval_contexts", "n_rbf"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if not self.epsilon > 0:
            raise ValueError(f"epsilon: expected a positive number, got {self.epsilon}")
        if self.k0_ref is not None and not self.k0_ref > 0:
            raise ValueError(f"k0_ref: expected a positive stiffness (N/m), got {self.k0_ref}")
        if self.family not in VARIANTS:
            raise ValueError(f"family: expected one of {VARIANTS}, got {self.family!r}")


def family_of(config: TrainConfig) -> ImpedanceFamily:
    """The task's learned parameterisation, with the configured initial stiffness."""
    return family_for(config.task, config.family, config.k0_ref)


def make_learner(config: TrainConfig) -> CREPS:
    """The configured search distribution over the task's learned parameters."""
    family = family_of(config)
    mean0, cov0 = np.zeros(family.size), config.init_std**2 * np.eye(family.size)
    options = dict(epsilon=config.epsilon, reuse=config.reuse, prior_strength=config.prior_strength,
                   bound_step=config.bound_step)
    if config.algo == "ereps":
        return EREPS(mean0, cov0, **options)
    features = RBF.spanning(*CONTEXT_RANGE, config.n_rbf, overlap=config.rbf_overlap)
    return CREPS(mean0, cov0, features, **options)


class Trainer:
    """Runs ``config`` through ``client``, writing into ``out_dir``."""

    def __init__(self, config: TrainConfig, client: RolloutClient, out_dir: str | Path) -> None:
        self.config = config
        self.client = client
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.family = family_of(config)
        self.learner = make_learner(config)
        self.rng = np.random.default_rng(config.seed)
        self.iteration = 0
        self.history: dict[str, list] = {key: [] for key in HISTORY_KEYS}
        self.log_lines = 0
        self._resume()

    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.json"

    @property
    def log_path(self) -> Path:
        return self.out / "rollouts.jsonl"

    def _resume(self) -> None:
        if not self.checkpoint_path.exists():
            self.log_path.write_text("")
            return
        state = json.loads(self.checkpoint_path.read_text())
        if state["config"] != asdict(self.config):
            raise ValueError(f"checkpoint {self.checkpoint_path}: written by config {state['config']}, "
                             f"expected {asdict(self.config)}; use another --out")
        self.learner.load_state_dict(state["learner"])
        self.rng.bit_generator.state = state["rng"]
        self.iteration = state["iteration"]
        self.history = state["history"]
        self.log_lines = state["log_lines"]
        lines = self.log_path.read_text().splitlines(keepends=True) if self.log_path.exists() else []
        self.log_path.write_text("".join(lines[: self.log_lines]))

    def _checkpoint(self) -> None:
        state = {"config": asdict(self.config), "iteration": self.iteration, "learner": self.learner.state_dict(),
                 "rng": self.rng.bit_generator.state, "history": self.history, "log_lines": self.log_lines}
        tmp = self.checkpoint_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, self.checkpoint_path)

    def _rollouts(self, kind: str, contexts: np.ndarray, z: np.ndarray) -> list[RolloutReply]:
        requests = [RolloutRequest(task=self.config.task, context=float(c), params=self.family.to_theta(zi).to_dict(),
                                   request_id=f"{self.config.seed}-{self.iteration}-{kind}-{i}", seed=self.config.seed)
                    for i, (c, zi) in enumerate(zip(contexts, z))]
        replies = self.client.run(requests)
        errors = [r.error for r in replies if r.error and r.aborted is None]
        if errors:
            raise RuntimeError(f"gateway refused rollouts: {errors[0]}")
        with self.log_path.open("a") as log:
            for c, zi, reply in zip(contexts, z, replies):
                log.write(json.dumps({
                    "iteration": self.iteration, "kind": kind, "context": float(c), "z": zi.tolist(),
                    **self.family.summary(zi), "return": reply.return_, "success": reply.success,
                    "insertion_time_s": reply.insertion_time_s, "aborted": reply.aborted,
                    "peak_torque": reply.peak_torque}) + "\n")
                self.log_lines += 1
        return replies

    def _evaluate(self, record: dict) -> dict:
        """Roll out the policy's mean on fresh contexts; complete and store ``record``, checkpoint."""
        eval_contexts = self.rng.uniform(*CONTEXT_RANGE, self.config.eval_contexts)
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
        contexts = self.rng.uniform(*CONTEXT_RANGE, self.config.rollouts)
        z = self.learner.sample(contexts, self.rng)
        replies = self._rollouts("train", contexts, z)
        returns = np.array([r.return_ for r in replies])
        info = self.learner.update(contexts, z, returns)
        return self._evaluate({"train_return": float(returns.mean()),
                               "train_success": float(np.mean([r.success for r in replies])),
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
