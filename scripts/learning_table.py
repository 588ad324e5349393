"""The rows of docs/RESULTS.md's learning tables, from finished runs' ``summary.json``:
``python scripts/learning_table.py LABEL=DIR [LABEL=DIR ...]``. Per run: seeds, seeds whose
evaluation reached 95 % (and training rollouts to it, per seed), final evaluation success per
seed, final return (mean, sd over seeds) and the update's policy KL (median, max over every
update of every seed)."""

import sys
from pathlib import Path

import numpy as np

from learner.files import read_json_object

FIELDS = ("seeds", "kl_step", "final_eval_success", "final_eval_return", "rollouts_to_95")


def finished(directory: Path) -> dict:
    """The run's summary, or (a run stopped part-way) the histories of its finished seeds; a file
    that is not what a ``civic train`` run writes is a ValueError naming it."""
    if (directory / "summary.json").is_file():
        return read_json_object(directory / "summary.json", "run")
    seeds = []
    paths = (p for p in directory.glob("seed_*/checkpoint.json") if p.parent.name[5:].isdigit() and p.parent.name.isascii())
    for path in sorted(paths, key=lambda p: int(p.parent.name[5:])):
        checkpoint = read_json_object(path, "run")
        try:
            config, h = checkpoint["config"], checkpoint["history"]
            if checkpoint["iteration"] == config["iterations"] + 1:
                seeds.append((config["seed"], h["kl_step"], h["eval_success"][-1], h["eval_return"][-1],
                              next((i * config["rollouts"] for i, x in enumerate(h["eval_success"]) if x >= 0.95), None)))
        except (KeyError, TypeError, IndexError) as err:
            raise ValueError(f"run: {path}: expected a civic train checkpoint (iteration, config and history), "
                             f"{type(err).__name__}: {err!s:.60}") from None
    return {key: [seed[i] for seed in seeds] for i, key in enumerate(FIELDS)}


def main() -> None:
    if len(sys.argv) < 2 or any("=" not in arg for arg in sys.argv[1:]):
        sys.exit(f"usage: {Path(__file__).name} LABEL=DIR [LABEL=DIR ...] (each run directory with the row's label)")
    print("| run | seeds | reached 95 % | rollouts to 95 % per seed | final success per seed | seeds final >= 0.95 "
          "| final return mean (sd) | policy KL per update median / max |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for arg in sys.argv[1:]:
        label, _, directory = arg.rpartition("=")
        s = finished(Path(directory))
        if not s["seeds"]:
            print(f"| {label} | 0 | no finished seed in {directory} | | | | | |")
            continue
        to95 = s["rollouts_to_95"]
        final = s["final_eval_success"]
        kl = np.array([k for seed in s["kl_step"] for k in seed if k is not None], dtype=float)
        returns = np.asarray(s["final_eval_return"], dtype=float)
        reached = sum(r is not None for r in to95)
        print(f"| {label} | {len(s['seeds'])} | {reached}/{len(to95)} | {', '.join('-' if r is None else str(r) for r in to95)} "
              f"| {', '.join(f'{x:.1f}' for x in final)} | {sum(x >= 0.95 for x in final)}/{len(final)} "
              f"| {returns.mean():.1f} ({returns.std():.1f}) | {np.median(kl):.2f} / {kl.max():.2f} |")


if __name__ == "__main__":
    try:
        main()
    except ValueError as err:
        sys.exit(f"{Path(__file__).name}: error: {err}")
