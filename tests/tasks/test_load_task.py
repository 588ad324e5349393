"""Tasks are files: the shipped ones load, a bad file is refused naming the file and the field,
and a copied variant runs end to end (``civic tasks``, ``civic rollout --task FILE``)."""

from __future__ import annotations

import json
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest

import sim_backend
from tasks import TASKS_DIR, load_task, shipped_names, shipped_tasks

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_tasks_load_with_their_robot_and_context():
    specs = {spec.name: spec for spec in shipped_tasks()}
    assert sorted(specs) == shipped_names() == ["fragile2d", "insertion2d", "insertion_panda"]
    assert specs["insertion2d"].robot == "insertion2d" and specs["insertion_panda"].robot == "panda"
    assert specs["fragile2d"].robot == "insertion2d"
    for spec in specs.values():
        assert spec.context.range == (0.3, 1.5) and spec.context.name == "friction"
        assert spec.path == TASKS_DIR / f"{spec.name}.toml"
        assert pickle.loads(pickle.dumps(spec)) == spec  # it reaches pool workers
    assert specs["insertion2d"].max_steps == specs["insertion_panda"].max_steps == 3000
    assert specs["insertion2d"].damage_speed is specs["insertion_panda"].damage_speed is None  # not fragile
    assert (specs["fragile2d"].max_steps, specs["fragile2d"].damage_speed) == (400, 0.025)
    assert specs["insertion2d"].reward.miss == specs["insertion_panda"].reward.miss == 0.0  # no charge for a miss
    assert specs["fragile2d"].reward.miss == 25.0
    assert load_task(specs["insertion2d"]) is specs["insertion2d"]
    assert load_task(TASKS_DIR / "insertion2d.toml") == specs["insertion2d"]


def _variant(tmp_path: Path, edit, name: str = "insertion2d") -> Path:
    text = (TASKS_DIR / f"{name}.toml").read_text()
    path = tmp_path / "variant.toml"
    path.write_text(edit(text))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("beta = 0.05", "beta = \"0.05\""), r"variant.toml: reward.beta: expected a finite number"),
    (lambda t: t.replace("alpha = 1.0", "alpha = nan"), r"variant.toml: reward.alpha: expected a positive finite number"),
    (lambda t: t.replace("max_steps = 3000", "max_steps = 0"), r"variant.toml: episode.max_steps: expected an integer"),
    (lambda t: t.replace("max_steps = 3000", "max_steps = 3000.0"), r"variant.toml: episode.max_steps"),
    (lambda t: t.replace("range = [0.3, 1.5]", "range = [1.5, 0.3]"), r"variant.toml: context.range: expected low < high"),
    (lambda t: t.replace("range = [0.3, 1.5]", "range = [0.3]"), r"variant.toml: context.range: expected \[low, high\]"),
    (lambda t: t.replace("range = [0.3, 1.5]", "range = [0.4, 1.5]"), r"variant.toml: baseline.contexts: expected increasing"),
    (lambda t: t.replace("[reward]", "[rewards]"), r"variant.toml: unknown fields \['rewards'\]"),
    (lambda t: t.replace("eps = 0.02", "eps = 0.02\ngamma = 1"), r"variant.toml: reward: unknown fields \['gamma'\]"),
    (lambda t: t.replace('kind = "insertion2d"', 'kind = "insertion3d"'), r"variant.toml: scene.kind: expected one of"),
    (lambda t: t.replace("stiffnesses = [3231.0,", "stiffnesses = ["), r"variant.toml: baseline.stiffnesses: expected 5 values"),
    (lambda t: t.replace('name = "insertion2d"\ndescription', 'name = "my slot"\ndescription'), r"variant.toml: name: expected a name"),
    (lambda t: t.replace('poses = "insertion2d"', 'poses = 3'), r"variant.toml: robot.poses: expected a name"),
    (lambda t: t.replace("approach_axes = [0, 1]", "approach_axes = [1, 1]"), r"variant.toml: search.approach_axes"),
    (lambda t: t.replace("d1 = 20.0", "d1 = -20.0"), r"variant.toml: search.d1: expected a positive"),
    (lambda t: t.replace("[episode]", "[episode"), r"variant.toml: not valid TOML"),
])
def test_a_bad_task_file_is_refused_naming_the_file_and_the_field(tmp_path, edit, message):
    with pytest.raises(ValueError, match=message):
        load_task(_variant(tmp_path, edit))


