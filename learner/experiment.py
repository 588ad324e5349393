"""A training experiment: one algorithm on one task over several seeds, through one rollout
client, with rich progress bars; ``summary.json`` beside PNG plots of return and success
(mean and standard deviation over seeds, thesis Figs. 4.2, 4.3) and, after training, the
learned stiffness profiles against the hand-tuned fixed gains (Fig. 4.4) and their insertion
times (Fig. 4.5)."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from gateway.protocol import RolloutRequest
from learner.clients import InProcessClient, RolloutClient
from learner.plots import plot_learning_curves, plot_stiffness_profiles
from learner.trainer import HISTORY_KEYS, TrainConfig, Trainer
from rt_controller.controllers import fixed_gain_params
from sim_backend.tasks import task_spec

PROFILE_CONTEXTS = (0.3, 0.9, 1.5)


def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"3"`` or ``"0,2,5"`` as a list of seeds."""
    try:
        seeds: list[int] = []
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            seeds.extend(range(int(lo), int(hi) + 1) if hi else [int(lo)])
    except ValueError:
        raise ValueError(f"seeds: expected e.g. '0-9' or '0,1,2', got {text!r}") from None
    if not seeds:
        raise ValueError(f"seeds: expected at least one seed, got {text!r}")
    return seeds


def rollouts_to(eval_success: list[float], rollouts: int, level: float = 0.95) -> int | None:
    """Training rollouts spent before the policy's evaluation first reached ``level`` (iteration
    ``i``'s evaluation follows ``i * rollouts`` training rollouts); None if it never did."""
    hit = next((i for i, s in enumerate(eval_success) if s >= level), None)
    return None if hit is None else hit * rollouts


def _profiles(trainer: Trainer, client: RolloutClient) -> tuple[list[dict], dict]:
    """Stiffness traces and insertion times of the learned mean and the fixed baselines."""
    spec = task_spec(trainer.config.task)
    family = trainer.family
    requests, kinds = [], []
    for mu in PROFILE_CONTEXTS:
        theta = family.to_theta(trainer.learner.mean(mu))
        requests.append(RolloutRequest(trainer.config.task, mu, theta.to_dict(), f"profile-learned-{mu}"))
        kinds.append(("learned", mu))
        fixed = fixed_gain_params(spec.baseline_stiffness(mu), spec.effective_mass, family.dim)
        requests.append(RolloutRequest(trainer.config.task, mu, fixed.to_dict(), f"profile-fixed-{mu}"))
        kinds.append(("fixed", mu))
    replies = client.run(requests)
    profiles = [{"kind": kind, "context": mu, "trace": r.stiffness_trace, "period_s": r.trace_period_s,
                 "success": r.success, "insertion_time_s": r.insertion_time_s, "return": r.return_}
                for (kind, mu), r in zip(kinds, replies)]
    times = {kind: [p["insertion_time_s"] for p in profiles if p["kind"] == kind] for kind in ("learned", "fixed")}
    return profiles, times


def run_experiment(task: str, algo: str, seeds: list[int], out: str | Path, workers: int | None = None,
                   client: RolloutClient | None = None, quiet: bool = False, **protocol) -> dict:
    """Train ``algo`` on ``task`` for each seed into ``out/seed_<n>``; write the summary and plots."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = TrainConfig(task=task, algo=algo, seed=seeds[0], **protocol)
    own_client = client is None
    client = client or InProcessClient(workers)
    trainers: list[Trainer] = []
    t0 = time.perf_counter()
    rollouts_before = 0
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TextColumn("{task.fields[status]}"), disable=quiet) as progress:
            overall = progress.add_task(f"{algo} on {task}", total=len(seeds) * (base.iterations + 1), status="")
            for seed in seeds:
                trainer = Trainer(replace(base, seed=seed), client, out / f"seed_{seed}")
                rollouts_before += trainer.log_lines
                bar = progress.add_task(f"  seed {seed}", total=base.iterations + 1, completed=trainer.iteration, status="")
                progress.advance(overall, trainer.iteration)

                def report(i, record, bar=bar):
                    progress.update(bar, completed=i, status=f"success {record['eval_success']:.2f} "
                                                             f"return {record['eval_return']:.1f}")
                    progress.advance(overall)

                trainer.run(report)
                trainers.append(trainer)
            profiles, times = _profiles(trainers[0], client)
    finally:
        if own_client:
            client.close()
    wall = time.perf_counter() - t0
    rollouts = sum(t.log_lines for t in trainers) - rollouts_before
    summary = {
        "task": task, "algo": algo, "seeds": seeds,
        "protocol": {k: v for k, v in asdict(base).items() if k not in ("task", "algo", "seed")},
        **{key: [t.history[key] for t in trainers] for key in HISTORY_KEYS},
        "final_eval_success": [t.history["eval_success"][-1] for t in trainers],
        "final_eval_return": [t.history["eval_return"][-1] for t in trainers],
        "rollouts_to_95": [rollouts_to(t.history["eval_success"], base.rollouts) for t in trainers],
        "policy_gains": {str(seed): {str(mu): g for mu, g in zip(PROFILE_CONTEXTS, t.policy_gains(PROFILE_CONTEXTS))}
                         for seed, t in zip(seeds, trainers)},
        "insertion_time_s": times,
        "wall_time_s": wall,
        "rollouts_run": rollouts,
        "rollouts_per_s": rollouts / wall if wall > 0 else None,
        "workers": getattr(client, "workers", None),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "profiles.json").write_text(json.dumps(profiles))
    runs = {algo: summary}
    plot_learning_curves(runs, "eval_return", "evaluation return", out / "return.png", f"{task}: return")
    plot_learning_curves(runs, "eval_success", "evaluation success rate", out / "success.png", f"{task}: success")
    plot_stiffness_profiles(profiles, out / "stiffness.png", f"{task}: {algo.upper()} (solid) vs fixed (dotted)")
    return summary
