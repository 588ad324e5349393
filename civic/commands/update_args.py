"""The flags that set the learner's update, shared by ``civic train`` and ``civic session``:
``--epsilon``, ``--reuse``, ``--prior-strength``, ``--[no-]bound-step``, ``--family``,
``--context-ridge``, ``--context-shrinkage``, ``--context-fit``, ``--context-epsilon``,
``--context-alpha``, ``--context-test``, ``--shared-weights``. A flag not given is left to ``learner.trainer.TrainConfig``'s default (the
parser is built without importing the learner, which imports the simulator)."""

from __future__ import annotations

import argparse
from typing import Any

from civic.options import integer, number

UPDATE_FIELDS = ("epsilon", "reuse", "prior_strength", "bound_step", "family", "context_ridge", "context_shrinkage",
                 "context_fit", "context_epsilon", "context_alpha", "context_test", "shared_weights")
SHARED_WEIGHTS = ("episodic", "contextual")  # learner.reps.SHARED_WEIGHTS
SHRINKAGES = ("fixed", "loocv")  # learner.reps.SHRINKAGES
CONTEXT_FITS = ("joint", "residual")  # learner.reps.CONTEXT_FITS
CONTEXT_TESTS = ("episodic", "halves")  # learner.reps.CONTEXT_TESTS
FAMILIES = ("full", "reduced", "reduced_free_damping")


def add_update_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the update flags to ``parser``; none has a parser default (see the module's docstring)."""
    unset = argparse.SUPPRESS
    parser.add_argument("--epsilon", type=number(0.0, open_low=True), default=unset, help="KL bound (default 1.0)")
    parser.add_argument("--reuse", type=integer(0, 1000), default=unset,
                        help="earlier batches reused with importance weights (default 3)")
    parser.add_argument("--prior-strength", type=number(0.0), default=unset,
                        help="fixed extra pull of each fit toward the previous policy (default 0: the KL bound alone)")
    parser.add_argument("--bound-step", action=argparse.BooleanOptionalAction, default=unset,
                        help="hold each update's policy KL to --epsilon (default on)")
    parser.add_argument("--family", choices=FAMILIES, default=unset,
                        help="learned subspace of eq. 3.1's phi (default full)")
    parser.add_argument("--context-ridge", type=number(0.0), default=unset,
                        help="CREPS: ridge on the context features' weights (default 0.1; 0: none, as runs before "
                             "it existed); refused for EREPS, which has no context features")
    parser.add_argument("--context-shrinkage", choices=SHRINKAGES, default=unset,
                        help="CREPS: the ridge on the context weights is --context-ridge's (fixed) or chosen per "
                             "update by leave-one-out cross-validation (loocv); default fixed")
    parser.add_argument("--context-fit", choices=CONTEXT_FITS, default=unset,
                        help="CREPS: fit the mean's bias and context weights together (joint) or give the "
                             "context-free part EREPS's step and fit the context weights to what it leaves "
                             "(residual); default residual")
    parser.add_argument("--context-epsilon", type=number(0.0, open_low=True), default=unset,
                        help="CREPS with --context-fit residual: the KL bound of the context weights' own step "
                             "(default 0.01)")
    parser.add_argument("--context-alpha", type=number(0.0, 1.0, open_low=True), default=unset,
                        help="CREPS with --context-fit residual: hold the context weights until a permutation test "
                             "of the kept samples shows a context effect at this level (at least 0.005, its least "
                             "p-value; default 0.01; 1: no test, "
                             "their step open from the first update)")
    parser.add_argument("--context-test", choices=CONTEXT_TESTS, default=unset,
                        help="CREPS with the context test: its statistic, the kept samples' deviations against their "
                             "context features weighted by the episodic dual (episodic) or the distance between the "
                             "two halves' weighted mean deviations, the samples split at their median context "
                             "(halves: docs/RESULTS.md section 7); default episodic")
    parser.add_argument("--shared-weights", choices=SHARED_WEIGHTS, default=unset,
                        help="CREPS with --context-fit residual: weigh the samples of the context-free part's step "
                             "by the episodic dual (EREPS's weights) or the contextual dual (an ablation, slower "
                             "on Insertion2D); default episodic")


def update_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The ``TrainConfig`` fields the update flags gave (the ones not given are absent)."""
    return {name: getattr(args, name) for name in UPDATE_FIELDS if hasattr(args, name)}
