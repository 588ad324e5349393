"""The ``civic`` command line: parses, wires, prints; the work lives in the packages.

Every option is checked when it is parsed (``civic.options``), before any work starts; a user
error is one line, ``civic: error: ...``, naming the option and the value, exit status 2. No
traceback reaches the user: a closed output pipe ends the command quietly (status 141), an
interrupt says so (130), and an unexpected failure is one line too (status 1; ``CIVIC_DEBUG=1``
shows the traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from rich.console import Console
from rich.table import Table

from civic.commands.update_args import add_update_arguments, update_arguments
from civic.options import (TASK_HELP, check_contexts, friction, friction_range, frictions, from_checker, integer,
                           integer_list, number, png_file, seed_list, with_option, writable_dir)
from civic.options import task as task_option

SEED = integer(0, 2**63 - 1)
TRAIN_OPTIONS = {"k0_ref": "--init-k0", "context_ridge": "--context-ridge", "context_min": "--context-range",
                 "context_max": "--context-range"}  # TrainConfig fields set by an option


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error of every civic command (no usage block)."""

    def error(self, message: str):
        self.exit(2, f"civic: error: {message}\n")


def _json_line(result: dict) -> str:
    from gateway.protocol import to_standard

    return json.dumps(to_standard(result), allow_nan=False)


def _print_result(result: dict, as_json: bool, title: str) -> None:
    if as_json:
        print(_json_line(result))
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


def _bench_tick(args: argparse.Namespace) -> int:
    from rt_controller.benchmark import run_tick_benchmark

    result = run_tick_benchmark(ticks=args.ticks, components=args.components, seed=args.seed)
    _print_result(result, args.json, "civic bench tick")
    return 0


def _bench_sim(args: argparse.Namespace) -> int:
    from gateway.sim_benchmark import run_sim_benchmark
    from learner.parallel_bench import training_items

    training = training_items(args.task, args.batch, seed=0)
    _print_result(run_sim_benchmark(args.task, steps=args.steps, repeats=args.repeats, batch=args.batch,
                                    training=training), args.json, "civic bench sim")
    return 0


def _policy_mean(path: str, task: str, context: float):
    """The controller (eq. 3.1's theta) of ``path``'s policy mean at ``context``, and how to name it."""
    from learner.policy import load_policy

    if not path.strip():
        raise ValueError(f"argument --policy: expected a run directory or policy file, got {path!r}")
    try:
        policy = load_policy(path)
    except (OSError, ValueError) as err:
        raise ValueError(f"argument --policy: {str(err).removeprefix('init: ')}") from None
    if policy.spec.name != task:
        raise ValueError(f"argument --policy: {path} was trained on {policy.spec.name!r}, expected --task {task!r}")
    return policy.controller_at(context), {"policy": path, "policy_source": policy.source}


def _rollout(args: argparse.Namespace) -> int:
    from civic.commands.backend_args import opened_backend
    from gateway.rollout import EpisodeRunner
    from hal.backend import SimulatedScene
    from rt_controller.controllers import fixed_gain_params
    from safety import ParamsRejected
    from tasks import load_task

    spec = load_task(args.task)
    context = args.context
    with opened_backend(args, args.task) as (robot, backend):
        if not isinstance(backend, SimulatedScene):
            raise ValueError(f"backend: {backend.info.name} is not a simulated scene; a robot is homed before an "
                             f"episode: run it through `civic gateway --backend {args.backend}`")
        runner = EpisodeRunner(spec, robot, backend=backend)
        if args.policy is not None:
            theta, controller = _policy_mean(args.policy, spec.name, context)
        else:
            stiffness = spec.baseline_stiffness(context) if args.fixed_stiffness is None else args.fixed_stiffness
            theta, controller = fixed_gain_params(stiffness, spec.effective_mass, runner.dim), {"fixed_stiffness": stiffness}
        try:
            result = runner.run(theta, context).to_dict()
        except ParamsRejected as err:
            flag = "--policy" if args.policy is not None else "--fixed-stiffness"
            raise ValueError(f"argument {flag}: {next(iter(controller.values()))} is refused by the safety layer ({err})") from None
    result = {"task": spec.name, "backend": args.backend, **controller, "seed": args.seed, **result}
    if not args.json:
        result.pop("stiffness_trace")
        result["loop"] = {k: result["loop"][k] for k in ("ticks", "compute_us", "safety_counts")}
        result["safety_events"] = len(result["safety_events"])
    _print_result(result, args.json, f"civic rollout {spec.name} mu={context}")
    return 0


