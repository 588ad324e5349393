"""CREPS against specialists (issue 18, item 2): every seed's final policy mean of each generalist
run rolled out at each specialist's friction, against the final policies of EREPS specialists
trained at that friction alone with the same budget (``learning_ablation.py TASK ereps 0-9 OUT
context_min=MU context_max=MU``). ``python scripts/specialists.py --specialist 0.3=DIR
--specialist 0.9=DIR --specialist 1.5=DIR [--workers 2] RUN...`` (each DIR and RUN may be
``DIR,DIR``: the seeds of several runs pooled, each seed once; one set per friction) prints, per friction, the
median return over seeds of every run and of the specialists and whether the run is within 5 %
of them (its median at least the specialists' less 5 % of their magnitude), with the gap's 95 %
bootstrap interval over the seeds and whether that interval decides the criterion
(``learner.compare.specialist_gap``). With ``--cross`` it first prints each set of specialists' median
return at every specialist's friction (``{"trained": MU, "at": MU2, ...}``): how much a policy for
one part is worth at another, the value of the context for the specialists themselves."""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from civic.options import integer
from learner.clients import InProcessClient
from learner.compare import specialist_gap
from learner.files import read_json_object
from learner.policy import Policy, policy_rollouts, seed_policies
from tasks import TaskSpec, load_task

def specialist(text: str) -> tuple[float, str]:
    """``MU=DIR`` as (friction, run directory)."""
    mu, sep, run = text.partition("=")
    try:
        value = float(mu)
    except ValueError:
        value = None
    if not sep or value is None or not run:
        raise argparse.ArgumentTypeError(f"expected FRICTION=RUN_DIR, got {text!r}")
    return value, run


def trained_on(run: str) -> tuple[TaskSpec, float, float]:
    """The task and the training friction range ``[context_min, context_max]`` of ``run`` (a
    ``civic train`` or ``run_experiment`` directory), from its ``experiment.json``."""
    experiment = read_json_object(Path(run) / "experiment.json", "run")
    protocol = experiment.get("protocol")
    try:
        task, low, high = experiment["task"], float(protocol["context_min"]), float(protocol["context_max"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"run: {run}/experiment.json: expected its task and protocol.context_min/max, "
                         f"{type(err).__name__}: {err!s:.60}") from None
    try:
        return load_task(task), low, high
    except (OSError, ValueError) as err:  # a task file moved or deleted since the run
        raise ValueError(f"run: {run}/experiment.json: {str(err).removeprefix('task: ')}") from None


def check_pool(runs: str) -> None:
    """``DIR[,DIR...]``: no empty name, and no seed pooled twice (a directory given twice, or two
    directories holding one seed number: its return would count twice in the median and the
    bootstrap); a ValueError naming them."""
    dirs = runs.split(",")
    if not all(dirs):
        raise ValueError(f"{runs}: expected DIR[,DIR...], got an empty directory name")
    seen: dict[str, str] = {}
    for run in dirs:
        for seed in sorted(p.name for p in Path(run).glob("seed_*") if p.is_dir()):
            if seed in seen:
                raise ValueError(f"{runs}: {seed} is in both {seen[seed]} and {run}; expected each seed pooled once")
            seen[seed] = run


def check_runs(specialists: list[tuple[float, str]], generalists: list[str]) -> TaskSpec:
    """Every specialist run trained at its friction alone, every other run trained on a range that
    holds each specialist's friction, and every run on one task (one name and one file's contents);
    that task, or a ValueError naming the run."""
    tasks = {}
    frictions = [mu for mu, _ in specialists]
    if len(set(frictions)) != len(frictions):
        twice = next(mu for mu in frictions if frictions.count(mu) > 1)
        raise ValueError(f"--specialist: {twice} given twice; expected one set of specialists per friction "
                         f"(pool their runs as {twice}=DIR,DIR)")
    for runs in (*(run for _, run in specialists), *generalists):
        check_pool(runs)
    for mu, runs in specialists:
        for run in runs.split(","):
            spec, low, high = trained_on(run)
            if not low == high == mu:
                raise ValueError(f"--specialist {mu}={runs}: {run} was trained on frictions [{low}, {high}], "
                                 f"expected {mu} alone")
            tasks[run] = spec
    for runs in generalists:
        for run in runs.split(","):
            tasks[run], low, high = trained_on(run)
            outside = [mu for mu, _ in specialists if not low <= mu <= high]
            if outside:
                raise ValueError(f"{run}: trained on frictions [{low}, {high}], expected a range holding every "
                                 f"specialist's friction, not {outside[0]}")
    if len({spec.identity for spec in tasks.values()}) > 1:
        names = len({spec.name for spec in tasks.values()}) > 1
        raise ValueError(f"runs: expected one task, got " + ", ".join(
            f"{run}: {spec.name}" + ("" if names else f" ({spec.path})") for run, spec in tasks.items()))
    return next(iter(tasks.values()))


def seed_returns(policies: list[Policy], context: float, client: InProcessClient) -> list[float]:
    """The return of each of ``policies``' means at ``context``."""
    return [float(policy_rollouts(policy, client, np.array([context]))[0].return_) for policy in policies]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="*")
    parser.add_argument("--specialist", type=specialist, action="append", required=True)
    parser.add_argument("--workers", type=integer(1, 64), default=2)
    parser.add_argument("--cross", action="store_true", help="roll each specialist set out at every specialist's friction")
    args = parser.parse_args()
    if not args.runs and not args.cross:
        parser.error("expected generalist runs, or --cross")
    spec = check_runs(args.specialist, args.runs)
    policies = {runs: [policy for run in runs.split(",") for policy in seed_policies(run)]  # all read before any rollout
                for runs in (*(run for _, run in args.specialist), *args.runs)}
    client = InProcessClient(args.workers, tasks=(spec,))  # a task file's variant too
    try:
        for trained, run in args.specialist if args.cross else ():
            for at, _ in args.specialist:
                returns = seed_returns(policies[run], at, client)
                print(json.dumps({"trained": trained, "at": at, "specialists": run,
                                  "median": float(np.median(returns)), "returns": returns}))
        for mu, run in args.specialist if args.runs else ():
            best = seed_returns(policies[run], mu, client)
            row = {"context": mu, "specialists": run, "specialist_median": float(np.median(best)),
                   "specialist_returns": best, "runs": {}}
            for generalist in args.runs:
                returns = seed_returns(policies[generalist], mu, client)
                median = float(np.median(returns))
                row["runs"][generalist] = {"median": median, "returns": returns, **specialist_gap(returns, best)}
            print(json.dumps(row))
    finally:
        client.close()


if __name__ == "__main__":
    try:
        main()
    except ValueError as err:
        sys.exit(f"{Path(__file__).name}: error: {err}")
