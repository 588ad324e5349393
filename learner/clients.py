"""How the learner reaches a gateway: one interface, ``run(requests) -> replies``.

``InProcessClient`` is the embedded default: a ``gateway.service.Gateway`` in this process
(``workers=1``) or one in each worker of a process pool (one worker per core by default), so
the rollouts of a batch run in parallel. Replies come back in request order. A worker ends
when the process that started it ends, however it ends (killed included): each watches its
parent and exits within ``PARENT_POLL_S`` of losing it, instead of living on as an orphan.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Protocol

from gateway.protocol import RolloutReply, RolloutRequest
from gateway.service import Gateway


class RolloutClient(Protocol):
    """What the trainer needs of a gateway connection."""

    def run(self, requests: list[RolloutRequest]) -> list[RolloutReply]:
        """Run a batch; replies in request order."""

    def close(self) -> None:
        """Release workers or sessions."""


_WORKER_GATEWAY: Gateway | None = None
PARENT_POLL_S = 0.25


def _exit_with_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:  # re-parented: the process that started us is gone
            os._exit(1)


def _init_worker(parent: int) -> None:
    global _WORKER_GATEWAY
    threading.Thread(target=_exit_with_parent, args=(parent,), name="parent-watch", daemon=True).start()
    _WORKER_GATEWAY = Gateway()


def _run_in_worker(request_json: str) -> str:
    assert _WORKER_GATEWAY is not None
    return _WORKER_GATEWAY.handle_json(request_json)


class InProcessClient:
    """Rollouts on embedded MuJoCo gateways; ``workers`` processes (default: one per core)."""

    def __init__(self, workers: int | None = None) -> None:
        if workers is None:
            workers = os.cpu_count() or 1
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"workers: expected a positive integer, got {workers!r}")
        self.workers = workers
        self._gateway = Gateway() if self.workers == 1 else None
        self._pool = None if self.workers == 1 else ProcessPoolExecutor(
            max_workers=self.workers, mp_context=get_context("spawn"), initializer=_init_worker,
            initargs=(os.getpid(),))

    def run(self, requests: list[RolloutRequest]) -> list[RolloutReply]:
        if self._gateway is not None:
            return [self._gateway.handle(r) for r in requests]
        return [RolloutReply.from_json(text) for text in self._pool.map(_run_in_worker, [r.to_json() for r in requests])]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
