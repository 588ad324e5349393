"""An operator-guided training session: the thesis's friction protocol (ch. 5) with a person in
the loop, independent of the user interface.

On a robot friction cannot be set by software, so the operator "replace[s] objects in the
environment with materials possessing the requested friction value after each rollout". The
contexts are the part catalogue's (``learner.catalogue``); CREPS (thesis 2.1.3,
``learner.reps``) runs here, off-board, over the learned parameterisation
(``learner.parameterization``, mapped through eq. 3.1), and each rollout's parameter set goes to
the robot (``learner.robot_link.SessionRobot``).

Per iteration: ``rollouts`` training rollouts whose parts the learner chooses so that the batch
covers the catalogue (shuffled rounds over the parts), a REPS update on the rollouts kept, then
the policy's mean evaluated once on every part. The initial policy is evaluated the same way
before the first iteration. Each rollout:

1. the robot homes; the operator is asked to mount the part (a copy, rotating over the
   copies) and answers ``confirm``, ``skip`` (that copy is unavailable this iteration: the
   learner asks for another copy or the least-used available part) or ``abort``; nothing
   moves before ``confirm``;
2. the parameter set is sampled and journaled, the rollout runs;
3. the operator may relabel the outcome: ``ok`` (as measured), ``jammed``, ``dropped``,
   ``safety_stop`` (failures, charged the worst return seen so far in the session) or
   ``discard`` (not learned from, not counted). A rollout the operator e-stopped defaults to
   ``discard``.

``estop`` is an answer at every prompt (the robot's estop is sent, then the operator is asked to
recover or abort) and the operator may call ``Session.estop`` during motion.

Nothing is lost: every prompt, answer, parameter set, rollout result and update is a record of
the journal (``learner.journal``) before the session goes on. ``resume`` rebuilds the state from
the journal alone by running the same protocol again with the journal's answers and results in
place of the operator's and the robot's (each record the replay produces must equal the journal's,
or the resume stops with the line that disagrees); a rollout whose motion began but has no result
is asked about (``rerun`` or ``discard``), never counted silently; after a resume a part is
confirmed again before anything moves.
"""

from __future__ import annotations

import json
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from gateway.files import write_atomic
from gateway.protocol import RolloutRequest, new_run_id
from learner.catalogue import Catalogue
from learner.journal import Journal, JournalError, read_journal
from learner.parameterization import ImpedanceFamily
from learner.policy import Policy
from learner.reps import CREPS
from learner.robot_link import SessionRobot
from learner.trainer import TrainConfig, family_of, make_learner, update_options, with_earlier_fields
from learner.versions import package_versions

LABELS = ("ok", "jammed", "dropped", "safety_stop", "discard")
FAILURES = ("jammed", "dropped", "safety_stop")
MOUNT_ANSWERS = ("confirm", "skip", "abort", "estop")
SUCCESS_GOAL = 0.9
NOT_REPLAYED = ("torn", "resumed", "end")  # facts about the file and the process, not the protocol
RESULT_FIELDS = ("error", "return", "success", "insertion_time_s", "aborted", "steps", "peak_torque",
                 "peak_contact_force")


class SessionAborted(Exception):
    """The operator aborted; the journal holds everything so far (``--resume`` continues)."""


class OperatorGone(Exception):
    """The operator's input ended (EOF on the terminal) while a prompt waited: the session
    aborts as if the operator had answered ``abort`` (the prompt is asked again on resume)."""


