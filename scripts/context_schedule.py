"""An experiment, not a civic option: CREPS's residual fit with its context step's bound raised
from update ``FROM`` on (``Trainer.step`` patched in this process), e.g.
``python scripts/context_schedule.py insertion2d 0-9 runs/i18x_sched8_2d 8 1.0 k0_ref=600 workers=2``
(further ``TrainConfig`` fields as JSON, as ``scripts/learning_ablation.py``). The runs behind
docs/RESULTS.md section 7's schedule table; compared with ``scripts/specialists.py``."""

import json
import sys

import learner.trainer as trainer
from learner.experiment import parse_seeds, run_experiment


def main() -> None:
    task, seeds, out, start, late, *pairs = sys.argv[1:]
    start_update, late_bound = int(start), float(late)
    step = trainer.Trainer.step

    def scheduled_step(self: trainer.Trainer) -> dict:
        if self.iteration >= start_update:
            self.learner.context_epsilon = late_bound
        return step(self)

    trainer.Trainer.step = scheduled_step
    options = {key: json.loads(value) for key, value in (pair.split("=", 1) for pair in pairs)}
    options.setdefault("workers", 1)
    summary = run_experiment(task, "creps", parse_seeds(seeds), out, quiet=True, **options)
    print(json.dumps({k: summary[k] for k in ("final_eval_success", "rollouts_to_95")}))


if __name__ == "__main__":  # rollout workers are spawned: they import this file without running it
    main()
