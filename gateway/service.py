"""The gateway's request handling: a ``RolloutRequest`` in, a ``RolloutReply`` out.

Bad requests (unknown task, context out of range) get a reply with ``error`` naming the field;
nothing runs and the gateway keeps serving. A parameter set that fails the safety validation
(thesis 2.3.2 conditions and the robot's configured bounds) is refused the same way, and its
reply also carries the return of an episode aborted before its first step (``aborted`` says
why), so a learner can score the sample instead of crashing. ``handle`` and ``handle_json``
never raise: an unexpected failure is an error reply too. ``handle_batch`` runs a batch's valid
requests of each task together (``gateway.batch.BatchRunner``: every episode as it runs alone) and
refuses the others as ``handle`` does; replies in request order.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from gateway.protocol import RolloutReply, RolloutRequest
from gateway.rollout import EpisodeRunner
from rt_controller.params import ImogicParams
from safety import ParamsRejected, validate_params
from safety.filter import describe
from tasks import TaskSpec, load_task, shipped_names

if TYPE_CHECKING:
    from gateway.batch import BatchRunner


class Gateway:
    """Serves rollouts on MuJoCo backends, one ``EpisodeRunner`` per task, made on first use: the
    shipped tasks and ``tasks`` (loaded task files, e.g. variants), which a request names by their
    ``name``; a request never makes the gateway read a file."""

    def __init__(self, tasks: tuple[TaskSpec, ...] = ()) -> None:
        self._tasks = {spec.name: spec for spec in tasks}
        self._runners: dict[str, EpisodeRunner] = {}
        self._batches: dict[str, object] = {}  # gateway.batch.BatchRunner per task, made on first use

    def runner(self, task: str) -> EpisodeRunner:
        """The episode runner of the task named ``task``; an unknown name is a ValueError naming ``task``."""
        if task not in self._runners:
            names = sorted(set(shipped_names()) | set(self._tasks))
            if task not in names:
                raise ValueError(f"task: expected one of {names}, got {task!r:.60}")
            self._runners[task] = EpisodeRunner(self._tasks.get(task) or load_task(task))
        return self._runners[task]

    @staticmethod
    def _refuse(runner: EpisodeRunner, request: RolloutRequest, context: float, err: Exception) -> RolloutReply:
        info = runner.refuse(context, f"rejected: {err}").info
        return RolloutReply(request_id=request.request_id, error=str(err), return_=info["return"], aborted=info["aborted"])

    def handle(self, request: RolloutRequest) -> RolloutReply:
        """Run ``request``, or refuse it with a reason; never raises."""
        if not isinstance(request, RolloutRequest):
            return RolloutReply(request_id="", error=f"request: expected a RolloutRequest, got {type(request).__name__}")
        try:
            return self._handle(request)
        except Exception as err:  # a bug or a failing backend: the caller gets a reason, the gateway keeps serving
            request_id = request.request_id if isinstance(request.request_id, str) else ""
            return RolloutReply(request_id=request_id[:128], error=f"gateway: the rollout failed: {describe(err)}")

    def handle_json_batch(self, payloads: list[Any]) -> list[str]:
        """``handle_batch`` for JSON messages: the replies as standard JSON, in order; never raises."""
        parsed: list[RolloutRequest | str] = []
        for payload in payloads:
            try:
                parsed.append(RolloutRequest.from_json(payload))
            except ValueError as err:
                parsed.append(RolloutReply(request_id="", error=str(err)).to_json())
            except Exception as err:
                parsed.append(RolloutReply(request_id="", error=f"rollout request: unreadable: {describe(err)}").to_json())
        requests = [p for p in parsed if isinstance(p, RolloutRequest)]
        replies = iter(self.handle_batch(requests))
        out = []
        for p in parsed:
            if isinstance(p, str):
                out.append(p)
                continue
            reply = next(replies)
            try:
                out.append(reply.to_json())
            except Exception as err:
                out.append(RolloutReply(request_id=p.request_id, error=f"gateway: the reply failed: {describe(err)}").to_json())
        return out

    def handle_json(self, payload: Any) -> str:
        """``handle`` for a JSON message (``bytes`` or ``str``): the reply as standard JSON; never raises."""
        try:
            request = RolloutRequest.from_json(payload)
        except ValueError as err:
            return RolloutReply(request_id="", error=str(err)).to_json()
        except Exception as err:
            return RolloutReply(request_id="", error=f"rollout request: unreadable: {describe(err)}").to_json()
        reply = self.handle(request)
        try:
            return reply.to_json()
        except Exception as err:
            return RolloutReply(request_id=request.request_id, error=f"gateway: the reply failed: {describe(err)}").to_json()

    def _prepare(self, request: RolloutRequest) -> RolloutReply | tuple[RolloutRequest, EpisodeRunner, ImogicParams, float]:
        """``request``'s checked form, runner, validated parameter set and context; or its refusal."""
        try:
            request = request.checked()
        except ValueError as err:
            request_id = request.request_id if isinstance(request.request_id, str) else ""
            return RolloutReply(request_id=request_id[:128], error=str(err))
        try:
            runner = self.runner(request.task)
            context = runner.spec.check_context(request.context)
        except ValueError as err:
            return RolloutReply(request_id=request.request_id, error=str(err))
        try:
            theta = ImogicParams.from_dict(request.params)  # missing fields, wrong shapes, NaN
            validate_params(theta, runner.limits, runner.dim)  # before anything moves
        except (ValueError, ParamsRejected) as err:
            return self._refuse(runner, request, context, err)
        return request, runner, theta, context

    def _handle(self, request: RolloutRequest) -> RolloutReply:
        prepared = self._prepare(request)
        if isinstance(prepared, RolloutReply):
            return prepared
        request, runner, theta, context = prepared
        return runner.run(theta, context).reply(request.request_id)

    def _batch(self, task: str) -> BatchRunner:
        """The task's ``gateway.batch.BatchRunner``, made on first use (imported then: MuJoCo's compiled
        stepping loads only when a batch runs, and a failure to load is that batch's failure)."""
        from gateway.batch import BatchRunner

        if task not in self._batches:
            self._batches[task] = BatchRunner(self.runner(task).spec)
        return self._batches[task]

    def handle_batch(self, requests: list[RolloutRequest]) -> list[RolloutReply]:
        """``handle`` for every request, the valid ones of a task run as one batch (module
        docstring); never raises: a failed batch is an error reply to each of its requests."""
        replies: list[RolloutReply | None] = [None] * len(requests)
        groups: dict[str, list[tuple[int, RolloutRequest, ImogicParams, float]]] = {}
        for i, request in enumerate(requests):
            if not isinstance(request, RolloutRequest):
                replies[i] = self.handle(request)
                continue
            try:
                prepared = self._prepare(request)
            except Exception:
                replies[i] = self.handle(request)  # the one-by-one path's reply to what failed
                continue
            if isinstance(prepared, RolloutReply):
                replies[i] = prepared
                continue
            checked, runner, theta, context = prepared
            groups.setdefault(runner.task, []).append((i, checked, theta, context))
        for task, members in groups.items():
            try:
                results = self._batch(task).run([(theta, context) for _, _, theta, context in members])
                for (i, request, _, _), result in zip(members, results):
                    replies[i] = result.reply(request.request_id)
            except Exception as err:  # a bug or a failing scene: every request of the batch gets the reason
                for i, request, _, _ in members:
                    replies[i] = RolloutReply(request_id=request.request_id,
                                              error=f"gateway: the rollout failed: {describe(err)}")
        return replies
