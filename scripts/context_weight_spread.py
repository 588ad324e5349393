"""How far a CREPS run's context weights reach, in its own final exploration widths, and how far a
specialist's mean lies from the run's mean at the specialist's friction (docs/RESULTS.md section 7,
"The halves test in the learner"). ``python scripts/context_weight_spread.py RUN [--specialist MU=DIR]``
(``civic train`` run directories, or directories of ``seed_<n>/policy.json``): prints per seed, and the
median and range over seeds, of

- ``context_reach``: the largest context weight over the policy's final standard deviation of its
  entry, ``max |W[1:]| / sigma`` (the mean's change over the context range in exploration widths);
- ``median_std``: the median entry's final standard deviation;
- ``specialist_distance``: the root mean square over the entries of ``(mu_run(MU) - mu_spec) / sigma``,
  the specialist of the same seed."""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from learner.policy import seed_policies

sys.path.insert(0, str(Path(__file__).parent))
from specialists import specialist  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run")
    parser.add_argument("--specialist", type=specialist)
    args = parser.parse_args()
    try:
        policies = seed_policies(args.run)
        specialists = seed_policies(args.specialist[1]) if args.specialist else None
    except ValueError as err:
        parser.error(str(err))
    if specialists is not None and len(specialists) != len(policies):
        parser.error(f"--specialist: {len(specialists)} seeds, the run {len(policies)} (expected the same seeds)")
    rows = []
    for i, policy in enumerate(policies):
        W, sigma = np.asarray(policy.W), np.sqrt(np.diag(np.asarray(policy.cov)))
        row = {"seed": policy.source.get("seed"), "context_reach": float(np.max(np.abs(W[1:]) / sigma, initial=0.0)),
               "median_std": float(np.median(sigma))}
        if specialists is not None:
            gap = (policy.learner().mean(args.specialist[0]) - specialists[i].learner().mean(args.specialist[0])) / sigma
            row["specialist_distance"] = float(np.sqrt(np.mean(gap**2)))
        rows.append(row)
        print(json.dumps(row))
    for key in [k for k in rows[0] if k != "seed"]:
        values = [row[key] for row in rows]
        print(json.dumps({"median": key, "value": float(np.median(values)), "min": min(values), "max": max(values)}))


if __name__ == "__main__":
    main()
