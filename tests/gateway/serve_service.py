"""Interim stand-in for ``civic gateway`` until gateway.robot_gateway lands: the in-process
``gateway.service.Gateway`` served by ``GatewayServer`` (no e-stop, no telemetry)."""

import argparse
import signal
import threading

from gateway.service import Gateway
from gateway.zenoh_server import GatewayServer
from hal.zenoh_session import open_session


class Served:
    on_status = None
    on_telemetry = None

    def __init__(self) -> None:
        self.service = Gateway()
        self.state = "ready"

    def rollout(self, request):
        return self.service.handle(request)

    def estop(self, source):
        self.state = "estopped"

    def recover(self, source):
        self.state = "ready"
        return {"ok": True, "error": None, "status": self.status()}

    def status(self):
        return {"state": self.state}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--name", required=True)
    p.add_argument("--listen", action="append")
    p.add_argument("--zenoh-config")
    args = p.parse_args()
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    session = open_session(args.zenoh_config, listen=args.listen)
    server = GatewayServer(Served(), session, args.name).start()
    print("ready", args.name, flush=True)
    while not stop.wait(0.2):
        pass
    server.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
