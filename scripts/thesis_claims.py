"""The thesis's five claims (``learner.reproduce.claims``) measured on finished ``civic train`` /
``learning_ablation.py`` runs rather than a ``civic reproduce`` directory: ``python
scripts/thesis_claims.py --creps DIR --ereps DIR [--workers 2]`` profiles every CREPS seed's final
mean at the figures' contexts (as ``civic reproduce`` does) and prints the claims and CREPS against
EREPS (``learner.compare``) as JSON (the measurements behind docs/RESULTS.md's claims table)."""

import argparse
import json
import sys
from pathlib import Path

from civic.options import integer
from learner.clients import InProcessClient
from learner.compare import compare
from learner.experiment import read_manifest
from learner.reproduce import final_trainers, profile_runs, claims
from learner.trainer import TrainConfig, with_earlier_fields


def base_config(run: Path) -> tuple[TrainConfig, list[int]]:
    """The configuration and seeds ``run``'s ``experiment.json`` records."""
    manifest = read_manifest(run, "run")
    if manifest is None:
        raise ValueError(f"{run}: no experiment.json (expected a finished run directory)")
    seeds = manifest["seeds"]  # a field added since the run is read at its earlier value, as a resume reads it
    return TrainConfig(task=manifest["task"], algo=manifest["algo"], seed=seeds[0],
                       **with_earlier_fields(manifest["protocol"])), seeds


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--creps", type=Path, required=True)
    parser.add_argument("--ereps", type=Path, required=True)
    parser.add_argument("--workers", type=integer(1, 64), default=2)
    args = parser.parse_args()
    creps_base, creps_seeds = base_config(args.creps)
    summaries = {algo: json.loads((run / "summary.json").read_text()) for algo, run in
                 (("creps", args.creps), ("ereps", args.ereps))}
    client = InProcessClient(args.workers, tasks=(creps_base.spec,))
    try:
        trainers = final_trainers(creps_base, creps_seeds, args.creps, client)
        profiles = {creps_base.spec.name: profile_runs(creps_base.spec, trainers, client)}
    finally:
        client.close()
    task = creps_base.spec.name
    measured = claims({task: summaries}, profiles)[task]
    measured.pop("insertion_time_s")
    print(json.dumps({"task": task, "claims": measured, "comparison": compare(summaries["creps"], summaries["ereps"])},
                     indent=1))


if __name__ == "__main__":
    try:
        main()
    except ValueError as err:
        sys.exit(f"{Path(__file__).name}: error: {err}")
