"""A training experiment: one algorithm on one task over several seeds, through one rollout
client, with rich progress bars; ``summary.json`` beside PNG plots of return and success
(mean and standard deviation over seeds, thesis Figs. 4.2, 4.3) and, after training, the
learned stiffness profiles against the hand-tuned fixed gains (Fig. 4.4) and their insertion
times (Fig. 4.5).

A run directory holds one experiment: ``experiment.json`` (written before the first rollout)
records its task, algorithm, seeds and protocol, and a later run into the same directory with
other arguments is refused (the same arguments resume it, saying so on the ``civic.learner`` log:
"resuming seed S from iteration I"). Every file is written atomically. ``rollouts_run`` counts
every rollout in the seeds' ``rollouts.jsonl`` (a resumed run's earlier ones included);
``rollouts_per_s`` is this process's rate (its rollouts over its wall time).
"""

from __future__ import annotations

import json
import logging
import re
import time
from dataclasses import asdict, replace
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from gateway.protocol import RolloutRequest
from learner.clients import InProcessClient, RolloutClient
from gateway.files import write_atomic
from learner.files import check_writable_dir, held_run_dir, read_json_object
from learner.plots import plot_learning_curves, plot_stiffness_profiles
from learner.policy import export_trainer
from learner.trainer import HISTORY_KEYS, TrainConfig, Trainer, with_earlier_fields
from learner.versions import package_versions
from rt_controller.controllers import fixed_gain_params

_log = logging.getLogger("civic.learner")
PROFILE_POINTS = 3  # the learned stiffness profiles' contexts: the ends and the middle of the task's range
MAX_SEEDS = 1000
_SEED_PART = re.compile(r"([0-9]{1,19})(?:-([0-9]{1,19}))?")  # [0-9], not \d: \d matches every script's digits


