"""The gateway's request handling: a ``RolloutRequest`` in, a ``RolloutReply`` out.

Bad requests (unknown task, context out of range) get a reply with ``error`` naming the field;
nothing runs and the gateway keeps serving. A parameter set that fails the safety validation
is refused the same way, and its reply also carries the return of an episode aborted before
its first step (``aborted`` says why), so a learner can score the sample instead of crashing.
"""

from __future__ import annotations

from gateway.protocol import RolloutReply, RolloutRequest
from gateway.rollout import EpisodeRunner
from rt_controller.params import ImogicParams
from safety import ParamsRejected
from sim_backend.tasks import check_context, task_spec


class Gateway:
    """Serves rollouts on MuJoCo backends, one ``EpisodeRunner`` per task, made on first use."""

    def __init__(self) -> None:
        self._runners: dict[str, EpisodeRunner] = {}

    def runner(self, task: str) -> EpisodeRunner:
        """The task's episode runner."""
        task_spec(task)
        if task not in self._runners:
            self._runners[task] = EpisodeRunner(task)
        return self._runners[task]

    @staticmethod
    def _refuse(runner: EpisodeRunner, request: RolloutRequest, context: float, err: Exception) -> RolloutReply:
        info = runner.refuse(context, f"rejected: {err}").info
        return RolloutReply(request_id=request.request_id, error=str(err), return_=info["return"], aborted=info["aborted"])

    def handle(self, request: RolloutRequest) -> RolloutReply:
        """Run ``request``, or refuse it with a reason."""
        try:
            runner = self.runner(request.task)
            context = check_context(request.context)
        except ValueError as err:
            return RolloutReply(request_id=request.request_id, error=str(err))
        try:
            theta = ImogicParams.from_dict(request.params)  # missing fields, wrong shapes, NaN
        except ValueError as err:
            return self._refuse(runner, request, context, err)
        try:
            result = runner.run(theta, context)  # validates theta against the limits before anything moves
        except ParamsRejected as err:
            return self._refuse(runner, request, context, err)
        return result.reply(request.request_id)
