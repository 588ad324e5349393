"""Two learners on one task, from their finished runs (``summary.json`` or finished seeds):
``python scripts/compare_learners.py A=DIR[,DIR...] B=DIR[,DIR...]`` (the seeds of several run
directories pooled, e.g. seeds 0-9 and 10-19). Prints ``learner.compare.compare``: each one's
median rollouts to 95 % and mean final return, and A - B of both with 95 % bootstrap intervals."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from learning_table import finished  # noqa: E402

from learner.compare import compare  # noqa: E402

KEYS = ("seeds", "rollouts_to_95", "final_eval_return", "final_eval_success")


def pooled(directories: str) -> dict:
    """The finished seeds of the comma-separated run ``directories``, pooled."""
    summary: dict = {key: [] for key in KEYS}
    for directory in directories.split(","):
        part = finished(Path(directory))
        if not part["seeds"]:
            sys.exit(f"{Path(__file__).name}: error: {directory} holds no finished seed")
        for key in KEYS:
            if not isinstance(part.get(key), list):
                raise ValueError(f"run: {Path(directory) / 'summary.json'}: {key}: expected a list (one per seed), "
                                 f"got {part.get(key)!r:.40}")
            summary[key] += part[key]
    return summary


def main() -> None:
    args = sys.argv[1:]
    if len(args) != 2 or any("=" not in arg for arg in args):
        sys.exit(f"usage: {Path(__file__).name} A=DIR[,DIR...] B=DIR[,DIR...] (two learners' run directories, "
                 "each with its label)")
    (la, da), (lb, db) = (arg.rpartition("=")[::2] for arg in args)
    print(json.dumps(compare(pooled(da), pooled(db), (la, lb)), indent=1))


if __name__ == "__main__":
    try:
        main()
    except ValueError as err:
        sys.exit(f"{Path(__file__).name}: error: {err}")
