"""``civic session``: an operator-guided training session (the thesis's friction protocol, ch. 5)
with a part catalogue, a person (or the simulated operator) in the loop and a journal from which
``--resume`` continues."""

from __future__ import annotations

import argparse
import json

from rich.console import Console
from rich.table import Table

from civic.commands.update_args import add_update_arguments, update_arguments
from civic.options import TASK_HELP, friction, from_checker, integer, number, task


def _friction_pairs(items: list[str], task: str) -> dict[str, float]:
    """``--sim-friction PART=MU`` options as ``{part: mu}``, each MU a friction coefficient of ``task``'s range."""
    from tasks import load_task

    context = load_task(task).context
    pairs = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not (sep and name):
            raise ValueError(f"argument --sim-friction: expected PART=MU, got {item!r:.60}")
        try:
            pairs[name] = context.check(friction(value))
        except ValueError as err:
            raise ValueError(f"argument --sim-friction: {item}: {err}") from None
    return pairs


def _robot(args: argparse.Namespace, task: str):
    """The embedded MuJoCo robot, or the one robot gateway named by ``--gateway`` over Zenoh."""
    if not args.gateway:
        if args.zenoh_config or args.connect:
            raise ValueError("--zenoh-config/--connect: expected together with --gateway NAME")
        from learner.robot_link import InProcessRobot

        return InProcessRobot(task)
    if len(args.gateway) != 1:
        raise ValueError(f"gateway: a session drives one robot (one slot, one operator), got {len(args.gateway)}: "
                         f"{','.join(args.gateway)[:80]}")
    if args.operator == "sim":
        raise ValueError("operator: the simulated operator mounts parts in the embedded simulation; "
                         "with --gateway a person mounts them (--operator terminal)")
    from hal.zenoh_session import open_session
    from learner.robot_link import ZenohRobot

    session = open_session(args.zenoh_config, listen=[] if args.connect else None, connect=args.connect)
    return ZenohRobot(args.gateway[0], session)


def _print_summary(summary: dict, out: str) -> None:
    console = Console()
    table = Table(title=f"session {summary['task']}: success per part")
    for column in ("part", "context", "final eval", "train seated/kept", "k0 (N/m)"):
        table.add_column(column, justify="right")
    for name, part in summary["parts"].items():
        final = part["final_success"]
        table.add_row(name, f"{part['context']:.2f}", "-" if final is None else ("seated" if final else "failed"),
                      f"{part['train_success']}/{part['train_rollouts']}", f"{part['k0']:.0f}")
    console.print(table)
    console.print(f"iterations {summary['iterations_done']}, training rollouts {summary['train_rollouts']}, "
                  f"rollouts to {summary['success_goal']} success: {summary['rollouts_to_success']}; "
                  f"{out}/summary.json, {out}/journal.jsonl")


def _session(args: argparse.Namespace) -> int:
    from learner.catalogue import load_catalogue
    from learner.policy import CREPS_ONLY_OPTIONS, load_policy
    from learner.session import SessionConfig, journaled_config
    from learner.trainer import TrainConfig

    if args.resume:
        given = [flag for flag, value in (("--task", args.task), ("--catalogue", args.catalogue), ("--init", args.init),
                                          ("--iterations", args.iterations), ("--rollouts", args.rollouts),
                                          ("--seed", args.seed), ("--init-k0", args.init_k0), ("--out", args.out))
                 if value is not None] + [f"--{name.replace('_', '-')}" for name in update_arguments(args)]
        if given:
            raise ValueError(f"argument {given[0]}: a resumed session's configuration is its journal's; expected no "
                             f"{', '.join(given)} with --resume")
        out = args.resume
        config, _ = journaled_config(out)
    else:
        missing = [flag for flag, value in (("--task", args.task), ("--catalogue", args.catalogue), ("--out", args.out))
                   if value is None]
        if missing:
            raise ValueError(f"{missing[0]}: required for a new session (or --resume DIR)")
        out = args.out
        update = update_arguments(args)
        init, k0 = None, args.init_k0
        if args.init is not None:
            init = load_policy(args.init)
            for flag, value in (("--family", update.get("family")), ("--init-k0", args.init_k0)):
                if value is not None:
                    raise ValueError(f"argument {flag}: the controller family is --init's policy's ({init.family}); "
                                     f"expected no {flag} with --init")
            if init.centers is None:  # an EREPS policy: its learner drops the CREPS-only options (Policy.learner)
                for name in CREPS_ONLY_OPTIONS:
                    if name in update:
                        flag = f"--{name.replace('_', '-')}"
                        raise ValueError(f"argument {flag}: --init's policy is EREPS's (no context features), whose "
                                         f"update has no {name}; expected no {flag} with it, got {update[name]!r}")
            update["family"], k0 = init.family["variant"], init.family["k0"]
        protocol = {name: value for name, value in (("iterations", args.iterations), ("rollouts", args.rollouts))
                    if value is not None}  # not given (None, so that --resume can tell): TrainConfig's
        train = TrainConfig(task=args.task, algo="creps", seed=0 if args.seed is None else args.seed, eval_contexts=1,
                            k0_ref=k0, **protocol, **update)
        config = SessionConfig(train=train, catalogue=load_catalogue(args.catalogue, train.spec.context), init=init)
    from learner.files import check_writable_dir, held_run_dir

    true_friction = _friction_pairs(args.sim_friction, config.train.task)  # checked before the directory is made
    with held_run_dir(check_writable_dir(out, "--resume" if args.resume else "--out"), "session"):
        robot = _robot(args, config.train.task)
        try:
            return _run(args, out, config, robot, true_friction)
        finally:
            robot.close()