@dataclass(frozen=True)
class SessionConfig:
    """A session: the protocol's numbers (``train``, as ``civic train``'s), the ``catalogue``
    and the ``init`` policy (embedded, so the journal alone defines the session)."""

    train: TrainConfig
    catalogue: Catalogue
    init: Policy | None = None

    def __post_init__(self) -> None:
        for name, value in (("context_sampling", "uniform"), ("context_open_success", None)):
            if getattr(self.train, name) != value:  # a session's frictions are the parts the operator loads
                raise ValueError(f"train.{name}: a session draws its contexts from the catalogue and opens no "
                                 f"context step by its batches' success; expected {value!r}, got "
                                 f"{getattr(self.train, name)!r}")
        if self.init is None:
            return
        ours, theirs = self.train.spec, self.init.spec
        if theirs.identity != ours.identity:
            raise ValueError(f"init: a policy of task {theirs.name!r} ({theirs.path}), expected {ours.name!r} "
                             f"({ours.path})")

    def to_dict(self) -> dict:
        return {"train": asdict(self.train), "catalogue": self.catalogue.to_dict(),
                "init": None if self.init is None else self.init.to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> "SessionConfig":
        init = data.get("init")
        return cls(train=TrainConfig(**with_earlier_fields(data["train"])), catalogue=Catalogue.from_dict(data["catalogue"]),
                   init=None if init is None else Policy.from_dict(init, "journal start.config.init"))

    def family(self) -> ImpedanceFamily:
        return family_of(self.train) if self.init is None else self.init.impedance_family()

    def learner(self) -> CREPS:
        t = self.train
        if self.init is None:
            return make_learner(t)
        return self.init.learner(**update_options(t, np.asarray(self.init.W).shape[1]))


@dataclass(frozen=True)
class MountPrompt:
    """Mount ``part`` (copy ``copy`` of ``copies``, context ``context``) for a ``purpose``
    (``train``, ``eval``, or ``init``: the initial policy's evaluation) rollout."""

    part: str
    copy: int
    copies: int
    context: float
    purpose: str
    iteration: int
    slot: int
    rerun: bool = False


@dataclass(frozen=True)
class Outcome:
    """A rollout's measured outcome, shown for relabelling."""

    rollout: str
    part: str
    purpose: str
    success: bool
    return_: float
    aborted: str | None
    insertion_time_s: float | None
    error: str | None
    estopped: bool


@dataclass(frozen=True)
class SessionView:
    """What stays on the operator's screen."""

    iteration: int
    iterations: int
    phase: str
    train_rollouts: int
    rollouts_budget: int
    stiffness: dict        # part -> (k0, s1, l1) of the current policy's mean
    running: dict          # part -> [successes, kept training rollouts]
    last_eval: dict        # part -> success (None: not evaluated)


class Operator(Protocol):
    """The person (or a simulation of one) in the loop. A prompt whose answer can never come
    (the terminal's input ended) raises ``OperatorGone``: the session aborts, nothing lost."""

    def mount(self, prompt: MountPrompt) -> str:
        """``confirm``, ``skip``, ``abort`` or ``estop``."""

    def relabel(self, outcome: Outcome) -> str:
        """One of ``LABELS``, or ``estop``."""

    def interrupted(self, rollout: dict) -> str:
        """A rollout that was moving when the session died: ``rerun`` or ``discard``."""

    def after_estop(self) -> str:
        """``recover`` or ``abort``."""

    def show(self, view: SessionView) -> None:
        """Refresh the screen."""

    def motion(self, rollout: str | None) -> None:
        """A rollout starts moving (its id) or stops (None): the e-stop key stays live."""


@dataclass
class _Batch:
    """One iteration's training data and availability."""

    contexts: list = field(default_factory=list)
    z: list = field(default_factory=list)
    returns: list = field(default_factory=list)
    successes: list = field(default_factory=list)
    unavailable: set = field(default_factory=set)  # (part, copy)
    uses: dict = field(default_factory=dict)


def journaled_config(out_dir: str | Path) -> tuple[SessionConfig, list[dict]]:
    """The configuration a session's journal was started with, and the journal's records."""
    path = Path(out_dir) / "journal.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"resume: no journal in {out_dir}")
    records, _, _ = read_journal(path)
    if not records or records[0]["type"] != "start":
        raise JournalError(f"{path}:1: expected a start record")
    return SessionConfig.from_dict(records[0]["config"]), records


class Session:
    """Runs (or resumes) a session in ``out_dir`` with ``robot`` and ``operator``."""

    def __init__(self, out_dir: str | Path, robot: SessionRobot, operator: Operator,
                 config: SessionConfig | None = None, resume: bool = False) -> None:
        self.out = Path(out_dir)
        self.robot = robot
        self.operator = operator
        path = self.out / "journal.jsonl"
        if resume:
            journaled, snapshot = journaled_config(self.out)
            if config is not None and config.to_dict() != journaled.to_dict():
                raise ValueError(f"resume: the journal in {self.out} was started with another configuration; "
                                 f"resume without one, or use another --out")
            config = journaled
        else:
            if config is None:
                raise ValueError("config: a new session needs a configuration")
            if path.exists():
                raise ValueError(f"out: {self.out} already holds a journal; use --resume {self.out} or another --out")
            snapshot = []
            self.out.mkdir(parents=True, exist_ok=True)
        self.config = config
        self.catalogue = config.catalogue
        self.family = config.family()
        self.learner = config.learner()
        self.rng = np.random.default_rng(config.train.seed)
        self._replay = snapshot
        self.run_id = new_run_id()  # in front of the request ids (the journal's rollout ids stay as they are)
        self._cursor = 0
        self.journal = Journal(path)
        if resume:
            self.journal.write("resumed", journal_records=len(snapshot))
        self._confirmed_live = False
        self._estop_lock = threading.Lock()
        self._estopped_in_motion = False
        self.history: dict[str, list] = {"eval_success": [], "eval_return": [], "train_return": [],
                                         "train_success": [], "kl": [], "ess": [], "eval_parts": [],
                                         "rollouts_after": []}
        self.initial_eval: dict | None = None
        self.running = {name: [0, 0] for name in self.catalogue.names}
        self.last_eval: dict = {name: None for name in self.catalogue.names}
        self.copy_uses = {name: 0 for name in self.catalogue.names}
        self.rollouts_kept = 0       # rollouts that moved and were not discarded
        self.train_rollouts = 0
        self.worst_return: float | None = None
        self.iteration = 0
        self.done = False

    # -- journal and replay -----------------------------------------------------------------
    def _skip_unreplayed(self) -> None:
        while self._cursor < len(self._replay) and self._replay[self._cursor]["type"] in NOT_REPLAYED:
            self._cursor += 1

    def replaying(self) -> bool:
        """True while the protocol is re-run from the journal (resume)."""
        self._skip_unreplayed()
        return self._cursor < len(self._replay)

    def _peek(self) -> dict | None:
        return self._replay[self._cursor] if self.replaying() else None

    def _record(self, type_: str, **fields) -> bool:
        """Journal a record, or in replay check it against the journal's; True if replayed."""
        fields = json.loads(json.dumps(fields))
        if self.replaying():
            expected = self._replay[self._cursor]
            got = {k: v for k, v in expected.items() if k not in ("seq", "type", "wall_time")}
            if expected["type"] != type_ or got != fields:
                raise JournalError(f"{self.journal.path}:{expected['seq'] + 1}: the journal says {expected['type']} "
                                   f"{json.dumps(got)[:160]}, the replay gives {type_} {json.dumps(fields)[:160]}")
            self._cursor += 1
            return True
        self.journal.write(type_, **fields)
        return False

    def _ask(self, kind: str, prompt: dict, choices: tuple[str, ...], live) -> str:
        """Journal a prompt, then its answer: the journal's in replay, else ``live()``'s. An
        ``abort`` in the journal is asked again (the resume is the operator's decision to go on)."""
        self._record("prompt", kind=kind, **prompt)
        nxt = self._peek()
        if nxt is not None:
            if nxt["type"] != "answer" or nxt.get("kind") != kind:
                raise JournalError(f"{self.journal.path}:{nxt['seq'] + 1}: expected the answer to a {kind} prompt, "
                                   f"got {nxt['type']}")
            self._cursor += 1
            if nxt["answer"] != "abort":
                return nxt["answer"]
            del self._replay[self._cursor:]  # what followed the abort was its consequence: go on live
        try:
            answer = live()
        except OperatorGone as gone:
            self._abort(f"no answer at the {kind} prompt: {gone}")
        if answer not in choices:
            raise ValueError(f"{kind}: expected one of {choices}, got {answer!r:.40}")
        self._record("answer", kind=kind, answer=answer)
        return answer

    # -- the protocol -----------------------------------------------------------------------
    def view(self, phase: str) -> SessionView:
        contexts = self.catalogue.contexts
        gains = [self.family.gains(z) for z in np.atleast_2d(self.learner.mean(contexts))]
        return SessionView(iteration=self.iteration, iterations=self.config.train.iterations, phase=phase,
                           train_rollouts=self.train_rollouts,
                           rollouts_budget=self.config.train.iterations * self.config.train.rollouts,
                           stiffness=dict(zip(self.catalogue.names, gains)),
                           running={k: list(v) for k, v in self.running.items()}, last_eval=dict(self.last_eval))

    def estop(self, source: str = "operator") -> None:
        """E-stop from another thread while a rollout moves (the operator's key listener)."""
        with self._estop_lock:
            self._estopped_in_motion = True
        self.robot.estop(source)

    def _handle_estop(self, where: str) -> None:
        """The operator pressed e-stop at a prompt (or a rollout was stopped): stop, then recover or abort."""
        if not self.replaying():
            self.robot.estop(f"operator at {where}")
        self._record("estop", where=where)
        self._recover(where)

    def _recover(self, where: str, on_abort: str | None = None) -> None:
        """Ask to recover (or abort) until the robot has recovered; ``on_abort`` is the rollout
        to discard first if the operator aborts."""
        while True:
            answer = self._ask("recover", {"where": where}, ("recover", "abort"), self.operator.after_estop)
            if answer == "abort":
                if on_abort is not None:
                    self._record("outcome", rollout=on_abort, label="discard", reason="e-stopped")
                self._abort(f"aborted after the e-stop at {where}")
            nxt = self._peek()
            if nxt is None:
                result = self.robot.recover("operator")
                ok, error = bool(result.get("ok", False)), str(result.get("error"))[:300]
            else:  # replay: what the robot said then
                ok, error = nxt["type"] != "recover_refused", nxt.get("error")
            if ok:
                self._record("recovered", where=where)
                return
            self._record("recover_refused", where=where, error=error)

    def _abort(self, reason: str) -> None:
        self.journal.write("end", status="aborted", reason=reason)
        raise SessionAborted(reason)

    def _home(self) -> None:
        replayed = self._record("home")
        if not replayed or not self.replaying():  # a resume that stops here homes the arm itself
            self.robot.home()

    def _mount(self, prompt: MountPrompt) -> str:
        """Home, ask for the part; ``confirm`` or ``skip`` (``abort`` raises)."""
        while True:
            self._home()
            self.operator.show(self.view(prompt.purpose))
            answer = self._ask("mount", asdict(prompt), MOUNT_ANSWERS, lambda: self.operator.mount(prompt))
            if answer == "estop":
                self._handle_estop(f"mount {prompt.part}")
                continue
            if answer == "abort":
                self._abort(f"aborted at the mount prompt for {prompt.part}")
            if answer == "confirm" and not self.replaying():
                self._confirmed_live = True
            return answer

    def _choose(self, batch: _Batch, wanted: str) -> tuple[str, int] | None:
        """The part and copy to ask for: ``wanted`` if a copy is available, else the available
        part used least in this batch (catalogue order breaks ties); None if none is left."""
        def free_copy(name: str) -> int | None:
            copies = self.catalogue.part(name).copies
            for k in range(copies):
                copy = (self.copy_uses[name] + k) % copies + 1
                if (name, copy) not in batch.unavailable:
                    return copy
            return None

        order = [wanted] + sorted(self.catalogue.names, key=lambda n: (batch.uses.get(n, 0), self.catalogue.names.index(n)))
        for name in order:
            copy = free_copy(name)
            if copy is not None:
                return name, copy
        return None

    def _result_of(self, reply) -> dict:
        data = json.loads(reply.to_json())
        result = {k: data.get(k) for k in RESULT_FIELDS}
        if result["return"] is not None and not np.isfinite(result["return"]):
            result["return"] = None  # a refusal that ran nothing: strict JSON has no NaN
        result["safety_events"] = len(data.get("safety_events") or [])
        return result

    def _move(self, rollout: str, request: RolloutRequest, prompt: MountPrompt) -> dict | None:
        """Run ``request`` (after the confirmed mount): its journaled result, or None if discarded."""
        while True:
            if not self.replaying() and not self._confirmed_live:
                # resumed between a confirmation and the motion: the part is confirmed again first
                prompt = MountPrompt(**{**asdict(prompt), "rerun": True})
                if self._mount(prompt) != "confirm":
                    return None
            if not self._record("motion", rollout=rollout):
                with self._estop_lock:
                    self._estopped_in_motion = False
                self.operator.motion(rollout)
                try:
                    reply = self.robot.rollout(request)
                finally:
                    self.operator.motion(None)
                with self._estop_lock:
                    status = self.robot.status()
                    estopped = self._estopped_in_motion or status.get("state") == "estopped"
                # a fault (the safety layer's, the backend's) stops the robot as an e-stop does: the
                # operator recovers it, and the rollout measured the robot, not the parameters
                fault = {"fault": str(status.get("fault"))[:300]} if status.get("state") == "fault" else {}
                result = {**self._result_of(reply), "estopped": estopped or bool(fault), **fault}
                self._record("rollout_result", rollout=rollout, result=result)
                return result
            nxt = self._peek()
            if nxt is not None and nxt["type"] == "rollout_result":
                self._cursor += 1
                return nxt["result"]
            answer = self._ask("interrupted", {"rollout": rollout, "part": prompt.part}, ("rerun", "discard"),
                               lambda: self.operator.interrupted({"rollout": rollout, "part": prompt.part}))
            if answer == "discard":
                return None
            prompt = MountPrompt(**{**asdict(prompt), "rerun": True})
            if self._mount(prompt) != "confirm":
                return None

    def _rollout(self, purpose: str, slot: int, prompt: MountPrompt, z: np.ndarray) -> tuple[str, dict | None]:
        """One confirmed rollout and its label: ``(label, result)``; label ``discard`` is not learned from."""
        rollout = f"{self.config.train.seed}-{self.iteration}-{purpose}-{slot}"
        k0, s1, l1 = self.family.gains(z)
        theta = self.family.to_theta(z)
        request = RolloutRequest(task=self.config.train.spec.name, context=prompt.context, params=theta.to_dict(),
                                 request_id=f"{self.run_id}-{rollout}", seed=self.config.train.seed)
        self._record("rollout_start", rollout=rollout, purpose=purpose, iteration=self.iteration, slot=slot,
                     part=prompt.part, copy=prompt.copy, context=prompt.context, z=list(map(float, z)),
                     gains={"k0": k0, "s1": s1, "l1": l1}, params=theta.to_dict())
        result = self._move(rollout, request, prompt)
        if result is None:
            self._record("outcome", rollout=rollout, label="discard", reason="interrupted")
            return "discard", None
        if result["estopped"]:
            self._record("estop", where=f"rollout {rollout}", **({"fault": result["fault"]} if "fault" in result else {}))
            self._recover(f"rollout {rollout}", on_abort=rollout)
        if result["error"] and result["aborted"] is None:
            self._record("outcome", rollout=rollout, label="discard", reason=f"not run: {result['error']}")
            return "discard", None
        outcome = Outcome(rollout=rollout, part=prompt.part, purpose=purpose, success=bool(result["success"]),
                          return_=float(result["return"]), aborted=result["aborted"],
                          insertion_time_s=result["insertion_time_s"], error=result["error"],
                          estopped=bool(result["estopped"]))
        while True:
            label = self._ask("relabel", {"rollout": rollout, "measured_success": outcome.success,
                                          "estopped": outcome.estopped}, LABELS + ("estop",),
                              lambda: self.operator.relabel(outcome))
            if label != "estop":
                break
            self._handle_estop(f"relabel {rollout}")
        success = outcome.success and label == "ok"
        value = outcome.return_
        if label in FAILURES:
            value = min(value, self.worst_return if self.worst_return is not None else value)
        self._record("outcome", rollout=rollout, label=label, success=success,
                     **({"return": value} if label != "discard" else {}))
        if label != "discard":
            self.worst_return = value if self.worst_return is None else min(self.worst_return, value)
            self.rollouts_kept += 1
        return label, (None if label == "discard" else {"success": success, "return": value})

    def _train_batch(self) -> _Batch:
        cfg = self.config.train
        batch = _Batch()
        names = self.catalogue.names
        order: list[str] = []
        while len(order) < cfg.rollouts:  # shuffled rounds over the catalogue: each batch covers it
            order.extend(names[i] for i in self.rng.permutation(len(names)))
        for slot in range(cfg.rollouts):
            while True:
                choice = self._choose(batch, order[slot])
                if choice is None:
                    self._record("batch_short", iteration=self.iteration, slot=slot,
                                 reason="every copy of every part was skipped")
                    return batch
                name, copy = choice
                part = self.catalogue.part(name)
                prompt = MountPrompt(part=name, copy=copy, copies=part.copies, context=part.context, purpose="train",
                                     iteration=self.iteration, slot=slot)
                if self._mount(prompt) == "confirm":
                    break
                batch.unavailable.add((name, copy))
            self.copy_uses[name] += 1
            batch.uses[name] = batch.uses.get(name, 0) + 1
            z = self.learner.sample(np.array([part.context]), self.rng)[0]
            label, kept = self._rollout("train", slot, prompt, z)
            self.train_rollouts += 1
            if kept is not None:
                batch.contexts.append(part.context)
                batch.z.append(z)
                batch.returns.append(kept["return"])
                batch.successes.append(kept["success"])
                self.running[name][0] += int(kept["success"])
                self.running[name][1] += 1
            self.operator.show(self.view("train"))
        return batch

    def _evaluate(self, purpose: str = "eval") -> dict:
        """The policy's mean once on every part: success and return per part (None if skipped);
        ``purpose`` ``init`` for the initial policy's evaluation."""
        parts: dict = {}
        unavailable: set = set()
        for slot, part in enumerate(self.catalogue.parts):
            result = None
            batch = _Batch(unavailable=unavailable)
            while True:
                choice = self._choose(batch, part.name)
                if choice is None or choice[0] != part.name:
                    break
                prompt = MountPrompt(part=part.name, copy=choice[1], copies=part.copies, context=part.context,
                                     purpose=purpose, iteration=self.iteration, slot=slot)
                if self._mount(prompt) == "confirm":
                    self.copy_uses[part.name] += 1
                    _, result = self._rollout(purpose, slot, prompt, np.asarray(self.learner.mean(part.context)))
                    break
                unavailable.add((part.name, choice[1]))
            parts[part.name] = result
            self.last_eval[part.name] = None if result is None else result["success"]
            self.operator.show(self.view(purpose))
        return parts

    def _eval_record(self, parts: dict) -> dict:
        done = [r for r in parts.values() if r is not None]
        return {"parts": {n: r for n, r in parts.items()},
                "success": float(np.mean([r["success"] for r in done])) if done else None,
                "return": float(np.mean([r["return"] for r in done])) if done else None}

    def run(self, stop_at_success: float | None = None) -> dict:
        """Run the session to its end (or to an abort, raising ``SessionAborted``); the summary.
        ``stop_at_success``: end early once an evaluation's success over the parts reaches it
        (the operator's time is the budget on a robot)."""
        cfg = self.config.train

        def reached(evaluation: dict) -> bool:
            return stop_at_success is not None and (evaluation["success"] or 0.0) >= stop_at_success

        try:
            self._record("start", config=self.config.to_dict())
            self._record("phase", name="initial evaluation")
            initial = self._eval_record(self._evaluate("init"))
            self._record("evaluated", iteration=-1, **initial)
            self.initial_eval = initial
            stop = reached(initial)
            while self.iteration < cfg.iterations and not stop:
                self._record("phase", name="train", iteration=self.iteration)
                batch = self._train_batch()
                info = None
                if len(batch.returns) >= 2:
                    info = self.learner.update(np.array(batch.contexts), np.array(batch.z), np.array(batch.returns))
                self._record("update", iteration=self.iteration, kept=len(batch.returns),
                             kl=None if info is None else info.kl, ess=None if info is None else info.ess,
                             W=self.learner.W.tolist(), cov=self.learner.cov.tolist())
                evaluation = self._eval_record(self._evaluate())
                self._record("evaluated", iteration=self.iteration, **evaluation)
                h = self.history
                h["eval_success"].append(evaluation["success"])
                h["eval_return"].append(evaluation["return"])
                h["eval_parts"].append(evaluation["parts"])
                h["train_return"].append(float(np.mean(batch.returns)) if batch.returns else None)
                h["train_success"].append(float(np.mean(batch.successes)) if batch.successes else None)
                h["kl"].append(None if info is None else info.kl)
                h["ess"].append(None if info is None else info.ess)
                h["rollouts_after"].append(self.train_rollouts)
                self.iteration += 1
                stop = reached(evaluation)
            self.done = True
            summary = self.summary()
            self.journal.write("end", status="complete")
            return summary
        finally:
            write_atomic(self.out / "summary.json", json.dumps(self.summary(), indent=1))

    def summary(self) -> dict:
        """``civic train``'s summary format for one seed, plus success per part."""
        cfg = self.config.train
        contexts = self.catalogue.contexts
        gains = [self.family.gains(z) for z in np.atleast_2d(self.learner.mean(contexts))]
        reached = next((i for i, s in enumerate(self.history["eval_success"]) if s is not None and s >= SUCCESS_GOAL), None)
        initial_ok = self.initial_eval is not None and (self.initial_eval["success"] or 0) >= SUCCESS_GOAL
        last_parts = self.history["eval_parts"][-1] if self.history["eval_parts"] else (
            self.initial_eval["parts"] if self.initial_eval else {})
        return {
            "task": cfg.task, "algo": cfg.algo, "seeds": [cfg.seed],
            "protocol": {k: v for k, v in asdict(cfg).items() if k not in ("task", "algo", "seed")},
            "eval_success": [self.history["eval_success"]], "eval_return": [self.history["eval_return"]],
            "train_return": [self.history["train_return"]],
            "final_eval_success": [self.history["eval_success"][-1] if self.history["eval_success"] else None],
            "final_eval_return": [self.history["eval_return"][-1] if self.history["eval_return"] else None],
            "policy_gains": {str(cfg.seed): {str(p.context): dict(zip(("k0", "s1", "l1"), g))
                                             for p, g in zip(self.catalogue.parts, gains)}},
            "catalogue": self.catalogue.to_dict(),
            "initial_eval": self.initial_eval,
            "parts": {p.name: {"context": p.context,
                               "final_success": None if last_parts.get(p.name) is None else last_parts[p.name]["success"],
                               "final_return": None if last_parts.get(p.name) is None else last_parts[p.name]["return"],
                               "train_success": self.running[p.name][0], "train_rollouts": self.running[p.name][1],
                               "k0": g[0]} for p, g in zip(self.catalogue.parts, gains)},
            "iterations_done": self.iteration,
            "train_rollouts": self.train_rollouts,
            "versions": package_versions(),
            "rollouts_kept": self.rollouts_kept,
            "rollouts_to_success": 0 if initial_ok else (None if reached is None else self.history["rollouts_after"][reached]),
            "success_goal": SUCCESS_GOAL,
            "complete": self.done,
            "init": None if self.config.init is None else self.config.init.source,
        }
