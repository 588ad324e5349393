"""The level of ``context_test_power``'s ``halves`` and ``returns`` tests without any context effect
(docs/RESULTS.md, section 7): ``N`` simulated batches of a context-free sampler (40 samples of 6
whitened dimensions, returns that ignore the context) and the share of them each test rejects at
0.05 and 0.01; ``--fresh-stream`` draws a new permutation stream per batch instead of the tests' fixed
one. ``python scripts/context_test_level.py N [--seed S] [--fresh-stream]``. ``simulated_batch`` also
serves the unit tests' planted effects."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

import learner.reps as reps
from civic.options import integer

sys.path.insert(0, str(Path(__file__).parent))
import context_test_power as power  # noqa: E402


def simulated_batch(rng: np.random.Generator, effect: float, main: float, n: int = 40, d: int = 6
                    ) -> tuple[NDArray, NDArray, NDArray]:
    """Contexts, whitened deviations, z-scored returns of a context-free sampler: the best deviation is
    ``effect * (s - 0.9)`` along the first axis, the context's main effect ``-main * s``."""
    s = rng.uniform(0.3, 1.5, n)
    z = rng.standard_normal((n, d))
    R = -np.sum((z - np.outer(effect * (s - 0.9), np.eye(d)[0])) ** 2, axis=1) - main * s
    return s, z, (R - R.mean()) / R.std()


def features(s: NDArray) -> NDArray:
    """Two radial-basis features at the range's ends, without the bias (the returns test's)."""
    return np.stack([np.exp(-((s - c) / 1.2) ** 2) for c in (0.3, 1.5)], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("batches", type=integer(1))
    parser.add_argument("--seed", type=integer(0), default=11)
    parser.add_argument("--fresh-stream", action="store_true", help="a new permutation stream per batch")
    args = parser.parse_args()
    if args.fresh_stream:
        stream = np.random.default_rng(args.seed + 1)
        power.permutation_order = lambda n: np.vstack([np.arange(n)] + [stream.permutation(n)
                                                                        for _ in range(reps.PERMUTATIONS)])
    rng = np.random.default_rng(args.seed)
    q = np.full(40, 1 / 40)
    p = np.array([[power.halves_test_p(s, z, R, q, 1.0), power.returns_p(features(s), z, R, q)]
                  for s, z, R in (simulated_batch(rng, 0.0, 0.0) for _ in range(args.batches))])
    for column, test in enumerate(("halves", "returns")):
        print(json.dumps({"test": test, "batches": args.batches, "seed": args.seed, "fresh_stream": args.fresh_stream,
                          "at_or_below_0.05": float(np.mean(p[:, column] <= 0.05)),
                          "at_or_below_0.01": float(np.mean(p[:, column] <= 0.01))}))


if __name__ == "__main__":
    main()