def _run(args: argparse.Namespace, out: str, config, robot, true_friction: dict[str, float]) -> int:
    from learner.operator import SimulatedOperator, TerminalOperator
    from learner.session import Session, SessionAborted

    if args.operator == "sim":
        operator = SimulatedOperator(robot, config.catalogue, true_friction=true_friction,
                                     delay_s=args.sim_delay, unavailable=tuple(args.sim_skip),
                                     skip_probability=args.sim_skip_probability, seed=config.train.seed)
        session = Session(out, robot, operator, None if args.resume else config, resume=bool(args.resume))
        try:
            summary = session.run(args.stop_at_success)
        except SessionAborted as err:
            print(f"civic: session aborted ({err}); civic session --resume {out} continues it")
            return 3
    else:
        with TerminalOperator() as operator:
            session = Session(out, robot, operator, None if args.resume else config, resume=bool(args.resume))
            operator.estop = session.estop
            try:
                summary = session.run(args.stop_at_success)
            except SessionAborted as err:
                summary = None
                reason = str(err)
        if summary is None:
            print(f"civic: session aborted ({reason}); civic session --resume {out} continues it")
            return 3
    if args.json:
        print(json.dumps({k: summary[k] for k in ("task", "parts", "final_eval_success", "rollouts_to_success",
                                                  "train_rollouts", "iterations_done")}))
    else:
        _print_summary(summary, out)
    return 0


def register(sub, bench_sub) -> None:
    p = sub.add_parser("session", help="operator-guided training with a part catalogue (thesis ch. 5)")
    p.add_argument("--task", type=from_checker(task), help=TASK_HELP)
    p.add_argument("--catalogue", help="TOML part catalogue (examples/parts_*.toml)")
    p.add_argument("--gateway", action="append", default=[], metavar="NAME",
                   help="the robot gateway over Zenoh (civic gateway; default: the embedded MuJoCo gateway)")
    p.add_argument("--zenoh-config", help="with --gateway: Zenoh's JSON5 configuration (default: $ZENOH_CONFIG, "
                                          "else loopback peer)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="with --gateway: Zenoh endpoint of the gateway, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--operator", choices=("terminal", "sim"), default="terminal")
    p.add_argument("--init", metavar="RUN_OR_POLICY", help="start from a civic train run directory or policy file")
    p.add_argument("--iterations", type=integer(1, 100_000), help="default 25")
    p.add_argument("--rollouts", type=integer(1, 100_000), help="training rollouts per iteration (default 10)")
    p.add_argument("--seed", type=integer(0, 2**63 - 1), help="default 0")
    add_update_arguments(p)
    p.add_argument("--init-k0", type=number(0.0, open_low=True), help="N/m: stiffness of the initial mean without --init")
    p.add_argument("--stop-at-success", type=number(0.0, 1.0), help="end once an evaluation over the parts reaches this success")
    p.add_argument("--sim-delay", type=number(0.0, 3600.0), default=0.0, help="simulated operator: seconds before each answer")
    p.add_argument("--sim-skip", action="append", default=[], metavar="PART", help="simulated operator: part unavailable")
    p.add_argument("--sim-skip-probability", type=number(0.0, 1.0), default=0.0, help="simulated operator: skip any mount at random")
    p.add_argument("--sim-friction", action="append", default=[], metavar="PART=MU",
                   help="simulated operator: the part's true friction (a ranking with errors)")
    p.add_argument("--out", help="directory for journal.jsonl and summary.json")
    p.add_argument("--resume", metavar="DIR", help="continue the session journaled in DIR")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_session)
