"""The training protocol end to end on Insertion2D: logs, checkpoints, exact resume."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from learner.clients import InProcessClient
from learner.experiment import parse_seeds, run_experiment
from learner.trainer import TrainConfig, Trainer, training_contexts

SMALL = dict(iterations=4, rollouts=4, eval_contexts=2)


@pytest.fixture(scope="module")
def client():
    c = InProcessClient(workers=1)
    yield c
    c.close()


def test_a_killed_run_resumes_exactly(tmp_path, client):
    config = TrainConfig(task="insertion2d", algo="creps", seed=5, **SMALL)
    full = Trainer(config, client, tmp_path / "full")
    full.run()

    partial = Trainer(config, client, tmp_path / "killed")
    partial.step()
    partial.step()
    with partial.log_path.open("a") as log:  # the kill came mid-iteration: half a batch was logged
        log.write(json.dumps({"iteration": 2, "kind": "train"}) + "\n")
    resumed = Trainer(config, client, tmp_path / "killed")
    assert resumed.iteration == 2
    resumed.run()

    assert resumed.history == full.history
    np.testing.assert_array_equal(resumed.learner.W, full.learner.W)
    assert resumed.log_path.read_text() == full.log_path.read_text()
    lines = [json.loads(line) for line in full.log_path.read_text().splitlines()]
    assert len(lines) == SMALL["iterations"] * (SMALL["rollouts"] + SMALL["eval_contexts"]) + SMALL["eval_contexts"]
    assert {"context", "z", "k0_eig", "x1", "l1", "return", "success", "insertion_time_s"} <= set(lines[0])
    assert lines[0]["iteration"] == 0 and lines[0]["kind"] == "eval"  # iteration 0: the initial policy
    assert len(full.history["eval_success"]) == SMALL["iterations"] + 1 and full.history["kl_step"][0] is None
    bound = config.epsilon + (config.context_epsilon or 0.0)  # the residual fit's two steps (learner.reps)
    assert all(kl <= bound * 1.01 for kl in full.history["kl_step"][1:])  # the bound limits each step


def test_a_seated_batch_opens_the_context_step(tmp_path, client):
    """``context_open_success``: the run is the default's (the context test alone) until the first
    batch that seats that fraction of its rollouts, whose update opens the context step for good;
    the opening survives a resume (the learner's checkpoint keeps it)."""
    options = dict(task="insertion2d", algo="creps", seed=4, iterations=6, rollouts=4, eval_contexts=2)
    default = Trainer(TrainConfig(**options), client, tmp_path / "default")
    opening = Trainer(TrainConfig(**options, context_open_success=0.75), client, tmp_path / "opening")
    opened_at = None
    for iteration in range(options["iterations"] + 1):
        default.step()
        opening.step()
        seated = opening.history["train_success"][iteration]
        if opened_at is None and seated is not None and seated >= 0.75:
            opened_at = iteration
        assert opening.learner.context_open == (opened_at is not None or default.learner.context_open)
        if opened_at == iteration:  # the seating batch's own update takes the context step, not the next one's
            assert not np.array_equal(opening.learner.W[1:], default.learner.W[1:])
        if opened_at is None:
            np.testing.assert_array_equal(opening.learner.W, default.learner.W)
    assert opened_at == 3 and not default.learner.context_open  # two updates as the default's; its test never opens
    assert not np.array_equal(opening.learner.W[1:], default.learner.W[1:])  # the context weights moved
    assert Trainer(TrainConfig(**options, context_open_success=0.75), client, tmp_path / "opening").learner.context_open


@settings(max_examples=40, deadline=None)
@given(rollouts=st.integers(1, 30), seed=st.integers(0, 2**32 - 1),
       span=st.tuples(st.floats(0.3, 1.5), st.floats(0.3, 1.5)).map(sorted))
def test_training_contexts_follow_their_design(rollouts, seed, span):
    """``uniform`` is the thesis's independent draw (the generator's own, so runs before the field
    repeat); ``stratified`` one friction in each of ``rollouts`` equal strata; ``ends`` half the
    batch at each end of the range."""
    low, high = span
    config = TrainConfig("insertion2d", "creps", 0, rollouts=rollouts, context_min=low, context_max=high)
    uniform = training_contexts(config, np.random.default_rng(seed))
    np.testing.assert_array_equal(uniform, np.random.default_rng(seed).uniform(low, high, rollouts))
    stratified = training_contexts(replace(config, context_sampling="stratified"),
                                   np.random.default_rng(seed))
    width = (high - low) / rollouts
    strata = np.arange(rollouts)
    assert np.all((stratified >= low + strata * width - 1e-12) & (stratified <= low + (strata + 1) * width + 1e-12))
    ends = training_contexts(replace(config, context_sampling="ends"), np.random.default_rng(seed))
    assert ends.shape == (rollouts,) and set(ends) <= {low, high}
    assert abs(int(np.sum(ends == low)) - int(np.sum(ends == high))) <= (1 if low < high else rollouts)


def test_an_odd_batch_of_ends_draws_the_end_of_its_odd_rollout():
    """``ends`` with an odd batch: the odd rollout's end is drawn at random, not always the same end."""
    config = TrainConfig("insertion2d", "creps", 0, rollouts=3, context_sampling="ends")
    assert {float(training_contexts(config, np.random.default_rng(seed))[-1]) for seed in range(20)} == {0.3, 1.5}


@pytest.mark.parametrize("sampling", ["uniform", "stratified", "ends"])
def test_training_contexts_are_frictions_of_float_also_from_integer_bounds(sampling):
    """A friction range given as integers (``context_min=1``, as JSON's ``1`` arrives from
    ``learning_ablation.py``): every design returns floats, as its signature says ("ends" repeated the
    bounds themselves, an integer array)."""
    config = TrainConfig("insertion2d", "creps", 0, rollouts=3, context_sampling=sampling, context_min=1, context_max=1)
    contexts = training_contexts(config, np.random.default_rng(0))
    assert contexts.dtype == np.float64 and contexts.tolist() == [1.0, 1.0, 1.0]


def test_the_trainer_draws_its_batches_by_context_sampling(tmp_path, client):
    """``context_sampling`` reaches the trainer's batches, not only ``training_contexts``: "uniform"
    is the generator's draw after iteration 0's evaluation contexts, as before the field (runs made
    before it repeat bit for bit), "stratified" one friction per stratum, "ends" half at each end."""
    options = dict(task="insertion2d", algo="creps", seed=3, iterations=2, rollouts=4, eval_contexts=2)

    def train_contexts(sampling):
        trainer = Trainer(TrainConfig(**options, context_sampling=sampling), client, tmp_path / sampling)
        trainer.run()
        rows = [json.loads(line) for line in trainer.log_path.read_text().splitlines()]
        return [np.array([r["context"] for r in rows if r["kind"] == "train" and r["iteration"] == i]) for i in (1, 2)]

    rng = np.random.default_rng(options["seed"])
    rng.uniform(0.3, 1.5, options["eval_contexts"])  # iteration 0's evaluation contexts
    np.testing.assert_array_equal(train_contexts("uniform")[0], rng.uniform(0.3, 1.5, options["rollouts"]))
    strata = 0.3 + 0.3 * np.arange(4)
    for batch in train_contexts("stratified"):
        assert np.all((batch >= strata) & (batch <= strata + 0.3)), batch
    for batch in train_contexts("ends"):
        np.testing.assert_array_equal(batch, [0.3, 0.3, 1.5, 1.5])


def test_a_checkpoint_of_another_config_is_refused(tmp_path, client):
    Trainer(TrainConfig(task="insertion2d", algo="creps", seed=1, **SMALL), client, tmp_path).step()
    with pytest.raises(ValueError, match="use another --out"):
        Trainer(TrainConfig(task="insertion2d", algo="ereps", seed=1, **SMALL), client, tmp_path)


def test_experiment_writes_summary_and_plots(tmp_path, client):
    summary = run_experiment("insertion2d", "ereps", [0, 1], tmp_path, client=client, quiet=True,
                             iterations=2, rollouts=3, eval_contexts=2)
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["task"] == "insertion2d" and data["algo"] == "ereps" and data["seeds"] == [0, 1]
    assert np.shape(data["eval_success"]) == (2, 3) and np.shape(data["eval_return"]) == (2, 3)
    assert len(data["rollouts_to_95"]) == 2 and len(data["kl_step"][0]) == 3
    for png in ("return.png", "success.png", "stiffness.png"):
        assert (tmp_path / png).stat().st_size > 1000
    assert summary["rollouts_run"] == 2 * (2 * (3 + 2) + 2)
    import mujoco
    import numpy
    import pinocchio
    import scipy

    versions = data["versions"]  # what the run's digits depend on, as this process imported them
    assert (versions["numpy"], versions["scipy"], versions["mujoco"]) == (numpy.__version__, scipy.__version__,
                                                                          mujoco.__version__)
    assert versions["pin"] == pinocchio.__version__ and versions["python"].count(".") == 2


def test_config_and_seed_parsing_errors():
    assert parse_seeds("0-3,7") == [0, 1, 2, 3, 7]
    with pytest.raises(ValueError, match="seeds"):
        parse_seeds("a-b")
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(task="insertion2d", algo="ppo", seed=0)
    with pytest.raises(ValueError, match="task"):
        TrainConfig(task="insertion9d", algo="creps", seed=0)


@pytest.mark.parametrize("low, high", [(0.9, 0.9), (0.5, 0.7)])
def test_training_and_evaluation_draw_from_the_configured_context_range(tmp_path, client, low, high):
    config = TrainConfig(task="insertion2d", algo="creps", seed=3, iterations=2, rollouts=3, eval_contexts=2,
                         context_min=low, context_max=high)
    Trainer(config, client, tmp_path).run()
    contexts = [json.loads(line)["context"] for line in (tmp_path / "rollouts.jsonl").read_text().splitlines()]
    assert len(contexts) == 2 * (3 + 2) + 2 and all(low <= c <= high for c in contexts)


@pytest.mark.parametrize("fields, message", [({"context_min": 0.2}, "context_min: expected a friction"),
                                             ({"context_max": 1.6}, "context_max: expected a friction"),
                                             ({"context_min": "0.5"}, "context_min: expected a friction"),
                                             ({"context_min": 1.0, "context_max": 0.9}, "context_min: expected at most")])
def test_a_context_range_outside_the_tasks_is_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(task="insertion2d", algo="ereps", seed=0, **fields)


def test_a_second_run_into_a_directory_being_written_is_refused_at_once(tmp_path, client):
    """Two runs into one --out had both written every rollout into one log; the second is refused."""
    from learner.files import held_run_dir

    with held_run_dir(tmp_path):
        with pytest.raises(ValueError, match="being written by another run"):
            run_experiment("insertion2d", "ereps", [0], tmp_path, client=client, quiet=True, iterations=1, rollouts=2,
                           eval_contexts=1)
    assert not (tmp_path / "seed_0").exists() and not (tmp_path / "experiment.json").exists()
    run_experiment("insertion2d", "ereps", [0], tmp_path, client=client, quiet=True, iterations=1, rollouts=2,
                   eval_contexts=1)  # released: the run goes on
    assert (tmp_path / "summary.json").exists()


class _IdsClient:
    """A client that records the request ids it is asked to run (and runs them in process)."""

    def __init__(self, inner) -> None:
        self.inner, self.ids = inner, []

    def run(self, requests):
        self.ids += [r.request_id for r in requests]
        return self.inner.run(requests)


def test_request_ids_do_not_repeat_across_runs_of_one_seed(tmp_path, client):
    """Issue 19: ids were ``seed-iteration-kind-i``, the same in every run (and so in a gateway's
    recording file names); each Trainer now puts its own run id in front."""
    config = TrainConfig(task="insertion2d", algo="creps", seed=5, iterations=1, rollouts=2, eval_contexts=1)
    first, second = _IdsClient(client), _IdsClient(client)
    Trainer(config, first, tmp_path / "a").step()
    Trainer(config, second, tmp_path / "b").step()
    assert first.ids and len(first.ids) == len(second.ids) and not set(first.ids) & set(second.ids)
