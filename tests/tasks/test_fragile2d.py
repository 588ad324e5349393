"""Fragile2D (issue 18, item 3): a task where the part's friction decides which stiffness succeeds.
Its file loads, a bad ``damage_speed`` is refused naming the file and the field, and the mechanism
does what the file says: at mu 0.3 a stiff controller lands the part too fast and breaks it while
at mu 1.5 the same controller seats it; a soft one seats at mu 0.3 and misses the cycle time at
mu 1.5; a damaged episode ends there, is no success and is charged like a safety trip, the same in
the gateway's measurement, MuJoCo's own and the batch."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gateway.rollout import EpisodeRunner
from rt_controller.controllers import fixed_gain_params
from tasks import TASKS_DIR, load_task

FILE = TASKS_DIR / "fragile2d.toml"
STIFF, SOFT = 6311.0, 2068.0  # N/m, from docs/results/landscape_fragile2d.json


@pytest.fixture(scope="module")
def runner():
    return EpisodeRunner("fragile2d", cross_check=True)


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = FILE.read_text()
    assert old in text
    path = tmp_path / "variant.toml"
    path.write_text(text.replace(old, new))
    return path


def test_the_fragile_task_loads_with_its_limits():
    spec = load_task("fragile2d")
    assert spec.damage_speed == 0.025 and spec.max_steps == 400 and spec.robot == "insertion2d"
    assert load_task(FILE) is spec


DAMAGE = ("damage_speed = 0.025 ", "damage_speed", "episode.damage_speed: expected a positive finite speed in m/s "
          "(the fastest the part may reach its seat), got")
MISS = ("miss = 25.0 ", "miss", "reward.miss: expected a finite charge >= 0 in the reward's units (once, to an episode "
        "that does not end seated), got")


@pytest.mark.parametrize("field, value", [(DAMAGE, v) for v in ("-0.02", "0", "\"0.02\"", "inf", "true")]
                         + [(MISS, v) for v in ("-1.0", "\"25\"", "inf", "nan", "true")])
def test_a_bad_damage_speed_or_miss_charge_is_refused_naming_the_file_field_and_value(tmp_path, field, value):
    line, name, message = field
    path = _variant(tmp_path, line, f"{name} = {value} ")
    with pytest.raises(ValueError, match=re.escape(f"{path}: {message}")):
        load_task(path)


def test_a_miss_charge_of_zero_or_absent_is_none(tmp_path):
    assert load_task(_variant(tmp_path, "miss = 25.0 ", "miss = 0 ")).reward.miss == 0.0
    assert load_task(_variant(tmp_path, "miss = 25.0 ", "")).reward.miss == 0.0


def test_an_unknown_episode_field_is_refused(tmp_path):
    path = _variant(tmp_path, "damage_speed = 0.025 ", "damage_sped = 0.025 ")
    with pytest.raises(ValueError, match=r"variant.toml: episode: unknown fields \['damage_sped'\]"):
        load_task(path)


def _run(runner, k, mu):
    result = runner.run(fixed_gain_params(k, runner.spec.effective_mass, runner.dim), mu)
    return result.info, runner.backend.env.info()


def test_a_stiff_controller_breaks_a_slippery_part_and_seats_a_high_friction_one(runner):
    spec = runner.spec
    broken, mujoco = _run(runner, STIFF, 0.3)
    assert not broken["success"] and broken["aborted"].startswith("damaged: the part reached its seat at ")
    assert float(broken["aborted"].split(" at ")[1].split(" m/s")[0]) > spec.damage_speed
    assert broken["steps"] < spec.max_steps
    # charged like a safety trip: the start's distance for every remaining step, on top of what ran
    charge = spec.reward.alpha * runner.episode.start_distance * (spec.max_steps - broken["steps"])
    assert broken["return"] < -charge
    # MuJoCo's own measurement of the same episode agrees
    assert (mujoco.success, mujoco.aborted, mujoco.steps) == (False, broken["aborted"], broken["steps"])
    assert mujoco.return_ == pytest.approx(broken["return"], rel=1e-9)
    seated, mujoco = _run(runner, STIFF, 1.5)
    assert seated["success"] and seated["aborted"] is None and mujoco.success


def test_a_soft_controller_seats_a_slippery_part_and_misses_the_cycle_time_on_a_high_friction_one(runner):
    seated, _ = _run(runner, SOFT, 0.3)
    assert seated["success"] and seated["aborted"] is None
    late, mujoco = _run(runner, SOFT, 1.5)
    assert not late["success"] and late["aborted"] is None and late["steps"] == runner.spec.max_steps
    assert not mujoco.success and mujoco.aborted is None
    # breaking the part costs more than not seating it
    broken, _ = _run(runner, STIFF, 0.3)
    unseated = _run(runner, 300.0, 0.3)[0]
    assert not unseated["success"] and broken["return"] < unseated["return"]


def test_every_episode_that_does_not_end_seated_is_charged_the_miss_once(runner, tmp_path):
    """Timed out, damaged, safety-aborted and refused episodes return ``reward.miss`` less than under
    the same file without it (the gateway's measurement and MuJoCo's own); a seated one the same."""
    free = EpisodeRunner(_variant(tmp_path, "miss = 25.0 ", "miss = 0.0 "), cross_check=True)
    miss = runner.spec.reward.miss
    assert miss == 25.0
    cases = {"seated": (STIFF, 1.5), "timed out": (SOFT, 1.5), "damaged": (STIFF, 0.3)}
    for kind, (k, mu) in cases.items():
        charged, charged_mujoco = _run(runner, k, mu)
        uncharged, uncharged_mujoco = _run(free, k, mu)
        assert charged["success"] == (kind == "seated")
        assert kind != "damaged" or charged["aborted"].startswith("damaged:")
        assert kind != "timed out" or (charged["aborted"] is None and charged["steps"] == runner.spec.max_steps)
        expected = uncharged["return"] - (0.0 if kind == "seated" else miss)
        assert charged["return"] == expected, kind
        assert charged_mujoco.return_ == pytest.approx(uncharged_mujoco.return_ - (0.0 if kind == "seated" else miss),
                                                       rel=1e-12)
        assert charged_mujoco.return_ == pytest.approx(charged["return"], rel=1e-9)
    # an operator's stop after 50 ticks (an abort) and a refusal before the first tick
    theta = fixed_gain_params(SOFT, runner.spec.effective_mass, runner.dim)
    ticks = {"n": 0}

    def stop():
        ticks["n"] += 1
        return "stopped" if ticks["n"] > 50 else None

    stopped = runner.run(theta, 0.9, stop=stop).info
    ticks["n"] = 0
    free_stopped = free.run(theta, 0.9, stop=stop).info
    assert stopped["aborted"] == free_stopped["aborted"] == "stopped"
    assert stopped["return"] == free_stopped["return"] - miss
    refused, free_refused = runner.refuse(0.9, "rejected: x"), free.refuse(0.9, "rejected: x")
    assert refused.info["return"] == free_refused.info["return"] - miss
    assert refused.info["return"] == -(runner.spec.reward.alpha * runner.episode.start_distance * runner.spec.max_steps
                                       + miss)
