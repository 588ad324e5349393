"""Policy files: civic train exports them, --init reads a run directory, a seed directory's
checkpoint or the file itself, and a malformed file names its field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from learner.clients import InProcessClient
from learner.experiment import run_experiment
from learner.policy import load_policy, policy_of
from learner.trainer import TrainConfig, make_learner


def test_train_exports_the_policy_a_session_starts_from(tmp_path):
    client = InProcessClient(workers=1)
    try:
        summary = run_experiment("insertion2d", "creps", [0, 1], tmp_path, client=client, quiet=True,
                                 iterations=1, rollouts=3, eval_contexts=1)
    finally:
        client.close()
    best = summary["policy"]["seed"]
    from_run = load_policy(tmp_path)
    from_file = load_policy(tmp_path / f"seed_{best}" / "policy.json")
    (tmp_path / f"seed_{best}" / "policy.json").unlink()
    from_checkpoint = load_policy(tmp_path / f"seed_{best}")  # an older run: only the checkpoint
    for policy in (from_file, from_checkpoint):
        np.testing.assert_array_equal(np.asarray(policy.W), np.asarray(from_run.W))
        np.testing.assert_array_equal(np.asarray(policy.cov), np.asarray(from_run.cov))
    assert from_run.task == "insertion2d" and from_run.source["seed"] == best
    learner = from_run.learner(epsilon=1.0, reuse=3, prior_strength=3.0)
    np.testing.assert_array_equal(learner.W, np.asarray(from_run.W))
    np.testing.assert_array_equal(learner.cov, np.asarray(from_run.cov))


def test_a_malformed_policy_names_the_field(tmp_path):
    path = tmp_path / "policy.json"
    path.write_text(json.dumps({"schema": 1, "kind": "civic.policy", "task": "insertion2d", "algo": "creps",
                                "W": [[0.0, 0.0, 0.0]], "cov": [[1.0]], "family": {}}))
    with pytest.raises(ValueError, match=r"policy.json.family: expected an object with task, variant and k0, got {}"):
        load_policy(path)
    path.write_text('{"kind": "something else"}')
    with pytest.raises(ValueError, match="expected a civic policy"):
        load_policy(path)
    with pytest.raises(FileNotFoundError, match="neither policy.json nor checkpoint.json"):
        load_policy(tmp_path / "..")


CONFIG = TrainConfig("insertion2d", "creps", 0)  # full family: 15 parameters, a bias and 2 RBFs


def _write_policy(path, change):
    """A real policy file (the initial policy of ``CONFIG``) with ``change`` applied to its JSON."""
    data = json.loads(json.dumps(policy_of(CONFIG, make_learner(CONFIG)).to_dict()))
    change(data)
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("change, message", [
    (lambda d: d["family"].update(variant="reduced"),
     r"family.variant: 'reduced' learns \d+ parameters, but W \(3, 15\) has 15 columns; expected a variant and a W"),
    (lambda d: d["family"].update(variant="huge"), r"family.variant: expected one of \('reduced', 'full'"),
    (lambda d: d["family"].update(task="insertion_panda"), r"family.task: expected the policy's task 'insertion2d', got"),
    (lambda d: d["family"].update(k0=-5.0), r"family.k0: expected a stiffness in \(0, "),
    (lambda d: d.update(W=[row[:-1] for row in d["W"]]), r"family.variant: 'full' learns 15 parameters, but W \(3, 14\)"),
    (lambda d: d.update(W=d["W"][:2]), r"policy.json.centers: expected a finite \(1,\) array, got shape \(2,\)"),
    (lambda d: d["W"][0].__setitem__(0, float("nan")), r"policy.json.W: expected a finite \(m, n\) array, got shape "
                                                       r"\(3, 15\) with non-finite entries"),
    (lambda d: d["cov"][0].__setitem__(0, -1.0), r"policy.json.cov: expected a symmetric positive-definite \(15, 15\)"),
    (lambda d: d.update(width=None), r"policy.json.width: expected a positive finite RBF width, got None"),
    (lambda d: d.update(algo="ppo"), r"policy.json.algo: expected one of \('creps', 'ereps'\), got 'ppo'"),
    (lambda d: d.update(source=None), r"policy.json.source: expected an object"),
    (lambda d: d.update(schema=True), r"policy.json.schema: expected 1 \(this civic reads schema 1 policies\), got True"),
    (lambda d: d.update(schema=2), r"policy.json.schema: expected 1 .*, got 2"),
    (lambda d: d["W"][0].__setitem__(0, "1.0"), r"policy.json.W: expected a finite \(m, n\) array, got not an array of numbers"),
    (lambda d: d["W"][0].__setitem__(0, True), r"policy.json.W: expected a finite \(m, n\) array, got not an array of numbers"),
    (lambda d: d.update(source=[1, 2]), r"policy.json.source: expected an object"),
    (lambda d: d.update(task=["insertion2d"]), r"policy.json.task: expected a task name"),
])
def test_a_policy_whose_family_does_not_fit_its_arrays_is_refused_at_load(tmp_path, change, message):
    """A policy file whose ``family.variant`` (or task, k0) does not match its W's dimensions is
    refused when it is loaded (``civic session --init``), naming the file, the field, the value and
    what was expected, not later at ``to_theta``."""
    path = _write_policy(tmp_path / "policy.json", change)
    with pytest.raises(ValueError, match=message) as err:
        load_policy(path)
    assert str(path) in str(err.value)


def test_a_seed_directory_with_an_edited_checkpoint_is_refused_naming_the_file(tmp_path):
    learner = make_learner(CONFIG)
    state = {"config": {**CONFIG.__dict__}, "iteration": 1, "learner": learner.state_dict()}
    state["learner"]["W"] = [row[:-1] for row in state["learner"]["W"]]
    (tmp_path / "checkpoint.json").write_text(json.dumps(state))
    with pytest.raises(ValueError, match=r"init: .*checkpoint.json: learner.W: expected a finite \(3, 15\) array, "
                                         r"got shape \(3, 14\)"):
        load_policy(tmp_path)


def test_a_checkpoint_is_held_to_a_policy_file_s_bounds(tmp_path):
    """A seed directory with only its checkpoint is refused where its policy.json would be: a
    search wider than MAX_STD (sampling it overflows the family's exponentials)."""
    learner = make_learner(CONFIG)
    state = {"config": {**CONFIG.__dict__}, "iteration": 1, "learner": learner.state_dict()}
    state["learner"]["cov"] = (1e6 * np.eye(len(state["learner"]["cov"]))).tolist()
    (tmp_path / "checkpoint.json").write_text(json.dumps(state))
    with pytest.raises(ValueError, match=r"^init: .*checkpoint.json: learner.cov: expected standard deviations of "
                                         r"at most 100 .* got 1e\+03$"):
        load_policy(tmp_path)


def test_a_runs_seed_policies_or_an_error_naming_what_is_missing(tmp_path):
    from learner.policy import seed_policies

    with pytest.raises(ValueError, match="holds no seed_<n> directory"):
        seed_policies(tmp_path)
    (tmp_path / "seed_0").mkdir()
    with pytest.raises(ValueError, match="seed_0 holds neither policy.json nor checkpoint.json"):
        seed_policies(tmp_path)


def test_a_file_that_is_not_utf8_json_is_refused_naming_it(tmp_path):
    path = tmp_path / "return.png"
    path.write_bytes(b"\x89PNG\r\n")
    with pytest.raises(ValueError, match=r"return.png: expected a JSON policy file, 'utf-8' codec"):
        load_policy(path)


class _Refusing:
    """A client whose gateway refuses every request, as a busy or e-stopped one does."""

    def __init__(self) -> None:
        self.requests: list = []

    def run(self, requests):
        from gateway.protocol import RolloutReply

        self.requests += requests
        return [RolloutReply(request_id=r.request_id, error="rollout: e-stopped") for r in requests]

    def close(self) -> None:
        pass


@pytest.mark.parametrize("contexts, fed", [([-7.0], None), ([float("nan")], None), ([0.9], [5.0])])
def test_policy_rollouts_refuse_a_friction_outside_the_task_before_any_rollout(contexts, fed):
    """A friction (true or fed) outside the policy's task's range is a ValueError naming the context
    and the range, and nothing is sent (no reply without a return reaching a caller's float())."""
    from learner.policy import policy_rollouts

    client = _Refusing()
    policy = policy_of(CONFIG, make_learner(CONFIG))
    with pytest.raises(ValueError, match=r"context: expected a friction coefficient in \[0\.3, 1\.5\], got"):
        policy_rollouts(policy, client, contexts, fed)
    assert client.requests == []


def test_policy_rollouts_refused_by_the_gateway_are_a_value_error_naming_its_reason():
    from learner.policy import policy_rollouts

    policy = policy_of(CONFIG, make_learner(CONFIG))
    with pytest.raises(ValueError, match="rollout: e-stopped"):
        policy_rollouts(policy, _Refusing(), [0.9])


@pytest.mark.parametrize("change, message", [
    (lambda d: d["family"].update(k0=True), r"policy.json.family.k0: expected a stiffness in \(0, 50000\) N/m, got True"),
    (lambda d: d["family"].update(k0="500"), r"policy.json.family.k0: expected a stiffness in \(0, 50000\) N/m, got '500'"),
    (lambda d: d["family"].update(k0="abc"), r"policy.json.family.k0: expected a stiffness in \(0, 50000\) N/m, got 'abc'"),
    (lambda d: d.update(task="nope.toml") or d["family"].update(task="nope.toml"),
     r"policy.json.task: no file nope.toml"),
    (lambda d: d.update(task="/dev/null/x") or d["family"].update(task="/dev/null/x"),
     r"policy.json.task: no file /dev/null/x"),
    (lambda d: d.update(task="nope") or d["family"].update(task="nope"),
     r"policy.json.task: expected one of \['fragile2d', 'insertion2d', 'insertion_panda'\] or a task file's path"),
    (lambda d: d.update(cov=np.diag([1e308] * 15).tolist()),
     r"policy.json.cov: expected a symmetric positive-definite \(15, 15\) matrix"),
])
def test_a_policy_with_a_boolean_or_text_k0_an_unloadable_task_or_an_overflowing_cov_names_the_field(
        tmp_path, change, message):
    """``k0: true`` was read as 1 N/m and ``"500"`` as 500; a task file that is missing named no policy
    (a FileNotFoundError) and a huge covariance said only "Eigenvalues did not converge"."""
    path = _write_policy(tmp_path / "policy.json", change)
    with pytest.raises(ValueError, match=message) as err:
        load_policy(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("entry", [1e308, -1e308, 800.0])
def test_a_policy_whose_mean_overflows_is_refused_at_load_naming_w(tmp_path, entry, recwarn):
    """A finite ``W`` whose mean is no controller the safety layer accepts (its gains' exponentials
    overflow, or vanish to a stiffness that is not positive definite) loaded fine and failed only at the
    rollout, with a message that named no file and a RuntimeWarning."""
    path = _write_policy(tmp_path / "policy.json", lambda d: d["W"][0].__setitem__(0, entry))
    with pytest.raises(ValueError, match=r"policy.json.W: expected a mean that is a controller the safety layer "
                                         r"accepts at every friction of \[0.3, 1.5\]") as err:
        load_policy(path)
    assert str(path) in str(err.value)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_a_policy_whose_search_is_wider_than_its_samples_can_be_is_refused_at_load_naming_cov(tmp_path):
    """A finite positive-definite covariance of 1e300 loaded, and a session sampling from it drew
    parameter vectors of 1e150 whose gains overflow."""
    path = _write_policy(tmp_path / "policy.json", lambda d: d.update(cov=np.diag([1e300] * 15).tolist()))
    with pytest.raises(ValueError, match=r"policy.json.cov: expected standard deviations of at most 100 .*got 1e\+150"):
        load_policy(path)
    wide_but_sane = _write_policy(tmp_path / "wide.json", lambda d: d.update(cov=np.diag([99.0**2] * 15).tolist()))
    assert load_policy(wide_but_sane).cov[0][0] == pytest.approx(99.0**2)


def test_an_ereps_policy_starts_a_learner_with_a_creps_sessions_update_options():
    """``civic session`` always trains CREPS's config (residual fit, context test at 0.01): an
    ``--init`` policy of ``civic train --algo ereps`` has no context features, so the CREPS-only
    options are dropped for it, ``context_alpha`` and ``shared_weights`` among them (the first reached
    EREPS's joint fit and was refused: "context_alpha: expected a test level in (0, 1) with context_fit
    'residual'")."""
    from learner.reps import EREPS
    from learner.trainer import update_options

    ereps = TrainConfig(task="insertion2d", algo="ereps", seed=0)
    policy = policy_of(ereps, make_learner(ereps))
    session = TrainConfig(task="insertion2d", algo="creps", seed=0, shared_weights="contextual")
    learner = policy.learner(**update_options(session, np.asarray(policy.W).shape[1]))
    assert isinstance(learner, EREPS) and learner.context_open
    np.testing.assert_array_equal(learner.W, np.asarray(policy.W))


def test_a_creps_policy_with_context_weights_starts_a_tested_learner_closed_and_keeps_its_weights():
    """A policy whose run had opened its context step: the learner it starts tests its own batches
    (``context_open`` false) and, while no batch shows an effect, keeps the policy's context weights
    (only the context-free part moves) instead of dropping them."""
    from learner.trainer import update_options

    config = TrainConfig(task="insertion2d", algo="creps", seed=0)
    learner = make_learner(config)
    rng = np.random.default_rng(0)
    learner.W[1:] = 0.3 * rng.standard_normal(learner.W[1:].shape)  # context weights a run had learned
    policy = policy_of(config, learner)
    started = policy.learner(**update_options(config, learner.dim))
    assert not started.context_open and started.context_alpha == config.context_alpha
    contexts = rng.uniform(0.3, 1.5, 10)
    params = started.sample(contexts, rng)
    started.update(contexts, params, rng.standard_normal(10))  # returns without a context effect
    assert started.last_context_p > config.context_alpha and not started.context_open
    np.testing.assert_array_equal(started.W[1:], np.asarray(policy.W)[1:])
    assert not np.allclose(started.mean(0.9), policy.learner().mean(0.9))  # the context-free part did move
