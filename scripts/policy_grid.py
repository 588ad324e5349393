"""Each seed's final policy mean of ``civic train`` runs, rolled out on a grid of contexts over
[0.3, 1.5]: ``python scripts/policy_grid.py [--contexts 25] [--workers 2] RUN...`` prints, per run,
the contexts seated by each seed and the mean return over the grid (the measurement behind
docs/RESULTS.md's "one context-free controller seats every part")."""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from civic.options import integer
from learner.clients import InProcessClient
from learner.policy import policy_rollouts, seed_policies, tasks_of

def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--contexts", type=integer(1, 10_000), default=25)
    parser.add_argument("--workers", type=integer(1, 64), default=2)
    args = parser.parse_args()
    policies = {run: seed_policies(run) for run in args.runs}  # all read before any rollout
    client = InProcessClient(args.workers, tasks=tasks_of([p for seeds in policies.values() for p in seeds]))
    try:
        for run in args.runs:
            rows = []
            for policy in policies[run]:
                grid = np.linspace(*policy.spec.context.range, args.contexts)
                replies = policy_rollouts(policy, client, grid)
                failed_at = [round(float(c), 3) for c, r in zip(grid, replies) if not r.success]
                rows.append({"seed": policy.source.get("seed"), "seated": len(grid) - len(failed_at), "of": len(grid),
                             "failed_at": failed_at,
                             "mean_return": float(np.mean([r.return_ for r in replies]))})
            print(json.dumps({"run": run, "seeds": rows,
                              "seeds_seating_all": sum(row["seated"] == row["of"] for row in rows)}))
    finally:
        client.close()


if __name__ == "__main__":
    try:
        main()
    except ValueError as err:
        sys.exit(f"{Path(__file__).name}: error: {err}")