def test_the_scene_refuses_slot_fields_it_does_not_know_naming_the_file(tmp_path):
    typo = _variant(tmp_path, lambda t: t.replace("chamfer = 0.02", "chamfr = 0.02"))
    with pytest.raises(ValueError, match=re.escape(f"{typo}: scene.slot: unknown fields ['chamfr']")):
        sim_backend.make(typo)
    missing = _variant(tmp_path, lambda t: t.replace("chamfer = 0.02\n", ""))
    with pytest.raises(ValueError, match=r"scene.slot: missing fields \['chamfer'\]"):
        sim_backend.make(missing)


def test_missing_and_unknown_tasks_are_named():
    with pytest.raises(FileNotFoundError, match="task: no file nowhere/task.toml"):
        load_task("nowhere/task.toml")
    with pytest.raises(ValueError, match=r"task: expected one of \['fragile2d', 'insertion2d', 'insertion_panda'\]"):
        load_task("insertion3d")


def test_an_edited_task_file_is_read_again(tmp_path):
    path = _variant(tmp_path, lambda t: t)
    assert load_task(path).reward.beta == 0.05
    path.write_text(path.read_text().replace("beta = 0.05", "beta = 0.5"))
    assert load_task(path).reward.beta == 0.5


def _civic(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "civic", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_a_copied_variant_runs_under_its_own_name(tmp_path):
    """The README's recipe: copy a task file, give it a name and a wider slot, run it by path."""
    variant = _variant(tmp_path, lambda t: t.replace('name = "insertion2d"', 'name = "insertion2d_wide"', 1)
                       .replace("clearance = 0.001", "clearance = 0.004"))
    listed = _civic("tasks", "--json", str(variant))
    assert listed.returncode == 0, listed.stderr
    assert json.loads(listed.stdout)["name"] == "insertion2d_wide"
    ran = {}
    for task in (str(variant), "insertion2d"):
        out = _civic("rollout", "--task", task, "--context", "1.5", "--fixed-stiffness", "3000", "--json")
        assert out.returncode == 0, out.stderr
        ran[task] = json.loads(out.stdout)
    assert ran[str(variant)]["task"] == "insertion2d_wide" and ran["insertion2d"]["task"] == "insertion2d"
    assert ran[str(variant)]["return"] != ran["insertion2d"]["return"]  # the wider slot is another scene
    refused = _civic("rollout", "--task", str(variant), "--context", "1.6")
    assert refused.returncode == 2 and "argument --context: context: expected a friction coefficient in [0.3, 1.5]" in refused.stderr


def test_civic_tasks_lists_the_shipped_tasks():
    out = _civic("tasks", "--json")
    assert out.returncode == 0, out.stderr
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert [(r["name"], r["robot"], r["range"]) for r in rows] == [("fragile2d", "insertion2d", [0.3, 1.5]),
                                                                   ("insertion2d", "insertion2d", [0.3, 1.5]),
                                                                   ("insertion_panda", "panda", [0.3, 1.5])]
    bad = _civic("tasks", "no_such_task")
    assert bad.returncode == 2 and "task: expected one of ['fragile2d', 'insertion2d', 'insertion_panda']" in bad.stderr


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('poses = "insertion2d"', 'poses = "nosuch"'), r"tasks: no table \[tasks.nosuch\]"),
    (lambda t: t.replace("depth = 0.05", "depthh = 0.05"), r"scene.slot: unknown fields \['depthh'\]"),
    (lambda t: t.replace('kind = "insertion2d"', 'kind = "insertion_panda"'), r"model.kind: the Panda scene needs"),
])
def test_civic_tasks_checks_a_given_files_scene_on_its_robot(tmp_path, edit, message):
    out = _civic("tasks", str(_variant(tmp_path, edit)))
    assert out.returncode == 2 and re.search(message, out.stderr), out.stderr


def test_an_integer_beyond_any_float_is_named_as_the_field_it_is(tmp_path):
    with pytest.raises(ValueError, match=r"variant.toml: reward.beta: expected a finite number"):
        load_task(_variant(tmp_path, lambda t: t.replace("beta = 0.05", "beta = " + "9" * 400)))