def _landscape(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.progress import Progress

    from gateway.landscape import check_grid, measure_landscape
    from gateway.protocol import to_standard
    from gateway.files import write_atomic
    from learner.files import check_writable_dir

    from robots import load_robot
    from tasks import load_task

    spec = load_task(args.task)
    contexts = (list(spec.context.grid(args.context_count or 5)) if args.contexts is None else args.contexts)
    k_max = load_robot(spec.robot).limits.stiffness_max if args.k_max is None else args.k_max
    count = args.k_count or max(1, int(np.floor(np.log(k_max / args.k_min) / np.log(args.k_step) + 1e-9)) + 1)
    with np.errstate(over="ignore"):
        stiffnesses = list(args.k_min * args.k_step ** np.arange(count))
    try:
        check_grid(spec, stiffnesses, damping_ratio=args.damping_ratio)
    except ValueError as err:
        raise ValueError(f"arguments --k-min, --k-step, --k-count, --damping-ratio: {err}") from None
    out = check_writable_dir(args.out) if args.out else None  # before the episodes, so none is lost
    with Progress(transient=True) as progress:
        bar = progress.add_task(f"landscape {spec.name}", total=len(contexts) * len(stiffnesses))
        landscape = measure_landscape(spec, contexts, stiffnesses, progress=lambda: progress.advance(bar),
                                      damping_ratio=args.damping_ratio)
    summary = landscape.summary()
    if out is not None:
        suffix = "" if args.damping_ratio == 1.0 else f"_zeta{args.damping_ratio:g}"
        fields = {**summary, "stiffnesses": landscape.stiffnesses, "returns": landscape.returns.tolist(),
                  "success": landscape.success.tolist()}
        if spec.damage_speed is not None:
            fields["damaged"] = landscape.damaged.tolist()
        write_atomic(out / f"landscape_{spec.name}{suffix}.json", json.dumps(to_standard(fields), indent=1,
                                                                            allow_nan=False))
    if args.json:
        print(_json_line(summary))
        return 0
    table = Table(title=f"fixed-stiffness landscape, {spec.name}")
    fragile = spec.damage_speed is not None
    for column in ("mu", "least successful k (N/m)", *(("least damaging k (N/m)",) if fragile else ()),
                   "return-best k (N/m)", "seated at best", "best non-seating worse by"):
        table.add_column(column, justify="right")
    for mu, least, broke, best, ok, gap in zip(contexts, summary["least_successful_stiffness"],
                                               summary["least_damaging_stiffness"], summary["best_stiffness"],
                                               summary["best_success"], summary["seating_gap"]):
        table.add_row(f"{mu:.2f}", "none" if least is None else f"{least:.0f}",
                      *((("none" if broke is None else f"{broke:.0f}"),) if fragile else ()), f"{best:.0f}", str(ok),
                      "-" if gap is None else f"{100 * gap:.0f}%")
    console = Console()
    console.print(table)
    console.print(f"the stiffness that seats the most contexts: {summary['most_seating_stiffness']:.0f} N/m, "
                  f"{100 * summary['most_seating_fraction']:.0f}% of them")
    console.print(f"mean return, best k per context: {summary['mean_return_best_per_context']:.1f}; "
                  f"best single k ({summary['best_single_stiffness']:.0f} N/m): {summary['mean_return_best_single']:.1f} "
                  f"({100 * summary['single_loss_fraction']:.1f}% worse)")
    return 0


def _train_log(out: str) -> None:
    """The learner's log (a resume, ``--gateway``'s re-runs and waits) to stderr and ``OUT/train.log``."""
    import logging
    from pathlib import Path

    # opened at the first record, once the run has made OUT: a refused invocation leaves no file
    handlers = [logging.StreamHandler(sys.stderr), logging.FileHandler(Path(out) / "train.log", delay=True)]
    logging.basicConfig(level=logging.INFO, handlers=handlers, format="%(asctime)s %(name)s: %(levelname)s %(message)s")


def _gateway_client(args: argparse.Namespace):
    """A ``ZenohClient`` for ``--gateway``."""
    from learner.clients import ZenohClient

    connect = [e for group in args.connect or [] for e in group.split(",") if e]
    return ZenohClient.open([g for g in args.gateway.split(",") if g], args.zenoh_config, connect=connect)


def _context_bounds(context_range: tuple[float, float] | None) -> dict[str, float]:
    return {} if context_range is None else {"context_min": context_range[0], "context_max": context_range[1]}


def _train(args: argparse.Namespace) -> int:
    from civic.commands.ray_args import ray_or_not
    from learner.experiment import run_experiment

    if (args.zenoh_config or args.connect) and not args.gateway:
        raise ValueError("--zenoh-config/--connect: expected together with --gateway NAME[,NAME...]")
    if args.ray is not None and args.gateway:
        raise ValueError("argument --ray: not with --gateway (robots stay on Zenoh; Ray runs simulated rollouts)")
    _train_log(args.out)
    from tasks import load_task

    with ray_or_not(args.ray, (load_task(args.task),)) as ray_client:
        client = _gateway_client(args) if args.gateway else ray_client
        try:
            if args.gateway:
                client.check_task(load_task(args.task))  # before the run directory is made
            summary = run_experiment(args.task, args.algo, args.seeds, args.out, workers=args.workers, client=client,
                                     iterations=args.iterations, rollouts=args.rollouts,
                                     eval_contexts=args.eval_contexts, k0_ref=args.init_k0,
                                     **_context_bounds(args.context_range), **update_arguments(args))
        except ValueError as err:
            raise with_option(err, TRAIN_OPTIONS) from None
        finally:
            if client is not None:
                client.close()
    brief = {k: summary[k] for k in ("task", "algo", "seeds", "final_eval_success", "final_eval_return",
                                     "rollouts_to_95", "insertion_time_s", "wall_time_s", "rollouts_per_s")}
    if args.json:
        print(_json_line(brief))
    else:
        Console().print_json(json.dumps(brief))
        Console().print(f"summary, plots: {args.out}/summary.json, return.png, success.png, stiffness.png")
    return 0


def _preflight(args: argparse.Namespace) -> int:
    from civic.commands.backend_args import opened_backend
    from gateway.preflight import run_preflight

    with opened_backend(args, args.task) as (robot, backend):
        result = run_preflight(args.backend, args.task, args.duration, robot=robot, backend=backend)
    if args.json:
        print(_json_line(result))
        return 0 if result["all_passed"] else 1
    console = Console()
    loop = result["loop"]
    table = Table(title=f"preflight: loop on {args.backend} ({args.task}), {result['duration_s']:.1f} s real time")
    for column in ("phase", "median us", "p99 us", "max us"):
        table.add_column(column, justify="right")
    for phase in ("wait_us", "read_us", "compute_us", "write_us"):
        stats = loop[phase]
        table.add_row(phase[:-3], f"{stats['median']:.1f}", f"{stats['p99']:.1f}", f"{stats['max']:.1f}")
    console.print(table)
    console.print(f"deadline overruns: {loop['overruns']} in {loop['ticks']} ticks; safety trips: {loop['safety_counts']}")
    link = loop.get("backend") or {}
    if "state_to_command_us" in link:
        lat = link["state_to_command_us"]
        console.print(f"{args.backend}: state received -> command published: median {lat.get('median', 0):.1f} us, "
                      f"p99 {lat.get('p99', 0):.1f} us; samples {link.get('samples')}")
    who = "the robot (civic commands the torque beyond g(q))" if result["robot_compensates_gravity"] else "civic"
    console.print(f"gravity compensated by {who}; the hold drifted {result['hold_drift_rad']:.3g} rad (a wrong "
                  f"robot_compensates_gravity shows as the arm rising or sagging)")
    checks = Table(title="safety checks")
    checks.add_column("check")
    checks.add_column("result")
    for check in result["safety_checks"]:
        checks.add_row(check["check"], "pass" if check["passed"] else "FAIL")
    console.print(checks)
    return 0 if result["all_passed"] else 1


def _compare(args: argparse.Namespace) -> int:
    from pathlib import Path

    from learner.experiment import read_summary
    from learner.files import check_writable_dir
    from learner.plots import plot_learning_curves

    runs = {}
    for directory in args.runs:
        summary = read_summary(Path(directory))
        if summary["algo"] in runs:
            raise ValueError(f"runs: two runs of {summary['algo']} ({directory}); expected one per algorithm")
        runs[summary["algo"]] = summary
    tasks = {s["task"] for s in runs.values()}
    if len(tasks) != 1:
        raise ValueError(f"runs: expected summaries of one task, got {sorted(tasks)}")
    task = tasks.pop()
    out = check_writable_dir(args.out)
    plot_learning_curves(runs, "eval_return", "evaluation return", out / f"{task}_return.png", f"{task}: return")
    plot_learning_curves(runs, "eval_success", "evaluation success rate", out / f"{task}_success.png", f"{task}: success")
    print(out / f"{task}_return.png", out / f"{task}_success.png")
    return 0


def _render(args: argparse.Namespace) -> int:
    import subprocess

    from tasks import load_task

    # MuJoCo fixes its GL platform at import, so each try is a fresh interpreter
    wanted = _USER_GL if _USER_GL is not None else os.environ.get("MUJOCO_GL", "")
    failures = []
    for platform in dict.fromkeys(([wanted] if wanted in ("egl", "osmesa", "glfw") else []) + ["egl", "osmesa"]):
        env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"} | {"MUJOCO_GL": platform}
        run = subprocess.run([sys.executable, "-m", "sim_backend.render", args.task, str(args.out),
                              str(load_task(args.task).context.middle)],
                             capture_output=True, text=True, env=env)
        if run.returncode == 0:
            print(args.out)
            return 0
        failures.append(f"{platform}: {(run.stderr.strip().splitlines() or ['no message'])[-1][:100]}")
    raise RuntimeError(f"render: no OpenGL platform worked ({'; '.join(failures)}); install libosmesa6 or EGL")


def _demo(args: argparse.Namespace) -> int:
    from rt_controller.demo import run_reach_demo

    _print_result(run_reach_demo(duration=args.duration, seed=args.seed), args.json, "IMOGIC reach on the Panda")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from civic.commands.backend_args import add_backend_arguments
    from civic.commands.ray_args import add_ray_argument

    parser = _Parser(prog="civic", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    bench = sub.add_parser("bench", help="measure compute costs")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    tick = bench_sub.add_parser("tick", help="per-tick compute of the Panda torque law vs. a bare reference")
    tick.add_argument("--ticks", type=integer(100, 10**7), default=20000)
    tick.add_argument("--components", type=integer_list(0, 100), default=(1, 2, 3, 4), help="comma-separated K values")
    tick.add_argument("--seed", type=SEED, default=0)
    tick.add_argument("--json", action="store_true", help="print one JSON object")
    tick.set_defaults(func=_bench_tick)
    sim = bench_sub.add_parser("sim", help="environment steps/s with the controller in the loop vs. raw mj_step")
    sim.add_argument("--task", type=from_checker(task_option), default="insertion_panda", help=TASK_HELP)
    sim.add_argument("--steps", type=integer(100, 10**7), default=3000)
    sim.add_argument("--repeats", type=integer(1, 1000), default=3)
    sim.add_argument("--batch", type=integer(1, 1000), default=10, help="episodes stepped together")
    sim.add_argument("--json", action="store_true")
    sim.set_defaults(func=_bench_sim)

    rollout = sub.add_parser("rollout", help="one episode with a fixed-gain or a learned controller through the loop")
    rollout.add_argument("--task", type=from_checker(task_option), required=True, help=TASK_HELP)
    rollout.add_argument("--context", type=from_checker(friction), required=True,
                         help="friction coefficient in the task's range (shipped tasks: [0.3, 1.5])")
    controller = rollout.add_mutually_exclusive_group()
    controller.add_argument("--fixed-stiffness", type=number(0.0, open_low=True),
                            help="N/m; default: the task's hand-tuned baseline")
    controller.add_argument("--policy", metavar="RUN_OR_POLICY",
                            help="a learned policy's mean at --context (civic train run directory or policy file)")
    rollout.add_argument("--seed", type=SEED, default=0, help="recorded; the episode is deterministic")
    rollout.add_argument("--json", action="store_true")
    add_backend_arguments(rollout)
    rollout.set_defaults(func=_rollout)

    landscape = sub.add_parser("landscape", help="fixed-stiffness returns over contexts (does friction matter?)")
    landscape.add_argument("--task", type=from_checker(task_option), required=True, help=TASK_HELP)
    grid = landscape.add_mutually_exclusive_group()
    grid.add_argument("--contexts", type=from_checker(frictions),
                      help="comma-separated frictions (default: 5 evenly over the task's range, 0.3,0.6,...,1.5)")
    grid.add_argument("--context-count", type=integer(2, 1000),
                      help="contexts evenly over the task's range (default 5; --contexts lists them instead)")
    landscape.add_argument("--damping-ratio", type=number(0.0, open_low=True), default=1.0,
                           help="D = 2 zeta sqrt(k m) (default 1: critically damped)")
    landscape.add_argument("--k-min", type=number(0.0, open_low=True), default=5.0,
                           help="N/m, low enough to show failing controllers")
    landscape.add_argument("--k-step", type=number(1.0, open_low=True), default=1.25)
    landscape.add_argument("--k-max", type=number(0.0, open_low=True),
                           help="N/m (default: the robot's configured stiffness bound)")
    landscape.add_argument("--k-count", type=integer(1, 1000), help="grid size (default: from --k-min up to --k-max)")
    landscape.add_argument("--out", type=writable_dir, help="directory for landscape_<task>.json")
    landscape.add_argument("--json", action="store_true")
    landscape.set_defaults(func=_landscape)

    train = sub.add_parser("train", help="EREPS or CREPS training with the thesis protocol")
    train.add_argument("--task", type=from_checker(task_option), required=True, help=TASK_HELP)
    train.add_argument("--algo", choices=("creps", "ereps"), required=True)
    train.add_argument("--seeds", type=from_checker(seed_list), default=[0], help="e.g. 0-9 or 0,1,2 (distinct)")
    train.add_argument("--iterations", type=integer(1, 100_000), default=25)
    train.add_argument("--rollouts", type=integer(1, 100_000), default=10, help="per iteration")
    train.add_argument("--eval-contexts", type=integer(1, 100_000), default=10)
    train.add_argument("--context-range", type=from_checker(friction_range), metavar="LOW,HIGH",
                       help="frictions training and evaluation draw from (default 0.3,1.5; LOW = HIGH: one part)")
    add_update_arguments(train)
    train.add_argument("--init-k0", type=number(0.0, open_low=True),
                       help="N/m: the initial mean's stiffness near the goal (default: the task's reference)")
    train.add_argument("--workers", type=integer(1, 1024), help="rollout processes (default: one per core)")
    add_ray_argument(train)
    train.add_argument("--gateway", metavar="NAME[,NAME...]",
                       help="train through these robot gateways over Zenoh (civic gateway) instead of in-process")
    train.add_argument("--zenoh-config", help="with --gateway: Zenoh's JSON5 configuration (default: $ZENOH_CONFIG, "
                                              "else a loopback peer)")
    train.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help="with --gateway: Zenoh endpoint(s) of the gateways, e.g. tcp/127.0.0.1:7447 (repeatable or "
                            "comma-separated; replace the configuration's)")
    train.add_argument("--out", type=writable_dir, required=True)
    train.add_argument("--json", action="store_true")
    train.set_defaults(func=_train)

    compare = sub.add_parser("compare", help="plot CREPS and EREPS runs of one task together (thesis Figs. 4.2, 4.3)")
    compare.add_argument("runs", nargs="+", help="directories written by civic train")
    compare.add_argument("--out", type=writable_dir, required=True)
    compare.set_defaults(func=_compare)

    preflight = sub.add_parser("preflight", help="loop statistics and safety self-checks on a backend")
    preflight.add_argument("--task", type=from_checker(task_option), default="insertion_panda", help=TASK_HELP)
    preflight.add_argument("--duration", type=number(0.01, 60.0), default=3.0, help="seconds of real-time loop")
    preflight.add_argument("--json", action="store_true")
    add_backend_arguments(preflight)
    preflight.set_defaults(func=_preflight)

    render = sub.add_parser("render", help="a PNG of a scene at its start pose (MUJOCO_GL=osmesa without a GPU)")
    render.add_argument("--task", type=from_checker(task_option), required=True, help=TASK_HELP)
    render.add_argument("--out", type=png_file, required=True)
    render.set_defaults(func=_render)

    demo = sub.add_parser("demo", help="one IMOGIC reach on the Panda (Pinocchio forward dynamics)")
    demo.add_argument("--duration", type=number(0.0, 60.0, open_low=True), default=2.0)
    demo.add_argument("--seed", type=SEED, default=0)
    demo.add_argument("--json", action="store_true")
    demo.set_defaults(func=_demo)

    from importlib import import_module

    from civic.commands import MODULES

    for name in MODULES:
        import_module(f"civic.commands.{name}").register(sub, bench_sub)
    return parser


def _quiet_stdout() -> None:
    """After a closed pipe: point stdout at /dev/null so the interpreter's final flush is silent."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


_USER_GL: str | None = None  # MUJOCO_GL as the user set it, for render's child interpreters


def main(argv: list[str] | None = None) -> int:
    global _USER_GL
    if "mujoco" not in sys.modules:  # this process never renders (render runs children): no GL for mujoco here,
        _USER_GL = os.environ.get("MUJOCO_GL", "")  # so a MUJOCO_GL it cannot load breaks no command
        os.environ["MUJOCO_GL"] = "disable"
    try:
        args = build_parser().parse_args(argv)
        check_contexts(args)
        return args.func(args)
    except SystemExit as done:  # argparse: --help, or a bad option (its one-line error is printed)
        return done.code if isinstance(done.code, int) else 2
    except BrokenPipeError:
        _quiet_stdout()
        return 141
    except KeyboardInterrupt:
        print("civic: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as err:  # user errors: bad values, paths, files
        print(f"civic: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # the work could not be done (no GL platform, a gateway refusing)
        print(f"civic: error: {str(err)[:300]}", file=sys.stderr)
        return 1
    except Exception as err:
        if os.environ.get("CIVIC_DEBUG"):
            raise
        print(f"civic: error: unexpected {type(err).__name__}: {str(err)[:200]} (CIVIC_DEBUG=1 shows where)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
