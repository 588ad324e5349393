"""``civic reproduce [--quick] --out DIR [--family F] [--context-ridge R]``: the thesis's chapter-4
experiments and Figs. 4.2-4.5 under a configuration recorded in ``results.json``."""

from __future__ import annotations

import argparse
import json

from civic.commands.ray_args import add_ray_argument, ray_or_not
from civic.commands.update_args import FAMILIES
from civic.options import from_checker, integer, number, seed_list, with_option

OPTIONS = {"family": "--family", "context_ridge": "--context-ridge"}  # TrainConfig fields set by an option


def _reproduce(args: argparse.Namespace) -> int:
    from learner.reproduce import ALGOS, TASKS, reproduce

    from tasks import load_task

    tasks = TASKS if args.tasks is None else tuple(args.tasks.split(","))
    try:
        names = [load_task(task).name for task in tasks]
    except (ValueError, OSError) as err:
        raise ValueError(f"argument --tasks: {err}") from None
    if len(set(names)) != len(names):
        raise ValueError(f"argument --tasks: expected distinct tasks (names or task files), comma-separated, "
                         f"got {args.tasks!r:.80}")
    chosen = {field: getattr(args, field) for field in OPTIONS if getattr(args, field) is not None}
    with ray_or_not(args.ray, tuple(load_task(task) for task in tasks)) as client:
        try:
            results = reproduce(args.out, quick=args.quick, workers=args.workers, tasks=tasks, algos=ALGOS,
                                seeds=args.seeds, report=args.report, client=client, seeds_on_ray=client is not None,
                                **chosen)
        except ValueError as err:
            raise with_option(err, OPTIONS) from None
    print(json.dumps(results["claims"], indent=1))
    print(f"figures and results.json: {args.out}")
    return 0


def register(sub, bench_sub) -> None:
    """Add ``civic reproduce``."""
    del bench_sub
    parser = sub.add_parser("reproduce", help="thesis chapter 4: CREPS and EREPS on the three tasks, Figs. 4.2-4.5")
    parser.add_argument("--out", required=True, help="directory for runs, figures and results.json")
    parser.add_argument("--quick", action="store_true", help="2 seeds, 4 iterations: the pipeline in a few minutes")
    parser.add_argument("--tasks", help="comma-separated tasks: shipped names or task files "
                                        "(default insertion2d,insertion_panda,fragile2d)")
    parser.add_argument("--seeds", type=from_checker(seed_list), help="override the protocol's seeds, e.g. 0-4")
    parser.add_argument("--workers", type=integer(1, 1024), help="rollout processes (default: one per core)")
    add_ray_argument(parser)
    parser.add_argument("--report", action="store_true",
                        help="train nothing: figures and results.json from the seeds already finished in --out "
                             "(trained with this configuration: --family, --context-ridge, --quick as they were)")
    parser.add_argument("--family", choices=FAMILIES, help="learned subspace of eq. 3.1's phi (default full)")
    parser.add_argument("--context-ridge", type=number(0.0),
                        help="CREPS's ridge on the context features' weights (default 0.1; EREPS has none)")
    parser.set_defaults(func=_reproduce)
