"""One learning ablation: ``run_experiment`` with any ``TrainConfig`` field set from the command
line, e.g. ``python scripts/learning_ablation.py insertion2d creps 0-3 runs/abl_x min_std=0.1 n_rbf=3``
(values parsed as JSON; ``workers=2`` for parallel rollouts). The runs behind docs/RESULTS.md's
ablation tables."""

import json
import sys

from learner.experiment import parse_seeds, run_experiment


def main() -> None:
    task, algo, seeds, out, *pairs = sys.argv[1:]
    options = {key: json.loads(value) for key, value in (pair.split("=", 1) for pair in pairs)}
    options.setdefault("workers", 1)
    summary = run_experiment(task, algo, parse_seeds(seeds), out, quiet=True, **options)
    print(json.dumps({k: summary[k] for k in ("final_eval_success", "rollouts_to_95")}))


if __name__ == "__main__":  # rollout workers are spawned: they import this file without running it
    main()
