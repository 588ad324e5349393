"""Runs on disk are checked, not trusted (issue 8): a checkpoint that disagrees with its log is a
clear error naming the file, never a silent resume; writes are atomic; a run directory holds one
experiment; pool workers end when the main process is killed."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from learner.clients import InProcessClient
from dataclasses import asdict

from learner.experiment import claim_run_dir, parse_seeds, run_experiment
from gateway.files import atomic_path
from learner.trainer import TrainConfig, Trainer, make_learner, with_earlier_fields

CONFIG = TrainConfig(task="insertion2d", algo="creps", seed=2, iterations=3, rollouts=2, eval_contexts=1)


@pytest.fixture(scope="module")
def client():
    c = InProcessClient(workers=1)
    yield c
    c.close()


@pytest.fixture(scope="module")
def trained(tmp_path_factory, client):
    """A run directory after iteration 0 (the initial policy's evaluation) and one of three updates."""
    out = tmp_path_factory.mktemp("run") / "seed_2"
    trainer = Trainer(CONFIG, client, out)
    trainer.step()
    trainer.step()
    return out


def copy(trained, tmp_path):
    shutil.copytree(trained, tmp_path / "run")
    return tmp_path / "run"


def edit_checkpoint(run, change):
    state = json.loads((run / "checkpoint.json").read_text())
    change(state)
    (run / "checkpoint.json").write_text(json.dumps(state))


def test_an_untouched_run_resumes(trained, tmp_path, client):
    resumed = Trainer(CONFIG, client, copy(trained, tmp_path))
    assert resumed.iteration == 2 and resumed.log_lines == 1 + (2 + 1)


@pytest.mark.parametrize("change, message", [
    (lambda s: s.pop("history"), "missing 'history'"),
    (lambda s: s.pop("rng"), "missing 'rng'"),
    (lambda s: s["learner"].clear(), "learner.W: missing"),
    (lambda s: s["rng"].clear(), "generator state unreadable"),
    (lambda s: s.update(iteration=1), "history.eval_success: expected 1 values"),
    (lambda s: s.update(iteration="2"), "iteration: expected int"),
    (lambda s: s["history"]["eval_return"].__setitem__(1, -1.0), "history of iteration 1"),
    (lambda s: s["history"]["train_success"].__setitem__(0, 0.0), "history of iteration 0"),
    (lambda s: s["history"]["kl"].append(0.1), "history.kl: expected 2 values"),
    (lambda s: s.update(log_lines=5), "log_lines: expected 4"),
])
def test_an_edited_checkpoint_is_an_error_naming_the_file(trained, tmp_path, client, change, message):
    run = copy(trained, tmp_path)
    edit_checkpoint(run, change)
    with pytest.raises(ValueError, match="checkpoint .*checkpoint.json") as err:
        Trainer(CONFIG, client, run)
    assert message in str(err.value)


def _drop_last_column(rows):
    return [row[:-1] for row in rows]


@pytest.mark.parametrize("change, message", [
    (lambda s: s["learner"].update(W=_drop_last_column(s["learner"]["W"])),
     r"learner.W: expected a finite \(3, 15\) array, got shape \(3, 14\): \[\["),
    (lambda s: s["learner"].update(W=s["learner"]["W"][:2]),
     r"learner.W: expected a finite \(3, 15\) array, got shape \(2, 15\)"),
    (lambda s: s["learner"]["W"][1].__setitem__(4, float("nan")),
     r"learner.W: expected a finite \(3, 15\) array, got shape \(3, 15\) with non-finite entries"),
    (lambda s: s["learner"].update(W="big"),
     r"learner.W: expected a finite \(3, 15\) array, got not an array of numbers: 'big'"),
    (lambda s: s["learner"]["cov"][0].__setitem__(0, float("inf")), r"learner.cov: expected a finite \(15, 15\) array"),
    (lambda s: s["learner"]["cov"][0].__setitem__(0, -1.0),
     r"learner.cov: expected a symmetric positive-definite \(15, 15\)"),
    (lambda s: s["learner"].update(x0=[1.0, "x"]),
     r"learner.x0: expected a finite \(3,\) array, got not an array of numbers"),
    (lambda s: s["learner"]["history"][0].__setitem__(1, _drop_last_column(s["learner"]["history"][0][1])),
     r"learner.history\[0\].params: expected a finite \(2, 15\) array, got shape \(2, 14\)"),
    (lambda s: s["learner"]["history"][0][2].__setitem__(0, float("-inf")),
     r"learner.history\[0\].returns: expected a finite \(2,\)"),
    (lambda s: s["learner"].update(history=s["learner"]["history"] * 5),
     r"learner.history: expected a list of at most 4 batches"),
    # consistent within the checkpoint, not with the log: the kept batches are checked against its train rollouts
    (lambda s: [s["learner"]["history"][0].__setitem__(k, s["learner"]["history"][0][k][::-1]) for k in (0, 5)],
     r"learner.history\[0\].contexts: expected iteration 1's train rollouts in rollouts.jsonl"),
    (lambda s: [s["learner"]["history"][0].__setitem__(k, s["learner"]["history"][0][k][::-1]) for k in (1, 2)],
     r"learner.history\[0\].params: expected iteration 1's train rollouts"),
    (lambda s: s["learner"]["history"][0][2].__setitem__(0, s["learner"]["history"][0][2][0] + 1.0),
     r"learner.history\[0\].returns: expected iteration 1's train rollouts"),
    (lambda s: s["learner"]["history"].__setitem__(0, [s["learner"]["history"][0][0][::-1]] + s["learner"]["history"][0][1:5]),
     r"learner.history\[0\].features: expected the features of iteration 1's train contexts"),
    (lambda s: s["learner"]["history"].clear(), r"learner.history: expected 1 kept batches \(the last of 1 updates\), got 0"),
])
def test_an_edited_learner_state_is_refused_naming_the_field_and_changes_no_file(trained, tmp_path, client, change,
                                                                                  message):
    """A hand-edited ``W`` (a dropped column, a NaN), covariance or kept batch in checkpoint.json is
    refused when the run resumes, not at the next matmul: one line naming the file, the field, the
    value and the expected shape; every file of the run directory is left as it was."""
    run = copy(trained, tmp_path)
    edit_checkpoint(run, change)
    before = {path.name: path.read_bytes() for path in run.iterdir()}
    with pytest.raises(ValueError, match=message) as err:
        Trainer(CONFIG, client, run)
    assert f"checkpoint {run / 'checkpoint.json'}: " in str(err.value) and "\n" not in str(err.value)
    assert {path.name: path.read_bytes() for path in run.iterdir()} == before


def test_an_unreadable_checkpoint_is_an_error(trained, tmp_path, client):
    run = copy(trained, tmp_path)
    (run / "checkpoint.json").write_text('{"config": ')
    with pytest.raises(ValueError, match="checkpoint.json: unreadable"):
        Trainer(CONFIG, client, run)


@pytest.mark.parametrize("damage, message", [
    (lambda log: log.unlink(), "rollouts.jsonl is missing"),
    (lambda log: log.write_text("".join(log.read_text().splitlines(keepends=True)[:2])), "holds 2 complete rollouts"),
    (lambda log: log.write_text(log.read_text()[:-10]), "holds 3 complete rollouts"),
    (lambda log: log.write_text(log.read_text().replace('"success": true', '"success": false', 1)
                                if '"success": true' in log.read_text() else log.read_text().replace(
                                    '"success": false', '"success": true', 1)), "differ from those the checkpoint"),
])
def test_a_damaged_log_is_an_error_not_a_silent_resume(trained, tmp_path, client, damage, message):
    run = copy(trained, tmp_path)
    damage(run / "rollouts.jsonl")
    with pytest.raises(ValueError, match="rollouts.jsonl") as err:
        Trainer(CONFIG, client, run)
    assert message in str(err.value)


def test_an_atomic_write_interrupted_leaves_the_old_file(tmp_path):
    target = tmp_path / "checkpoint.json"
    target.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["checkpoint.json"]


def test_a_run_directory_holds_one_experiment(tmp_path, client):
    small = dict(iterations=1, rollouts=2, eval_contexts=1)
    protocol = {k: v for k, v in asdict(TrainConfig("insertion2d", "ereps", 0, **small)).items()
                if k not in ("task", "algo", "seed")}
    manifest = {"task": "insertion2d", "algo": "ereps", "seeds": [0], "protocol": protocol}
    claim_run_dir(tmp_path, manifest)
    claim_run_dir(tmp_path, manifest)  # the same experiment again: resumes
    with pytest.raises(ValueError, match=r"holds another experiment \(seeds \[0\] there, \[1\] asked\); refused, nothing was run"):
        run_experiment("insertion2d", "ereps", [1], tmp_path, client=client, quiet=True, **small)
    assert not (tmp_path / "seed_1").exists()
    with pytest.raises(ValueError, match=r"holds another experiment \(rollouts 2 there, 3 asked\)"):
        run_experiment("insertion2d", "ereps", [0], tmp_path, client=client, quiet=True, **{**small, "rollouts": 3})
    with pytest.raises(ValueError, match=r"holds another experiment \(family 'full' there, 'reduced' asked\)"):
        run_experiment("insertion2d", "ereps", [0], tmp_path, client=client, quiet=True, **small, family="reduced")


@pytest.mark.parametrize("text, message", [("0,0", "each seed once, got [0]"), ("0-3,2", "each seed once, got [2]"),
                                           ("-1", "non-negative"), ("3-1", "low <= high"), ("0-99999", "at most 1000"),
                                           ("", "non-negative"), ("1e3", "non-negative"),
                                           ("\u0663", "ASCII digits"), ("\uff13", "ASCII digits"),
                                           ("0-\u0663", "ASCII digits"), ("1,\uff12-5", "ASCII digits"),
                                           ("\u00b2", "ASCII digits"), ("1_000", "ASCII digits"), ("+3", "ASCII digits")])
def test_seeds_are_distinct_non_negative_integers(text, message):
    """Only ASCII digits: Arabic-Indic '٣', fullwidth '３' and superscript '²' are digits to
    ``str.isdigit`` (and the first two to ``int``), not seeds."""
    with pytest.raises(ValueError, match="seeds") as err:
        parse_seeds(text)
    assert message in str(err.value)


def test_seeds_are_ascii_ranges_and_comma_lists():
    assert parse_seeds("0-3,7") == [0, 1, 2, 3, 7] and parse_seeds(" 5 , 9-10") == [5, 9, 10]
    assert parse_seeds(str(2**63 - 1)) == [2**63 - 1]


@pytest.mark.parametrize("overrides, message", [
    (dict(k0_ref=1e308), "k0_ref: 1e+308 N/m makes an initial controller the safety layer refuses"),
    (dict(k0_ref=float("nan")), "k0_ref: expected a positive stiffness"),
    (dict(prior_strength=float("nan")), "prior_strength: expected a non-negative finite number"),
    (dict(epsilon=float("inf")), "epsilon: expected a positive finite number"),
    (dict(rollouts=0), "rollouts: expected an integer of at least 1"),
    (dict(reuse=-1), "reuse: expected an integer of at least 0"),
    (dict(kl_grid=10_001), "kl_grid: expected an integer from 0 to 10000, got 10001"),
    (dict(kl_grid=10**12), "kl_grid: expected an integer from 0 to 10000"),
    (dict(min_std=0.8), "min_std: expected min_std <= init_std (0.7"),
    (dict(init_std=0.01, min_std=0.02), "min_std: expected min_std <= init_std (0.01"),
    (dict(algo="ereps", context_ridge=0.5), "context_ridge: EREPS has no context features to ridge; expected 0 or "
                                            "none given, got 0.5"),
    (dict(context_fit="joint", context_epsilon=0.5), "context_epsilon: bounds the context weights' own step of context_fit 'residual' "
                                "only; expected none with context_fit 'joint', got 0.5"),
    (dict(context_alpha=1.5), "context_alpha: expected 1 (no test) or a test level in (0, 1) for CREPS's context_fit "
                              "'residual', got 1.5 (creps, context_fit 'residual')"),
    (dict(context_alpha=0.0), "context_alpha: expected 1 (no test) or a test level in (0, 1)"),
    (dict(context_alpha=float("nan")), "context_alpha: expected 1 (no test) or a test level in (0, 1)"),
    (dict(context_alpha=True), "context_alpha: expected 1 (no test) or a test level in (0, 1)"),
    (dict(context_alpha="0.01"), "context_alpha: expected 1 (no test) or a test level in (0, 1)"),
    (dict(context_alpha=0.001), "context_alpha: expected a test level of at least 0.005 (the least p-value of the "
                                "test's 199 permutations: a lower level never opens the context step) or 1 (no test), "
                                "got 0.001"),
    (dict(context_alpha=0.01, context_fit="joint"), "got 0.01 (creps, context_fit 'joint')"),
    (dict(context_alpha=0.01, algo="ereps"), "got 0.01 (ereps, context_fit 'joint')"),
    (dict(context_open_success=0.0), "context_open_success: expected a batch success fraction in (0, 1] with "
                                     "CREPS's context test (context_alpha below 1: without it the context step is "
                                     "open from the start) or none, got 0.0 (creps, context_alpha 0.01)"),
    (dict(context_open_success=1.5), "context_open_success: expected a batch success fraction in (0, 1]"),
    (dict(context_open_success=float("nan")), "context_open_success: expected a batch success fraction in (0, 1]"),
    (dict(context_open_success=True), "context_open_success: expected a batch success fraction in (0, 1]"),
    (dict(context_open_success="1"), "context_open_success: expected a batch success fraction in (0, 1]"),
    (dict(context_open_success=1.0, context_alpha=1.0), "got 1.0 (creps, context_alpha 1.0)"),
    (dict(context_open_success=1.0, algo="ereps"), "got 1.0 (ereps, context_alpha 1.0)"),
    (dict(context_sampling="sobol"), "context_sampling: expected one of ['uniform', 'stratified', 'ends'], got 'sobol'"),
    (dict(context_sampling=np.array(["ends"])), "context_sampling: expected one of ['uniform', 'stratified', 'ends'], "
                                                 "got array(['ends']"),
    (dict(context_test="returns"), "context_test: expected one of ['episodic', 'halves'], got 'returns'"),
    (dict(context_test=["halves"]), "context_test: expected one of ['episodic', 'halves'], got ['halves']"),
    (dict(context_test="halves", context_alpha=1.0), "context_test: the statistic of CREPS's context test; expected "
                                                     "'episodic' without the test (context_alpha 1), got 'halves' "
                                                     "(creps, context_alpha 1)"),
    (dict(context_test="halves", algo="ereps"), "got 'halves' (ereps, context_alpha 1)"),
    (dict(context_open_std=0.0), "context_open_std: expected a positive standard deviation with CREPS's context "
                                 "test (context_alpha below 1) or none, got 0.0 (creps, context_alpha 0.01)"),
    (dict(context_open_std=float("inf")), "context_open_std: expected a positive standard deviation"),
    (dict(context_open_std="0.3"), "context_open_std: expected a positive standard deviation"),
    (dict(context_open_std=0.3, algo="ereps"), "got 0.3 (ereps, context_alpha 1.0)"),
    (dict(context_open_std=1e200), "context_open_std: expected a standard deviation whose square (the floor of "
                                   "every eigenvalue) is a positive finite variance, got 1e+200"),
    (dict(context_open_std=1e-200), "context_open_std: expected a standard deviation whose square"),
    (dict(context_open_std=0.3, context_open_success=0.5), "context_open_std: widens at the update whose test "
                                                            "opens the context step, which a batch's success "
                                                            "(context_open_success) opening it first skips"),
    (dict(dual_context=False), "dual_context: CREPS's context_fit 'residual' fits the context weights by the "
                               "contextual dual; expected true with it (or context_fit 'joint'), got False"),
    (dict(shared_weights="baseline"), "shared_weights: expected one of ['episodic', 'contextual'], got 'baseline'"),
    (dict(shared_weights="contextual", algo="ereps"), "shared_weights: weighs the context-free part of CREPS's "
                                                      "context_fit 'residual' only; expected 'episodic' (ereps, "
                                                      "context_fit 'joint'), got 'contextual'"),
])
def test_training_options_are_checked_before_any_rollout(overrides, message):
    with pytest.raises(ValueError) as err:
        TrainConfig(**{"task": "insertion2d", "algo": "creps", "seed": 0, **overrides})
    assert message in str(err.value)


@pytest.mark.parametrize("overrides", [dict(context_open_success=1), dict(context_open_success=1.0),
                                       dict(context_open_success=1e-9), dict(context_open_success=0.5, rollouts=1),
                                       dict(context_open_success=0.5, context_min=0.9, context_max=0.9),
                                       dict(context_sampling="stratified", rollouts=1),
                                       dict(context_sampling="ends", algo="ereps", context_min=1.5, context_max=1.5)])
def test_the_edges_of_the_batch_fields_are_accepted(overrides):
    """The edges the refusals above leave in: a batch that seats every rollout (1) or any (a tiny
    fraction), one rollout per batch, a range of one friction."""
    config = TrainConfig(**{"task": "insertion2d", "algo": "creps", "seed": 0, **overrides})
    assert all(getattr(config, k) == v for k, v in overrides.items())


def test_the_context_fit_defaults_per_algorithm():
    """No ``context_fit`` given: CREPS's residual fit with its context step bounded by 0.01, EREPS's
    joint one (it has no context weights); ``--context-fit residual`` alone takes the same bound."""
    creps = TrainConfig("insertion2d", "creps", 0)
    assert (creps.context_fit, creps.context_epsilon) == ("residual", 0.01)
    assert TrainConfig("insertion2d", "creps", 0, context_fit="residual").context_epsilon == 0.01
    assert TrainConfig("insertion2d", "creps", 0, context_fit="joint").context_epsilon is None
    ereps = TrainConfig("insertion2d", "ereps", 0)
    assert (ereps.context_fit, ereps.context_epsilon) == ("joint", None)


def test_the_context_test_is_creps_default_and_runs_stored_before_it_ran_without_it():
    """No ``context_alpha`` given: CREPS's residual fit tests at 0.01; the joint fit and EREPS have no
    test (1). A config stored before the field existed is read as what it ran: no test (1), so a
    resume of such a run keeps its update; the learner built from 1 has its context step open."""
    assert TrainConfig("insertion2d", "creps", 0).context_alpha == 0.01
    assert TrainConfig("insertion2d", "creps", 0, context_fit="joint").context_alpha == 1.0
    assert TrainConfig("insertion2d", "ereps", 0).context_alpha == 1.0
    earlier = {k: v for k, v in asdict(TrainConfig("insertion2d", "creps", 0)).items() if k != "context_alpha"}
    config = TrainConfig(**with_earlier_fields(earlier))
    assert config.context_alpha == 1.0
    assert make_learner(config).context_open
    assert not make_learner(TrainConfig("insertion2d", "creps", 0)).context_open


def test_the_shared_weights_reach_the_learner_and_runs_stored_before_them_ran_episodic():
    """``shared_weights`` is the learner's, not only the config's (``civic train --shared-weights
    contextual`` must not run the default); a config stored before the field is read as episodic."""
    assert make_learner(TrainConfig("insertion2d", "creps", 0, shared_weights="contextual")).shared_weights == "contextual"
    assert make_learner(TrainConfig("insertion2d", "creps", 0)).shared_weights == "episodic"
    earlier = {k: v for k, v in asdict(TrainConfig("insertion2d", "creps", 0)).items() if k != "shared_weights"}
    assert TrainConfig(**with_earlier_fields(earlier)).shared_weights == "episodic"

def test_the_context_ridge_defaults_per_algorithm_and_stored_ereps_configs_still_load():
    """No ``context_ridge`` given: CREPS's 0.1, EREPS's 0 (recorded as such); EREPS configs stored by
    earlier runs (0.0, or no field at all) load; the edge values of ``kl_grid`` and ``min_std`` pass."""
    assert TrainConfig("insertion2d", "creps", 0).context_ridge == 0.1
    ereps = TrainConfig("insertion2d", "ereps", 0)
    assert ereps.context_ridge == 0.0 and asdict(ereps)["context_ridge"] == 0.0
    stored = {k: v for k, v in asdict(ereps).items() if k != "context_ridge"}
    assert TrainConfig(**with_earlier_fields(stored)) == ereps == TrainConfig(**asdict(ereps))
    assert TrainConfig("insertion2d", "creps", 0, kl_grid=10_000, min_std=0.7).kl_grid == 10_000


def test_pool_workers_end_when_the_main_process_is_killed(tmp_path):
    script = textwrap.dedent("""
        import sys
        from learner.clients import InProcessClient
        client = InProcessClient(workers=2)
        import time
        list(client._pool.map(time.sleep, [1.0, 1.0]))  # both workers are up
        print(" ".join(str(pid) for pid in client._pool._processes), flush=True)
        sys.stdin.read()
    """)
    main = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        workers = [int(pid) for pid in main.stdout.readline().split()]
        assert len(workers) == 2
        os.kill(main.pid, signal.SIGKILL)
        main.wait()
        deadline = time.monotonic() + 30  # a condition wait, not a timing assertion
        alive = workers
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [pid for pid in workers if _alive(pid)]
        assert not alive, f"orphaned workers {alive}"
    finally:
        if main.poll() is None:
            main.kill()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_killed_civic_train_continued_counts_every_rollout_and_says_it_resumed(tmp_path):
    """``civic train`` killed (SIGKILL) after its first checkpoint, then run again into the same
    ``--out``: the continuation says "resuming seed S from iteration I" (terminal and train.log) and
    the summary's ``rollouts_run`` counts every rollout of ``rollouts.jsonl``, the first process's too."""
    out = tmp_path / "run"
    command = [sys.executable, "-m", "civic", "train", "--task", "insertion2d", "--algo", "creps", "--seeds", "0",
               "--iterations", "2", "--rollouts", "3", "--eval-contexts", "2", "--workers", "1", "--out", str(out),
               "--json"]
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    victim = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = out / "seed_0" / "checkpoint.json"
    try:
        deadline = time.monotonic() + 300  # a condition wait, not a timing assertion
        while not checkpoint.exists() and victim.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        victim.send_signal(signal.SIGKILL)
    finally:
        victim.wait(timeout=60)
    assert victim.returncode == -signal.SIGKILL
    iteration = json.loads(checkpoint.read_text())["iteration"]
    assert 1 <= iteration <= 2
    again = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    said = f"resuming seed 0 from iteration {iteration}"
    assert said in again.stderr and said in (out / "train.log").read_text()
    logged = (out / "seed_0" / "rollouts.jsonl").read_text().splitlines()
    assert len(logged) == 2 + 2 * (3 + 2)
    assert json.loads((out / "summary.json").read_text())["rollouts_run"] == len(logged)


def test_a_policy_export_and_a_first_journal_record_cut_short_leave_no_half_file(tmp_path):
    """A write cut short (here by the file-size limit, as a full disk or a kill would cut it):
    ``policy.json`` keeps the old policy, and a new session's journal does not exist, rather than
    holding half a record (which a new session would refuse and a resume could not read)."""
    script = textwrap.dedent("""
        import json, os, resource, signal, sys
        from learner.journal import Journal
        from learner.policy import export_trainer
        from learner.trainer import TrainConfig, Trainer, with_earlier_fields
        out = sys.argv[1]
        trainer = Trainer(TrainConfig("insertion2d", "creps", 0), None, os.path.join(out, "seed_0"))
        export_trainer(trainer, os.path.join(out, "policy.json"), {"run": "first"})
        os.makedirs(os.path.join(out, "session"))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (256, 256))  # every file of this process stops at 256 bytes
        failed = []
        for write in (lambda: export_trainer(trainer, os.path.join(out, "policy.json"), {"run": "second"}),
                      lambda: Journal(os.path.join(out, "session", "journal.jsonl")).write("start", pad="x" * 1000)):
            try:
                write()
            except OSError as err:
                failed.append(err.errno)
        print(json.dumps(failed))
    """)
    run = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert run.returncode == 0, run.stderr[-2000:]
    assert len(json.loads(run.stdout)) == 2  # both writes were cut short
    from learner.policy import load_policy

    assert load_policy(tmp_path / "policy.json").source["run"] == "first"  # the old file, whole
    assert sorted(os.listdir(tmp_path)) == ["policy.json", "seed_0", "session"]  # no temporary left behind
    assert os.listdir(tmp_path / "session") == []  # no journal: a new session can start here


def test_a_checkpoint_from_before_a_field_resumes_only_if_the_field_keeps_its_earlier_value(trained, tmp_path, client):
    """A stored config without a field added later is read with the value that reproduces the
    run (``EARLIER_FIELDS``): without ``context_ridge`` (earlier 0.0) it resumes as a run without
    the ridge and is refused as one with the default 0.1; without ``kl_grid`` (earlier 0: the
    bound over the samples; the default is 25) it is refused."""
    from dataclasses import replace

    run = copy(trained, tmp_path)
    edit_checkpoint(run, lambda state: state["config"].update(context_ridge=0.0))
    edit_checkpoint(run, lambda state: state["config"].pop("context_ridge"))
    assert Trainer(replace(CONFIG, context_ridge=0.0), client, run).iteration == 2
    with pytest.raises(ValueError, match="context_ridge"):
        Trainer(CONFIG, client, run)
    edit_checkpoint(run, lambda state: state["config"].pop("kl_grid"))
    with pytest.raises(ValueError, match="kl_grid"):
        Trainer(replace(CONFIG, context_ridge=0.0), client, run)


def test_a_checkpoint_from_before_the_batch_fields_resumes_as_the_default_run(trained, tmp_path, client):
    """A stored config without ``context_open_success``, ``context_sampling`` or ``context_test`` (a run
    made before them, its kept batches without their contexts) is read as what it ran (``EARLIER_FIELDS``:
    no opening by success, uniform batches, the episodic test): it resumes under today's default config
    and ends as the run never cut, and a config that sets any of them is refused."""
    from dataclasses import replace

    import numpy as np

    run = copy(trained, tmp_path)
    fields = ("context_open_success", "context_sampling", "context_test", "context_open_std")

    def earlier(state):
        [state["config"].pop(k) for k in fields]
        state["learner"]["history"] = [batch[:5] for batch in state["learner"]["history"]]

    edit_checkpoint(run, earlier)
    resumed = Trainer(CONFIG, client, run)
    assert resumed.iteration == 2
    resumed.run()
    full = Trainer(CONFIG, client, tmp_path / "full")
    full.run()
    assert resumed.history == full.history and resumed.log_path.read_text() == full.log_path.read_text()
    np.testing.assert_array_equal(resumed.learner.W, full.learner.W)
    run = copy(trained, tmp_path / "again")
    edit_checkpoint(run, earlier)
    for change in (dict(context_open_success=0.5), dict(context_sampling="stratified"), dict(context_test="halves"),
                   dict(context_open_std=0.3)):
        with pytest.raises(ValueError, match="use another --out"):
            Trainer(replace(CONFIG, **change), client, run)


def test_a_log_without_a_checkpoint_is_kept_aside_not_wiped(trained, tmp_path, client):
    """Rollouts logged before any checkpoint (or whose checkpoint was deleted) are moved beside
    the log, the seed starts over: nothing on disk is lost."""
    run = copy(trained, tmp_path)
    logged = (run / "rollouts.jsonl").read_text()
    (run / "checkpoint.json").unlink()
    assert Trainer(CONFIG, client, run).iteration == 0
    kept = list(run.glob("rollouts.jsonl.*.without-checkpoint"))
    assert len(kept) == 1 and kept[0].read_text() == logged
    assert (run / "rollouts.jsonl").read_text() == ""


def test_the_halves_test_reaches_the_learner_and_runs_stored_before_it_read_as_the_episodic_test():
    """``context_test`` "halves" builds a learner that tests by it; a config stored before the field
    existed is read as the episodic test it ran."""
    assert make_learner(TrainConfig("insertion2d", "creps", 0, context_test="halves")).context_test == "halves"
    earlier = {k: v for k, v in asdict(TrainConfig("insertion2d", "creps", 0)).items() if k != "context_test"}
    assert TrainConfig(**with_earlier_fields(earlier)).context_test == "episodic"
