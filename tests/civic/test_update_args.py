"""``civic train`` and ``civic session`` take the same update flags, checked alike, and a flag not
given means ``TrainConfig``'s default (a session once pulled every fit toward the previous policy
with a prior strength of 3 while training had dropped it)."""

from __future__ import annotations

import dataclasses
import re

import pytest

from civic.cli import build_parser, main
from civic.commands.update_args import UPDATE_FIELDS, update_arguments
from learner.trainer import TrainConfig

COMMANDS = {"train": ["train", "--task", "insertion2d", "--algo", "creps", "--out", "unused"],
            "session": ["session", "--task", "insertion2d", "--catalogue", "unused.toml", "--out", "unused"]}
# CREPS's defaults (both commands' help describes them; a context_ridge not given is None, CREPS's 0.1)
DEFAULTS = dataclasses.asdict(TrainConfig(task="insertion2d", algo="creps", seed=0))


@pytest.mark.parametrize("command", COMMANDS)
def test_no_update_flag_means_the_trainers_defaults(command):
    args = build_parser().parse_args(COMMANDS[command])
    assert update_arguments(args) == {}
    config = TrainConfig(task="insertion2d", algo="creps", seed=0, **update_arguments(args))
    assert {name: getattr(config, name) for name in UPDATE_FIELDS} == {name: DEFAULTS[name] for name in UPDATE_FIELDS}


@pytest.mark.parametrize("command", COMMANDS)
def test_given_update_flags_reach_the_config(command):
    args = build_parser().parse_args([*COMMANDS[command], "--epsilon", "0.5", "--reuse", "0", "--prior-strength", "2",
                                      "--no-bound-step", "--family", "reduced", "--context-ridge", "0.3",
                                      "--context-fit", "residual", "--context-epsilon", "0.05", "--context-alpha", "0.05",
                                      "--context-test", "halves", "--shared-weights", "contextual"])
    assert update_arguments(args) == {"epsilon": 0.5, "reuse": 0, "prior_strength": 2.0, "bound_step": False,
                                      "family": "reduced", "context_ridge": 0.3, "context_fit": "residual",
                                      "context_epsilon": 0.05, "context_alpha": 0.05, "context_test": "halves",
                                      "shared_weights": "contextual"}


def test_the_help_states_the_trainers_defaults():
    helps = {action.dest: action.help for action in build_parser()._subparsers._group_actions[0].choices["session"]
             ._actions if action.dest in UPDATE_FIELDS}
    shown = {dest: re.search(r"default ([^:;)]+)", text).group(1) for dest, text in helps.items()}
    assert set(shown) == set(UPDATE_FIELDS)
    for name, text in shown.items():
        default = DEFAULTS[name]
        assert text == "none" if default is None else text == ("on" if default else "off") if isinstance(default, bool) else (
            float(text) == default if isinstance(default, (int, float)) else text == default), (name, text)


@pytest.mark.parametrize("flag, value", [("--reuse", "-1"), ("--epsilon", "0"), ("--epsilon", "nan"),
                                         ("--prior-strength", "-1"), ("--context-ridge", "inf"),
                                         ("--family", "diagonal"), ("--context-fit", "stacked"), ("--context-epsilon", "0"),
                                         ("--context-alpha", "0"), ("--context-alpha", "1.5"),
                                         ("--shared-weights", "baseline"), ("--context-test", "returns"),
                                         ("--iterations", "0"), ("--rollouts", "x"),
                                         ("--seed", "-1"), ("--init-k0", "0"), ("--stop-at-success", "1.5"),
                                         ("--sim-skip-probability", "2"), ("--sim-delay", "-1"),
                                         ("--sim-friction", "brass=nan"), ("--sim-friction", "brass")])
def test_a_bad_session_flag_is_one_line_naming_it(flag, value, capsys, tmp_path):
    out = tmp_path / "session"
    assert main(["session", "--task", "insertion2d", "--catalogue", "examples/parts_ranked.toml", "--operator", "sim",
                 flag, value, "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("civic: error:") and flag in error and value in error
    assert not out.exists()


@pytest.mark.parametrize("flags", [["--iterations", "10"], ["--family", "reduced"], ["--epsilon", "0.5"], ["--seed", "3"],
                                   ["--task", "insertion2d"]])
def test_a_resumed_session_refuses_flags_its_journal_sets(flags, capsys, tmp_path):
    """The journal holds the session's configuration: a flag that would change it is refused, not ignored."""
    assert main(["session", "--resume", str(tmp_path), "--operator", "sim", *flags]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"civic: error: argument {flags[0]}:") and "--resume" in error


def _session_from_initial_policy(algo: str, flag: str, value: str, tmp_path) -> int:
    """``civic session --init`` an initial ``algo`` policy (exported before any rollout) with ``flag value``."""
    from learner.policy import export_trainer
    from learner.trainer import TrainConfig, Trainer

    class NoRollouts:
        def run(self, requests):
            raise AssertionError("no rollout is needed to export the initial policy")

    trainer = Trainer(TrainConfig(task="insertion2d", algo=algo, seed=0), NoRollouts(), tmp_path / "run")
    export_trainer(trainer, tmp_path / "policy.json")
    return main(["session", "--task", "insertion2d", "--catalogue", "examples/parts_ranked.toml", "--operator", "sim",
                 "--init", str(tmp_path / "policy.json"), flag, value, "--out", str(tmp_path / "s")])


@pytest.mark.parametrize("flag, value", [("--family", "reduced"), ("--init-k0", "500")])
def test_a_session_from_a_policy_refuses_another_family(flag, value, capsys, tmp_path):
    """With --init the controller family is the policy's; another --family or --init-k0 was
    recorded while the policy's was trained."""
    assert _session_from_initial_policy("creps", flag, value, tmp_path) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"civic: error: argument {flag}:") and "'variant': 'full'" in error
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("flag, value", [("--shared-weights", "contextual"), ("--context-alpha", "0.05"),
                                         ("--context-ridge", "0.3"), ("--context-test", "halves")])
def test_a_session_from_an_ereps_policy_refuses_creps_only_flags(flag, value, capsys, tmp_path):
    """An EREPS --init policy's learner drops the CREPS-only options (``Policy.learner``): given
    explicitly, such a flag was recorded in the journal and summary while the update ignored it."""
    assert _session_from_initial_policy("ereps", flag, value, tmp_path) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"civic: error: argument {flag}:") and "EREPS" in error and value in error
    assert not (tmp_path / "s").exists()


def test_the_parsers_choices_are_the_learners():
    """The flags' choices are copied into the parser (built without importing the learner, which
    imports the simulator): the copies must be ``learner.reps``'s."""
    from civic.commands import update_args
    from learner import reps

    assert (update_args.SHRINKAGES, update_args.CONTEXT_FITS, update_args.SHARED_WEIGHTS, update_args.CONTEXT_TESTS) == (
        reps.SHRINKAGES, reps.CONTEXT_FITS, reps.SHARED_WEIGHTS, reps.CONTEXT_TESTS)
