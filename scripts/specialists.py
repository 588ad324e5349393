"""CREPS against specialists (issue 18, item 2): every seed's final policy mean of each generalist
run rolled out at each specialist's friction, against the final policies of EREPS specialists
trained at that friction alone with the same budget (``learning_ablation.py TASK ereps 0-9 OUT
context_min=MU context_max=MU``). ``python scripts/specialists.py --specialist 0.3=DIR
--specialist 0.9=DIR --specialist 1.5=DIR [--workers 2] RUN...`` (each DIR and RUN may be
``DIR,DIR``: the seeds of several runs pooled) prints, per friction, the
median return over seeds of every run and of the specialists and whether the run is within 5 %
of them (its median at least the specialists' less 5 % of their magnitude), with the gap's 95 %
bootstrap interval over the seeds and whether that interval decides the criterion
(``learner.compare.specialist_gap``)."""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from civic.options import integer
from learner.clients import InProcessClient
from learner.compare import specialist_gap
from learner.files import read_json_object
from learner.policy import policy_rollouts, seed_policies
from tasks import load_task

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


def trained_on(run: str) -> tuple[str, float, float]:
    """The task name and the training friction range ``[context_min, context_max]`` of ``run`` (a
    ``civic train`` or ``run_experiment`` directory), from its ``experiment.json``."""
    experiment = read_json_object(Path(run) / "experiment.json", "run")
    protocol = experiment.get("protocol")
    try:
        return load_task(experiment["task"]).name, float(protocol["context_min"]), float(protocol["context_max"])
    except (KeyError, TypeError) as err:
        raise ValueError(f"run: {run}/experiment.json: expected its task and protocol.context_min/max, "
                         f"{type(err).__name__}: {err!s:.60}") from None


def check_runs(specialists: list[tuple[float, str]], generalists: list[str]) -> None:
    """Every specialist run trained at its friction alone, and every run on one task; a ValueError
    naming the run otherwise."""
    tasks = {}
    for mu, runs in specialists:
        for run in runs.split(","):
            task, low, high = trained_on(run)
            if not low == high == mu:
                raise ValueError(f"--specialist {mu}={runs}: {run} was trained on frictions [{low}, {high}], "
                                 f"expected {mu} alone")
            tasks[run] = task
    for runs in generalists:
        for run in runs.split(","):
            tasks[run] = trained_on(run)[0]
    if len(set(tasks.values())) > 1:
        raise ValueError(f"runs: expected one task, got {', '.join(f'{run}: {task}' for run, task in tasks.items())}")


def seed_returns(runs: str, context: float, client: InProcessClient) -> list[float]:
    """The return of each seed's final policy mean of ``runs`` (a run directory, or several joined
    by commas) at ``context``."""
    return [float(policy_rollouts(policy, client, np.array([context]))[0].return_)
            for run in runs.split(",") for policy in seed_policies(run)]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--specialist", type=specialist, action="append", required=True)
    parser.add_argument("--workers", type=integer(1, 64), default=2)
    args = parser.parse_args()
    check_runs(args.specialist, args.runs)
    client = InProcessClient(args.workers)
    try:
        for mu, run in args.specialist:
            best = seed_returns(run, mu, client)
            row = {"context": mu, "specialists": run, "specialist_median": float(np.median(best)),
                   "specialist_returns": best, "runs": {}}
            for generalist in args.runs:
                returns = seed_returns(generalist, mu, client)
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
