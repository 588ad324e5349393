"""A trained policy as a file: the CREPS search distribution (thesis 2.1.3, ``N(W^T psi(s),
Sigma)``), its context features and the learned parameterisation it lives in, so that a session on
a robot can start from "a better initialization ... obtained from simulation results" (thesis
ch. 5). ``civic train`` writes ``policy.json`` (the seed with the best final evaluation return)
and ``seed_<n>/policy.json``; ``load_policy`` takes such a file or a directory holding one (or a
seed directory's ``checkpoint.json``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from learner.features import RBF
from gateway.files import write_atomic
from learner.parameterization import ImpedanceFamily, family_for
from learner.reps import CREPS, EREPS
from learner.trainer import TrainConfig, Trainer, make_learner

KIND = "civic.policy"
SCHEMA = 1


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
        """Validate ``data``; a bad field is a ValueError naming it."""
        if not isinstance(data, dict) or data.get("kind") != KIND or data.get("schema") != SCHEMA:
            raise ValueError(f"{where}: expected a civic policy (kind {KIND!r}, schema {SCHEMA}), "
                             f"got kind {data.get('kind') if isinstance(data, dict) else data!r:.40}")
        for name in ("task", "algo", "W", "cov", "family"):
            if name not in data:
                raise ValueError(f"{where}.{name}: missing")
        W, cov = np.asarray(data["W"], dtype=float), np.asarray(data["cov"], dtype=float)
        if W.ndim != 2 or cov.shape != (W.shape[1], W.shape[1]) or not (np.all(np.isfinite(W)) and np.all(np.isfinite(cov))):
            raise ValueError(f"{where}.W, cov: expected finite (m, d) and (d, d) arrays, got {W.shape} and {cov.shape}")
        centers = data.get("centers")
        if (centers is None) != (data["algo"] == "ereps") or centers is not None and len(centers) + 1 != W.shape[0]:
            raise ValueError(f"{where}.centers: expected {W.shape[0] - 1} RBF centres for algo {data['algo']!r}, got {centers!r:.60}")
        return cls(task=data["task"], algo=data["algo"], W=tuple(map(tuple, W.tolist())), cov=tuple(map(tuple, cov.tolist())),
                   centers=None if centers is None else tuple(float(c) for c in centers),
                   width=None if centers is None else float(data["width"]), family=dict(data["family"]),
                   source=dict(data.get("source", {})))

    def impedance_family(self) -> ImpedanceFamily:
        """The family the policy lives in, from its ``task``, ``variant`` and initial ``k0``."""
        return family_for(**self.family)

    def learner(self, **options) -> CREPS:
        """A fresh learner whose search distribution is this policy's (no reused batches), with
        the update's ``options`` (``learner.trainer.update_options``; EREPS takes no context grid
        or ridge)."""
        W, cov = np.asarray(self.W), np.asarray(self.cov)
        if self.centers is None:
            options = {k: v for k, v in options.items() if k not in ("kl_contexts", "context_ridge")}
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
            state = json.loads((path / "checkpoint.json").read_text())
            config = TrainConfig(**state["config"])
            learner = make_learner(config)
            learner.load_state_dict(state["learner"])
            return policy_of(config, learner, {"run": str(path), "iteration": state["iteration"]})
        else:
            raise FileNotFoundError(f"init: {path} holds neither policy.json nor checkpoint.json "
                                    f"(expected a civic train run directory or a policy file)")
    if not path.is_file():
        raise FileNotFoundError(f"init: no such policy file or run directory: {path}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"init: {path}: expected a JSON policy file, {err}") from None
    return Policy.from_dict(data, str(path))