def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"3"`` or ``"0,2,5"`` (ASCII digits, ranges ``A-B``, comma lists, spaces around
    a part allowed) as a list of distinct seeds in ``[0, 2**63)``, at most ``MAX_SEEDS``; a
    ValueError naming ``seeds`` otherwise (a seed given twice, or digits of another script such as
    '٣' or '３', included)."""
    shown = f"{text!r:.60}"
    seeds: list[int] = []
    for part in text.split(","):
        match = _SEED_PART.fullmatch(part.strip(" "))
        if match is None:
            raise ValueError(f"seeds: expected non-negative integers of ASCII digits like '0-9' or '0,1,2', got {shown}")
        lo, hi = match.group(1), match.group(2)
        first, last = int(lo), int(hi) if hi is not None else int(lo)
        if last < first:
            raise ValueError(f"seeds: expected a range low-high with low <= high, got {part.strip()!r:.40}")
        if last >= 2**63 or len(seeds) + last - first + 1 > MAX_SEEDS:
            raise ValueError(f"seeds: expected at most {MAX_SEEDS} seeds below 2**63, got {shown}")
        seeds.extend(range(first, last + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(f"seeds: each seed once, got {repeated[:5]} more than once in {shown}")
    return seeds


SUMMARY_KEYS = {"task": str, "algo": str, "seeds": list, "eval_return": list, "eval_success": list}


def read_summary(directory: Path) -> dict:
    """``directory/summary.json`` of a finished experiment, with the fields plots need checked;
    a ValueError naming the file and the field otherwise."""
    path = directory / "summary.json"
    if not path.is_file():
        raise ValueError(f"runs: no summary.json in {str(directory)!r:.80}")
    summary = read_json_object(path, "runs")
    for key, kind in SUMMARY_KEYS.items():
        if not isinstance(summary.get(key), kind):
            raise ValueError(f"runs: {path}: {key}: expected a {kind.__name__}, got {summary.get(key)!r:.40}")
    for key in ("eval_return", "eval_success"):
        lengths = {len(v) if isinstance(v, list) else -1 for v in summary[key]}
        if len(lengths) != 1 or -1 in lengths or 0 in lengths or len(summary[key]) != len(summary["seeds"]):
            raise ValueError(f"runs: {path}: {key}: expected one list of values per seed, all of one length")
    return summary


def manifest_of(config: TrainConfig, seeds: list[int]) -> dict:
    """What ``out/experiment.json`` records of an experiment: task, algorithm, seeds, protocol."""
    return {"task": config.task, "algo": config.algo, "seeds": list(seeds),
            "protocol": {k: v for k, v in asdict(config).items() if k not in ("task", "algo", "seed")}}


def read_manifest(out: Path, field: str = "out") -> dict | None:
    """The experiment recorded in ``out`` (its ``experiment.json``, or for a run from before
    manifests what its summary says), the protocol read with the fields added since at their
    earlier values; None if ``out`` records none. A ValueError starting with ``field`` if unreadable."""
    path = out / "experiment.json"
    if path.exists():
        existing = read_json_object(path, field)
    elif (out / "summary.json").exists():  # a run from before manifests: its summary says what it was
        try:
            summary = json.loads((out / "summary.json").read_text())
            existing = {k: summary[k] for k in ("task", "algo", "seeds", "protocol")}
        except (OSError, json.JSONDecodeError, KeyError, TypeError):
            raise ValueError(f"{field}: {out} holds a summary.json of an unknown run") from None
    else:
        return None
    if isinstance(existing.get("protocol"), dict):
        existing = {**existing, "protocol": with_earlier_fields(existing["protocol"])}
    return existing


def manifest_differences(existing: dict, manifest: dict, ignore: tuple[str, ...] = ()) -> str:
    """What differs between two manifests, field by field (the protocol's one by one); "" if nothing."""
    old, new = dict(existing), dict(manifest)
    if isinstance(old.get("protocol"), dict) and isinstance(new.get("protocol"), dict):
        old.update(old.pop("protocol"))
        new.update(new.pop("protocol"))
    return ", ".join(f"{k} {old.get(k, 'missing')!r} there, {new.get(k, 'missing')!r} asked"
                     for k in sorted(set(old) | set(new)) if k not in ignore and old.get(k, "missing") != new.get(k, "missing"))


def claim_run_dir(out: Path, manifest: dict) -> None:
    """Record the experiment ``manifest`` in ``out/experiment.json``, or check that the one there
    is the same; a different experiment in ``out`` is a ValueError naming what differs."""
    try:
        existing = read_manifest(out)
    except ValueError as err:
        raise ValueError(f"{err}; use another --out") from None
    if existing is None:
        write_atomic(out / "experiment.json", json.dumps(manifest, indent=1))
        return
    differs = manifest_differences(existing, manifest)
    if differs:
        raise ValueError(f"out: {out} holds another experiment ({differs[:240]}); refused, nothing was run: "
                         f"use another --out, or the same arguments to resume it")


def rollouts_to(eval_success: list[float], rollouts: int, level: float = 0.95) -> int | None:
    """Training rollouts spent before the policy's evaluation first reached ``level`` (iteration
    ``i``'s evaluation follows ``i * rollouts`` training rollouts); None if it never did."""
    hit = next((i for i, s in enumerate(eval_success) if s >= level), None)
    return None if hit is None else hit * rollouts


def summarize(trainers: list[Trainer]) -> dict:
    """The per-seed histories (every list starting at iteration 0), final evaluations, training
    rollouts to 95 % evaluation success and the learned gains of finished ``trainers`` of one
    experiment, with the ``package_versions`` that made them."""
    base = trainers[0].config
    profile = base.spec.context.grid(PROFILE_POINTS)
    return {
        "task": base.task, "algo": base.algo, "seeds": [t.config.seed for t in trainers],
        "protocol": {k: v for k, v in asdict(base).items() if k not in ("task", "algo", "seed")},
        **{key: [t.history[key] for t in trainers] for key in HISTORY_KEYS},
        "final_eval_success": [t.history["eval_success"][-1] for t in trainers],
        "final_eval_return": [t.history["eval_return"][-1] for t in trainers],
        "rollouts_to_95": [rollouts_to(t.history["eval_success"], base.rollouts) for t in trainers],
        "policy_gains": {str(t.config.seed): {str(mu): g for mu, g in zip(profile, t.policy_gains(profile))}
                         for t in trainers},
        "versions": package_versions(),
    }


def _profiles(trainer: Trainer, client: RolloutClient) -> tuple[list[dict], dict]:
    """Stiffness traces and insertion times of the learned mean and the fixed baselines."""
    spec = trainer.config.spec
    family = trainer.family
    requests, kinds = [], []
    for mu in spec.context.grid(PROFILE_POINTS):
        theta = family.to_theta(trainer.learner.mean(mu))
        requests.append(RolloutRequest(spec.name, mu, theta.to_dict(), f"profile-learned-{mu}"))
        kinds.append(("learned", mu))
        fixed = fixed_gain_params(spec.baseline_stiffness(mu), spec.effective_mass, family.dim)
        requests.append(RolloutRequest(spec.name, mu, fixed.to_dict(), f"profile-fixed-{mu}"))
        kinds.append(("fixed", mu))
    replies = client.run(requests)
    profiles = [{"kind": kind, "context": mu, "trace": r.stiffness_trace, "period_s": r.trace_period_s,
                 "success": r.success, "insertion_time_s": r.insertion_time_s, "return": r.return_}
                for (kind, mu), r in zip(kinds, replies)]
    times = {kind: [p["insertion_time_s"] for p in profiles if p["kind"] == kind] for kind in ("learned", "fixed")}
    return profiles, times


def run_experiment(task: str | Path, algo: str, seeds: list[int], out: str | Path, workers: int | None = None,
                   client: RolloutClient | None = None, quiet: bool = False, seeds_on_ray: bool = False,
                   **protocol) -> dict:
    """Train ``algo`` on ``task`` (a shipped task's name or a task file) for each seed into
    ``out/seed_<n>``; write the summary and plots.
    Every seed's config is checked before ``out`` is made: a refused experiment creates nothing.
    ``seeds_on_ray``: each seed trains as a Ray task of the connected cluster (``learner.ray_client``)."""
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds: expected distinct seeds, got {seeds!r:.60}")
    base = TrainConfig(task=str(task), algo=algo, seed=seeds[0], **protocol)
    for seed in seeds:
        replace(base, seed=seed)  # every seed's config is valid before anything runs
    out = check_writable_dir(out)
    with held_run_dir(out):
        claim_run_dir(out, manifest_of(base, seeds))
        return _train_seeds(base, seeds, out, workers, client, quiet, seeds_on_ray)


def _logged_rollouts(path: Path) -> int:
    """The lines of a seed's ``rollouts.jsonl`` (0 before its first)."""
    try:
        with path.open("rb") as log:
            return sum(1 for _ in log)
    except FileNotFoundError:
        return 0


def _train_seeds(base: TrainConfig, seeds: list[int], out: Path, workers: int | None, client: RolloutClient | None,
                 quiet: bool, seeds_on_ray: bool = False) -> dict:
    """``run_experiment``'s work, in a run directory it holds."""
    task, algo = base.spec.name, base.algo
    own_client = client is None
    client = client or InProcessClient(workers, tasks=(base.spec,))
    trainers: list[Trainer] = []
    t0 = time.perf_counter()
    rollouts_before = 0
    if seeds_on_ray:
        from learner.ray_client import train_seeds_on_ray

        rollouts_before = sum(_logged_rollouts(out / f"seed_{seed}" / "rollouts.jsonl") for seed in seeds)
        train_seeds_on_ray([replace(base, seed=seed) for seed in seeds], out)  # the trainers below find them done
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TextColumn("{task.fields[status]}"), disable=quiet) as progress:
            overall = progress.add_task(f"{algo} on {task}", total=len(seeds) * (base.iterations + 1), status="")
            for seed in seeds:
                trainer = Trainer(replace(base, seed=seed), client, out / f"seed_{seed}")
                rollouts_before += 0 if seeds_on_ray else trainer.log_lines
                if trainer.iteration > 0:
                    _log.warning("resuming seed %d from iteration %d (%d rollouts in %s)", seed, trainer.iteration,
                                 trainer.log_lines, trainer.log_path)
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
    rollouts = sum(t.log_lines for t in trainers)
    summary = {
        **summarize(trainers),
        "insertion_time_s": times,
        "wall_time_s": wall,
        "rollouts_run": rollouts,
        "rollouts_per_s": (rollouts - rollouts_before) / wall if wall > 0 else None,
        "workers": getattr(client, "workers", None),
    }
    for trainer in trainers:  # policy files that a session's --init starts from (learner.policy)
        export_trainer(trainer, trainer.out / "policy.json", {"run": str(out)})
    best = max(trainers, key=lambda t: t.history["eval_return"][-1])
    export_trainer(best, out / "policy.json", {"run": str(out), "best_of_seeds": seeds})
    summary["policy"] = {"file": "policy.json", "seed": best.config.seed}
    write_atomic(out / "summary.json", json.dumps(summary, indent=1))
    write_atomic(out / "profiles.json", json.dumps(profiles))
    runs = {algo: summary}
    plot_learning_curves(runs, "eval_return", "evaluation return", out / "return.png", f"{task}: return")
    plot_learning_curves(runs, "eval_success", "evaluation success rate", out / "success.png", f"{task}: success")
    plot_stiffness_profiles(profiles, out / "stiffness.png", f"{task}: {algo.upper()} (solid) vs fixed (dotted)")
    return summary
