"""The ``civic`` command line: parses, wires, prints; the work lives in the packages."""

from __future__ import annotations

import argparse
import json
import sys

from rich.console import Console
from rich.table import Table


def _print_result(result: dict, as_json: bool, title: str) -> None:
    if as_json:
        print(json.dumps(result))
        return
    table = Table(title=title)
    table.add_column("field")
    table.add_column("value", justify="right")
    for key, value in result.items():
        if isinstance(value, list):
            continue
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    Console().print(table)
    for key, value in result.items():
        if isinstance(value, list):
            Console().print(f"{key}: {json.dumps(value)}")


def _bench(args: argparse.Namespace) -> int:
    from rt_controller.benchmark import run_tick_benchmark

    components = tuple(int(k) for k in args.components.split(","))
    result = run_tick_benchmark(ticks=args.ticks, components=components, seed=args.seed)
    _print_result(result, args.json, "civic bench tick")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from rt_controller.demo import run_reach_demo

    _print_result(run_reach_demo(duration=args.duration, seed=args.seed), args.json, "IMOGIC reach on the Panda")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="civic", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    bench = sub.add_parser("bench", help="measure compute costs")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    tick = bench_sub.add_parser("tick", help="per-tick compute of the Panda torque law vs. a bare reference")
    tick.add_argument("--ticks", type=int, default=20000)
    tick.add_argument("--components", default="1,2,3,4", help="comma-separated K values")
    tick.add_argument("--seed", type=int, default=0)
    tick.add_argument("--json", action="store_true", help="print one JSON object")
    tick.set_defaults(func=_bench)

    demo = sub.add_parser("demo", help="one IMOGIC reach on the Panda (Pinocchio forward dynamics)")
    demo.add_argument("--duration", type=float, default=2.0)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--json", action="store_true")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"civic: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
