"""Batched episodes equal the same episodes run alone (``gateway.batch`` against
``gateway.rollout.EpisodeRunner.run``): success, step count, abort reason, safety events and the
stiffness trace identical, the return to 1e-9 relative, on both tasks, for seated, timed-out and
safety-aborted episodes in one batch."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.batch import BatchRunner
from gateway.protocol import RolloutRequest
from gateway.rollout import EpisodeRunner
from gateway.service import Gateway
from learner.parameterization import family_for
from rt_controller.controllers import fixed_gain_params
from safety import ParamsRejected, validate_params
from tasks import load_task


def _mixed_batch(task: str, runner: EpisodeRunner, n_random: int) -> list:
    """A baseline that seats, a soft controller that times out, a stiff one the safety layer stops,
    and random members of the learned family (seating, failing, tripping)."""
    spec = load_task(task)
    mass, dim = spec.effective_mass, runner.dim
    items = [(fixed_gain_params(spec.baseline_stiffness(0.9), mass, dim), 0.9),
             (fixed_gain_params(20.0, mass, dim), 1.5),
             (fixed_gain_params(runner.limits.stiffness_max * 0.9, mass, dim, damping_ratio=0.05), 0.3)]
    family = family_for(task, k0=600.0)
    rng = np.random.default_rng(7)
    while len(items) < 3 + n_random:
        theta = family.to_theta(rng.normal(scale=1.0, size=family.size))
        try:
            validate_params(theta, runner.limits, dim)
        except ParamsRejected:
            continue
        items.append((theta, float(rng.uniform(*spec.context.range))))
    return items


@pytest.mark.parametrize("task, n_random", [("insertion2d", 9), ("insertion_panda", 5)])
def test_a_batched_episode_is_the_episode_run_alone(task, n_random):
    runner = EpisodeRunner(task)
    items = _mixed_batch(task, runner, n_random)
    alone = [runner.run(theta, mu) for theta, mu in items]
    batched = BatchRunner(task).run(items)
    kinds = {"seated": 0, "timed out": 0, "aborted": 0}
    for a, b in zip(alone, batched, strict=True):
        for key in ("success", "steps", "aborted", "insertion_time_s", "peak_contact_force", "depth"):
            assert a.info[key] == b.info[key], key
        assert b.info["return"] == pytest.approx(a.info["return"], rel=1e-9)
        assert b.info["peak_torque"] == pytest.approx(a.info["peak_torque"], rel=1e-9)
        assert b.safety_events == a.safety_events
        assert b.loop["safety_counts"] == a.loop["safety_counts"]
        assert b.stiffness_trace == pytest.approx(a.stiffness_trace, rel=1e-9)
        kinds["seated" if a.info["success"] else "aborted" if a.info["aborted"] else "timed out"] += 1
    assert all(kinds.values()), kinds  # the batch held every kind of ending


def test_the_gateway_batches_what_it_would_run_one_by_one_and_refuses_the_rest():
    gateway = Gateway()
    good = [RolloutRequest("insertion2d", mu, fixed_gain_params(k, 1.0, 2).to_dict(), f"r{i}")
            for i, (mu, k) in enumerate(((0.3, 3000.0), (1.5, 800.0), (0.9, 6000.0)))]
    bad_context = RolloutRequest("insertion2d", 3.0, good[0].params, "bad-context")
    too_stiff = RolloutRequest("insertion2d", 0.9, fixed_gain_params(1e6, 1.0, 2).to_dict(), "too-stiff")
    panda = RolloutRequest("insertion_panda", 0.9, fixed_gain_params(1500.0, 2.0, 3).to_dict(), "panda")
    requests = [good[0], bad_context, good[1], too_stiff, panda, good[2]]
    replies = gateway.handle_batch(requests)
    assert [r.request_id for r in replies] == [r.request_id for r in requests]
    one_by_one = [Gateway().handle(r) for r in requests]
    for batched, alone in zip(replies, one_by_one, strict=True):
        assert batched == alone
    assert replies[1].error.startswith("context: expected a friction coefficient in [0.3, 1.5]")
    assert replies[3].error is not None and replies[3].aborted.startswith("rejected: ")


def test_a_batch_of_a_fragile_part_breaks_seats_and_times_out_as_the_episodes_run_alone(tmp_path):
    """Fragile2D (``damage_speed``, ``reward.miss``): damaged, seated and timed-out episodes, fixed
    gains and random members of the learned family, batched equal the ones run alone to the last
    digit, the missed ones charged ``reward.miss`` (their return that much below the same batch
    under the file without it)."""
    task = "fragile2d"
    runner = EpisodeRunner(task)
    spec = runner.spec
    items = [(fixed_gain_params(6311.0, 1.0, 2), 0.3), (fixed_gain_params(6311.0, 1.0, 2), 1.5),
             (fixed_gain_params(2068.0, 1.0, 2), 1.5), (fixed_gain_params(2068.0, 1.0, 2, damping_ratio=0.5), 0.3),
             (fixed_gain_params(spec.baseline_stiffness(0.9), 1.0, 2), 0.9),
             (fixed_gain_params(runner.limits.stiffness_max * 0.9, 1.0, 2, damping_ratio=0.05), 0.3)]
    family = family_for(task, k0=3000.0)
    rng = np.random.default_rng(11)
    while len(items) < 15:
        theta = family.to_theta(rng.normal(scale=0.5, size=family.size))
        try:
            validate_params(theta, runner.limits, 2)
        except ParamsRejected:
            continue
        items.append((theta, float(rng.uniform(*spec.context.range))))
    alone = [runner.run(theta, mu) for theta, mu in items]
    batched = BatchRunner(task).run(items)
    kinds = {"seated": 0, "timed out": 0, "damaged": 0, "safety": 0}
    for a, b in zip(alone, batched, strict=True):
        for key in ("success", "steps", "aborted", "insertion_time_s", "peak_contact_force", "depth", "return",
                    "peak_torque", "distance"):
            assert a.info[key] == b.info[key], key
        assert b.safety_events == a.safety_events
        assert b.stiffness_trace == a.stiffness_trace
        aborted = a.info["aborted"] or ""
        kinds["seated" if a.info["success"] else "damaged" if aborted.startswith("damaged:")
              else "safety" if aborted.startswith("safety:") else "timed out"] += 1
    assert all(kinds.values()), kinds
    assert spec.reward.miss > 0
    free = tmp_path / "fragile_free.toml"
    free.write_text(spec.path.read_text().replace("miss = 25.0 ", "miss = 0.0 "))
    uncharged = BatchRunner(str(free)).run(items)
    for a, b in zip(batched, uncharged, strict=True):
        assert a.info["success"] == b.info["success"] and a.info["steps"] == b.info["steps"]
        assert a.info["return"] == b.info["return"] - (0.0 if a.info["success"] else spec.reward.miss)
