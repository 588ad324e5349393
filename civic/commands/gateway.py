"""``civic gateway``: a long-running process that owns one robot through one backend and serves it
over Zenoh (``gateway.zenoh_server``) until SIGINT or SIGTERM, which stop the loop through the
safety layer, deactivate the backend and close the session (exit status 0)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading


def register(sub, bench_sub) -> None:
    from hal.registry import backend_kinds

    p = sub.add_parser("gateway", help="serve one robot over Zenoh: rollouts, status, telemetry, e-stop")
    p.add_argument("--robot", required=True, help="robot name (robots/<name>.toml) or a path to one")
    p.add_argument("--task", required=True, help="one of the robot file's tasks")
    p.add_argument("--backend", choices=backend_kinds(), default="mujoco")
    p.add_argument("--name", help="this gateway's name in the key expressions civic/<name>/... (default: the robot's)")
    p.add_argument("--reset", choices=("scene", "home"),
                   help="between episodes: reset the simulated scene, or home the arm (default: scene on a "
                        "simulated backend, home on a robot)")
    p.add_argument("--zenoh-config", help="Zenoh's JSON5 configuration (default: $ZENOH_CONFIG, else a loopback peer)")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; "
                                                     "replaces the configuration's)")
    p.add_argument("--record", metavar="DIR", help="write each episode's telemetry and safety events to DIR as MCAP")
    p.set_defaults(func=run_gateway)


def run_gateway(args: argparse.Namespace) -> int:
    from gateway.robot_gateway import RobotGateway
    from gateway.zenoh_server import GatewayServer, check_name
    from hal.registry import create_backend
    from hal.zenoh_session import open_session
    from robots import load_robot

    robot = load_robot(args.robot)
    name = check_name(args.name or robot.name)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s civic gateway {name}: %(levelname)s %(message)s")
    backend = create_backend(args.backend, robot, args.task)
    options = {} if args.reset is None else {"reset": args.reset}
    gateway = RobotGateway(robot, args.task, backend, name=name, **options)
    recorder = None
    if args.record:
        from gateway.recording import McapRecorder

        recorder = McapRecorder(args.record, name, tuple(robot.joint_names))
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda s, _frame: stop.set())
    session = open_session(args.zenoh_config, listen=args.listen)
    try:
        server = GatewayServer(gateway, session, name, recorder=recorder).start()
        logging.getLogger("civic.gateway").info("ready: robot %s, task %s, backend %s, zenoh id %s",
                                                robot.name, args.task, args.backend, session.zid())
        print(f"ready {name}", flush=True)
        while not stop.wait(0.2):
            pass
        logging.getLogger("civic.gateway").info("stopping (signal): loop through the safety layer, backend off")
        gateway.close()
        server.close()  # publishes the last status, withdraws the liveliness token, closes the session
    finally:
        if recorder is not None:
            recorder.close()
        if not session.is_closed():
            session.close()
    logging.getLogger("civic.gateway").info("stopped")
    return 0
