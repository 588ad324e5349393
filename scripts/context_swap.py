"""What a learned policy's context dependence is worth: each seed's final policy mean for the
context ``fed`` rolled out where the friction truly is ``true``, over a grid of both
(``python scripts/context_swap.py [--contexts 0.3,0.6,0.9,1.2,1.5] [--workers 2] RUN...``).
Prints, per run, the mean and median return and the seated fraction over seeds for every (true, fed) pair,
and how much the right context gains over the best and the worst wrong one (docs/RESULTS.md)."""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from civic.options import frictions, from_checker, integer
from learner.clients import InProcessClient
from learner.policy import policy_rollouts, seed_policies, tasks_of


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--contexts", type=from_checker(frictions), default="0.3,0.6,0.9,1.2,1.5")
    parser.add_argument("--workers", type=integer(1, 64), default=2)
    args = parser.parse_args()
    grid = args.contexts
    policies = {run: seed_policies(run) for run in args.runs}  # all read before any rollout
    client = InProcessClient(args.workers, tasks=tasks_of([p for seeds in policies.values() for p in seeds]))
    try:
        for run in args.runs:
            returns, seated = [], []
            true, fed = np.repeat(grid, len(grid)), np.tile(grid, len(grid))  # row: the true friction
            for policy in policies[run]:
                replies = policy_rollouts(policy, client, true, fed)
                returns.append(np.reshape([r.return_ for r in replies], (len(grid), len(grid))))
                seated.append(np.reshape([r.success for r in replies], (len(grid), len(grid))))
            mean_return, mean_seated = np.mean(returns, axis=0), np.mean(seated, axis=0)
            right = np.diag(mean_return)
            wrong = np.where(np.eye(len(grid), dtype=bool), np.nan, mean_return)
            print(json.dumps({"run": run, "seeds": len(returns), "contexts": grid,
                              "mean_return[true][fed]": np.round(mean_return, 2).tolist(),
                              "median_return[true][fed]": np.round(np.median(returns, axis=0), 2).tolist(),
                              "seated[true][fed]": np.round(mean_seated, 2).tolist(),
                              **({} if len(grid) < 2 else {  # with one context there is no wrong one
                                  "right_minus_best_wrong": np.round(right - np.nanmax(wrong, axis=1), 2).tolist(),
                                  "right_minus_worst_wrong": np.round(right - np.nanmin(wrong, axis=1), 2).tolist()})}))
    finally:
        client.close()


if __name__ == "__main__":
    try:
        main()
    except ValueError as err:
        sys.exit(f"{Path(__file__).name}: error: {err}")
