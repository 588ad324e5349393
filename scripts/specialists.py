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
from learner.policy import policy_rollouts, seed_policies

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
