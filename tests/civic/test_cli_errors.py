"""Bad invocations of every command end in one line, ``civic: error: ...``, naming the option
and the value, before any work starts; no traceback, a closed pipe included; render works
whatever MUJOCO_GL holds (issue 8)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from civic.cli import main

T2 = ["--task", "insertion2d"]
OUT = object()  # stands for an --out in the test's empty tmp_path
TRAIN = ["train", *T2, "--algo", "creps"]

BAD = [  # (argv, what the one-line error must contain)
    (["rollout", *T2, "--context", "nan"], "--context"), (["rollout", *T2, "--context", "٠.٥"], "--context"),
    ([*TRAIN, "--context-range", "0.3,١.٠", "--out", OUT], "--context-range"),
    ([*TRAIN, "--context-range", "0.9", "--out", OUT], "--context-range"),
    ([*TRAIN, "--context-range", "1.2,0.9", "--out", OUT], "--context-range"),
    ([*TRAIN, "--context-range", "0.2,0.9", "--out", OUT], "--context-range"), (["rollout", *T2, "--context", "9"], "--context"),
    (["rollout", *T2, "--context", "x"], "--context"), (["rollout", *T2, "--context", "inf"], "--context"),
    (["rollout", *T2, "--context", "0.5", "--fixed-stiffness", "inf"], "--fixed-stiffness"),
    (["rollout", *T2, "--context", "0.5", "--fixed-stiffness", "-5"], "--fixed-stiffness"),
    (["rollout", *T2, "--context", "0.5", "--fixed-stiffness", "nan"], "--fixed-stiffness"),
    (["rollout", *T2, "--context", "0.5", "--seed", "-1"], "--seed"),
    (["rollout", *T2, "--context", "0.5", "--seed", "1.5"], "--seed"),
    (["rollout", "--task", "insertion3d", "--context", "0.5"], "--task"),
    (["rollout", *T2], "--context"),
    (["preflight", "--duration", "inf"], "--duration"), (["preflight", "--duration", "1e-6"], "--duration"),
    (["preflight", "--duration", "-1"], "--duration"), (["preflight", "--duration", "nan"], "--duration"),
    (["preflight", "--task", "nope"], "--task"),
    (["render", *T2, "--out", "r.txt"], "--out"), (["render", *T2, "--out", "/tmp"], "--out"),
    (["render", *T2, "--out", "/etc/hostname/r.png"], "--out"), (["render", *T2], "--out"),
    ([*TRAIN, "--seeds", "0,0", "--out", OUT], "--seeds"), ([*TRAIN, "--seeds", "0-3,2", "--out", OUT], "--seeds"),
    ([*TRAIN, "--seeds", "x", "--out", OUT], "--seeds"), ([*TRAIN, "--seeds", "-1", "--out", OUT], "--seeds"),
    ([*TRAIN, "--seeds", "5-1", "--out", OUT], "--seeds"), ([*TRAIN, "--seeds", "0-100000", "--out", OUT], "--seeds"),
    ([*TRAIN, "--workers", "0", "--out", OUT], "--workers"), ([*TRAIN, "--workers", "-2", "--out", OUT], "--workers"),
    ([*TRAIN, "--iterations", "0", "--out", OUT], "--iterations"), ([*TRAIN, "--rollouts", "0", "--out", OUT], "--rollouts"),
    ([*TRAIN, "--eval-contexts", "0", "--out", OUT], "--eval-contexts"), ([*TRAIN, "--reuse", "-1", "--out", OUT], "--reuse"),
    ([*TRAIN, "--epsilon", "0", "--out", OUT], "--epsilon"), ([*TRAIN, "--epsilon", "inf", "--out", OUT], "--epsilon"),
    ([*TRAIN, "--prior-strength", "nan", "--out", OUT], "--prior-strength"),
    ([*TRAIN, "--prior-strength", "-1", "--out", OUT], "--prior-strength"),
    ([*TRAIN, "--init-k0", "0", "--out", OUT], "--init-k0"), ([*TRAIN, "--init-k0", "nan", "--out", OUT], "--init-k0"),
    ([*TRAIN, "--init-k0", "1e308", "--out", OUT], "--init-k0"),
    (["train", *T2, "--algo", "ereps", "--context-ridge", "0.5", "--out", OUT], "argument --context-ridge: context_ridge: "
                                                                              "EREPS has no context features to ridge"),
    ([*TRAIN, "--context-ridge", "-1", "--out", OUT], "--context-ridge"),
    ([*TRAIN, "--iterations", "\uff13", "--out", OUT], "--iterations"),
    ([*TRAIN, "--epsilon", "\u0660.\u0665", "--out", OUT], "--epsilon"),
    ([*TRAIN, "--seeds", "\uff13", "--out", OUT], "--seeds"), ([*TRAIN, "--seeds", "0-\u0663", "--out", OUT], "--seeds"),
    ([*TRAIN, "--out", "/etc/hostname"], "--out"), ([*TRAIN, "--out", "/etc/hostname/run"], "--out"),
    ([*TRAIN], "--out"), (["train", *T2, "--algo", "ppo", "--out", OUT], "--algo"),
    (["bench", "sim", "--repeats", "0"], "--repeats"), (["bench", "sim", "--steps", "10"], "--steps"),
    (["bench", "sim", "--task", "x"], "--task"), (["bench", "tick", "--ticks", "5"], "--ticks"),
    (["bench", "tick", "--components", "1,x"], "--components"), (["bench", "tick", "--components", "1,1"], "--components"),
    (["bench", "tick", "--components", "1000"], "--components"), (["bench", "tick", "--seed", "-3"], "--seed"),
    (["bench"], "bench"),
    (["landscape", *T2, "--k-min", "0"], "--k-min"), (["landscape", *T2, "--k-min", "inf"], "--k-min"),
    (["landscape", *T2, "--k-step", "1"], "--k-step"), (["landscape", *T2, "--k-count", "0"], "--k-count"),
    (["landscape", *T2, "--contexts", "0.3,7"], "--contexts"), (["landscape", *T2, "--contexts", ""], "--contexts"),
    (["landscape", *T2, "--k-min", "1e5", "--k-count", "2"], "--k-min, --k-step, --k-count"),
    (["landscape", *T2, "--k-min", "1e300", "--k-step", "1e10", "--k-count", "3"], "--k-min, --k-step, --k-count"),
    (["landscape", *T2, "--out", "/etc/hostname"], "--out"),
    # a damping ratio the safety layer refuses is named (the error named only the stiffness grid's flags)
    (["landscape", *T2, "--damping-ratio", "1e6", "--k-min", "1000", "--k-count", "2"], "--damping-ratio"),
    # --context-count beside --contexts was silently ignored
    (["landscape", *T2, "--contexts", "0.3,0.9", "--context-count", "7"], "--context-count"),
    (["demo", "--duration", "-1"], "--duration"), (["demo", "--duration", "inf"], "--duration"),
    (["demo", "--seed", "x"], "--seed"),
    (["reproduce", "--out", OUT, "--family", "nope"], "--family"),
    (["reproduce", "--out", OUT, "--tasks", "", "--report"], "--tasks"),
    (["reproduce", "--out", OUT, "--tasks", "insertion2d,insertion2d", "--report"], "--tasks"),
    (["reproduce", "--out", OUT, "--workers", "-3"], "--workers"), (["reproduce", "--out", OUT, "--seeds", "x"], "--seeds"),
    (["reproduce", "--out", OUT, "--context-ridge", "nan"], "--context-ridge"),
    (["reproduce", "--report", "--quick", "--family", "reduced", "--out", OUT], "report: no seed"),
    (["compare"], "runs"), (["compare", "/nonexistent", "--out", OUT], "no summary.json"),
    (["compare", "/tmp", "--out", "/etc/hostname"], "--out"),
    (["frobnicate"], "invalid choice"), ([], "required"),
    # issue 19: a zero or negative window wrote a one-sample goal; an infinite timeout overflowed
    *[(["teach", "--robot", "insertion2d", *T2, "--dry-run", "--window", w], "--window") for w in ("0", "-1", "nan", "1e-4")],
    *[(["teach", "--robot", "insertion2d", *T2, "--dry-run", "--timeout", t], "--timeout") for t in ("inf", "0", "-5", "1e300")],
]


@pytest.mark.parametrize("argv, names", BAD, ids=[" ".join("OUT" if x is OUT else x for x in a)[:60] for a, _ in BAD])
def test_a_bad_invocation_is_one_line_naming_the_option(tmp_path, monkeypatch, capsys, argv, names):
    """Run from an empty directory with ``--out`` inside it: a refused invocation creates nothing,
    neither its ``--out`` nor any file beside it."""
    monkeypatch.chdir(tmp_path)
    assert main([str(tmp_path / "out") if a is OUT else a for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("civic: error: ") and names in err, err
    assert "Traceback" not in err
    assert os.listdir(tmp_path) == []


def write_summary(path, **fields):
    path.mkdir(parents=True, exist_ok=True)
    summary = {"task": "insertion2d", "algo": "creps", "seeds": [0], "eval_return": [[-1.0]], "eval_success": [[1.0]]}
    summary.update(fields)
    (path / "summary.json").write_text(json.dumps(summary))


@pytest.mark.parametrize("fields, message", [
    ({"eval_return": None}, "eval_return: expected a list"),
    ({"algo": 3}, "algo: expected a str"),
    ({"eval_success": [[1.0], [1.0, 0.0]]}, "eval_success: expected one list of values per seed"),
])
def test_compare_refuses_a_summary_with_missing_or_wrong_keys(tmp_path, capsys, fields, message):
    write_summary(tmp_path / "a", **fields)
    assert main(["compare", str(tmp_path / "a"), "--out", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err
    assert message in err and "summary.json" in err


def test_compare_refuses_two_runs_of_one_algorithm(tmp_path, capsys):
    write_summary(tmp_path / "a")
    write_summary(tmp_path / "b")
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "plots")]) == 2
    assert "two runs of creps" in capsys.readouterr().err


def civic(*args: str, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "civic", *args], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": os.getcwd(), **(env or {})})


def test_a_closed_pipe_ends_quietly():
    run = subprocess.run(f"{sys.executable} -m civic demo --duration 0.05 --json | (exec 0<&-; true)", shell=True,
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert "Traceback" not in run.stderr and "BrokenPipe" not in run.stderr, run.stderr


@pytest.mark.parametrize("gl", [None, "nonsense"])
def test_render_works_whatever_mujoco_gl_holds(tmp_path, gl):
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    if gl is not None:
        env["MUJOCO_GL"] = gl
    out = tmp_path / "scene.png"
    run = subprocess.run([sys.executable, "-m", "civic", "render", "--task", "insertion2d", "--out", str(out)],
                         capture_output=True, text=True, env={**env, "PYTHONPATH": os.getcwd()})
    assert run.returncode == 0, run.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 1000


def test_the_family_choices_are_the_learners_variants():
    from civic.commands.update_args import FAMILIES
    from learner.parameterization import VARIANTS

    assert sorted(FAMILIES) == sorted(VARIANTS)
