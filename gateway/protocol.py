"""Messages the learner and the gateway exchange (control plane: JSON with ``"schema": 1``).

A ``RolloutRequest`` asks for one episode with a parameter set theta (``S``, ``D``, ``x``,
``l``) and a context; a ``RolloutReply`` reports its return, success, insertion time, safety
events and stiffness trace, or an ``error`` saying why nothing ran. Parsing validates every
field and names the bad one.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

SCHEMA = 1


def _require(data: dict, name: str, kind: type | tuple[type, ...], where: str):
    if name not in data:
        raise ValueError(f"{where}.{name}: missing")
    value = data[name]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise ValueError(f"{where}.{name}: expected {kind}, got {value!r:.60}")
    return value


def _check_schema(data: dict, where: str) -> None:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(data).__name__}")
    if data.get("schema") != SCHEMA:
        raise ValueError(f"{where}.schema: expected {SCHEMA}, got {data.get('schema')!r}")


@dataclass(frozen=True)
class RolloutRequest:
    """One episode: ``task``, friction ``context``, parameters ``params`` (lists S, D, x, l),
    a client-chosen ``request_id`` and the ``seed`` recorded with it."""

    task: str
    context: float
    params: dict
    request_id: str = ""
    seed: int = 0

    def to_json(self) -> str:
        return json.dumps({"schema": SCHEMA, **asdict(self)})

    @classmethod
    def from_json(cls, text: str | bytes) -> "RolloutRequest":
        """Parse and validate; a bad field is a ValueError naming it."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"rollout request: expected JSON, {err}") from None
        _check_schema(data, "rollout request")
        context = float(_require(data, "context", (int, float), "rollout request"))
        if not math.isfinite(context):
            raise ValueError(f"rollout request.context: expected a finite number, got {context}")
        params = _require(data, "params", dict, "rollout request")
        missing = [k for k in ("S", "D", "x", "l") if k not in params]
        if missing:
            raise ValueError(f"rollout request.params: missing {missing}, expected S, D, x, l")
        return cls(task=_require(data, "task", str, "rollout request"), context=context, params=params,
                   request_id=str(data.get("request_id", "")), seed=int(data.get("seed", 0)))


@dataclass(frozen=True)
class RolloutReply:
    """The outcome of a ``RolloutRequest``; ``error`` is set (and the rest empty) when the
    request was refused (bad parameters, unknown task, context out of range)."""

    request_id: str
    error: str | None = None
    return_: float = float("nan")
    success: bool = False
    insertion_time_s: float | None = None
    steps: int = 0
    aborted: str | None = None
    peak_torque: float = 0.0
    peak_contact_force: float = 0.0
    safety_events: list = field(default_factory=list)
    stiffness_trace: list = field(default_factory=list)
    trace_period_s: float = 0.0

    def to_json(self) -> str:
        data = asdict(self)
        data["return"] = data.pop("return_")
        return json.dumps({"schema": SCHEMA, **data})

    @classmethod
    def from_json(cls, text: str | bytes) -> "RolloutReply":
        data = json.loads(text)
        _check_schema(data, "rollout reply")
        data = dict(data)
        data.pop("schema")
        data["return_"] = data.pop("return", float("nan"))
        return cls(**data)
