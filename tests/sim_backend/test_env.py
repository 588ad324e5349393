"""Episode semantics (thesis 4.1) and the interfaces' errors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim_backend
from sim_backend.gym_env import InsertionGymEnv
from sim_backend.slot import CONTEXT_GEOMS


@pytest.fixture(scope="module")
def env2d():
    return sim_backend.make("insertion2d")


def test_make_rejects_unknown_tasks_and_options():
    with pytest.raises(ValueError, match=r"task: expected one of \['fragile2d', 'insertion2d', 'insertion_panda'\] or a task file's path, got 'insertion3d'"):
        sim_backend.make("insertion3d")
    with pytest.raises(ValueError, match="options: unknown"):
        sim_backend.make("insertion2d", stiffness=3)


@pytest.mark.parametrize("bad", [0.29, 1.51, float("nan"), "slippery"])
def test_contexts_outside_the_range_are_rejected(env2d, bad):
    with pytest.raises(ValueError, match=r"context: expected a friction coefficient in \[0.3, 1.5\]"):
        env2d.reset(bad)


def test_reset_sets_the_context_on_the_peg_wall_contacts(env2d):
    env2d.reset(1.2)
    for name in CONTEXT_GEOMS:
        assert env2d.model.geom(name).friction[0] == 1.2
    assert env2d.model.geom("peg").friction[0] < 0.3


def test_wrong_actions_are_named_and_lose_nothing(env2d):
    env2d.reset(0.5)
    q = env2d.q
    with pytest.raises(ValueError, match=r"tau: expected shape \(2,\), got \(3,\)"):
        env2d.step(np.zeros(3))
    with pytest.raises(ValueError, match="tau: expected finite values"):
        env2d.step(np.array([np.nan, 0.0]))
    np.testing.assert_array_equal(env2d.q, q)
    assert env2d.steps == 0


def test_reward_is_the_thesis_cost_and_truncation_happens_at_the_step_limit(env2d):
    spec = env2d.spec
    env2d.reset(0.9)
    dist = env2d.distance()
    assert dist > spec.reward.eps
    result = env2d.step(np.array([1.0, 2.0]))
    assert result.reward == pytest.approx(-spec.reward.alpha * dist)
    while not env2d.done:
        result = env2d.step(np.zeros(2))
    assert result.truncated and not result.terminated and env2d.steps == spec.max_steps
    info = env2d.info()
    assert not info.success and info.insertion_time_s is None
    with pytest.raises(RuntimeError, match="episode has ended"):
        env2d.step(np.zeros(2))


def test_a_stiff_controller_seats_the_peg_and_the_episode_terminates(env2d):
    env2d.reset(0.3)
    k = 3000.0
    while not env2d.done:
        result = env2d.step(-k * env2d.q - 2 * np.sqrt(k) * env2d.dq)
    info = env2d.info()
    assert result.terminated and info.success and 0 < info.insertion_time_s < 3.0
    assert info.depth > 0.04 and info.peak_contact_force > 0 and info.peak_torque > 0


@pytest.mark.parametrize("task", ["insertion2d", "insertion_panda"])
def test_gymnasium_wrapper_passes_the_env_checker(task):
    env = InsertionGymEnv(task)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert 0.3 <= info["context"] <= 1.5 and obs.shape == env.observation_space.shape
    with pytest.raises(ValueError, match="action: expected shape"):
        env.step(np.zeros(env.env.n_joints + 1))


def test_the_effort_penalty_charges_the_controllers_own_command(env2d):
    spec = env2d.spec
    env2d.reset(0.9)
    env2d.data.qpos[:2] = [0.0, 0.01]  # inside eps: the effort term is active
    mujoco.mj_forward(env2d.model, env2d.data)
    dist = env2d.distance()
    applied, commanded = np.array([3.0, 4.0]), np.array([30.0, 40.0])
    result = env2d.step(applied, commanded=commanded)
    assert result.reward == pytest.approx(-(spec.reward.alpha * dist + spec.reward.beta * 50.0))
    dist = env2d.distance()
    result = env2d.step(applied, commanded=np.array([np.nan, 0.0]))  # a broken command: charge what was applied
    assert result.reward == pytest.approx(-(spec.reward.alpha * dist + spec.reward.beta * 5.0))


@pytest.mark.parametrize("k, mu, ending", [(20000.0, 0.3, "damaged"), (600.0, 0.3, "timed out"), (2068.0, 0.3, "seated")])
def test_the_gymnasium_rewards_of_a_fragile_episode_sum_to_its_return(k, mu, ending):
    """Fragile2D's damaged part and missed cycle are charged in the step rewards an agent sees, not
    only in ``info["return"]`` (else breaking the part early would pay better than seating it)."""
    env = InsertionGymEnv("fragile2d")
    obs, _ = env.reset(options={"context": mu})
    rewards = []
    while True:
        obs, reward, terminated, truncated, info = env.step(-k * obs[:2] - 2.0 * np.sqrt(k) * obs[2:])
        rewards.append(reward)
        if terminated or truncated:
            break
    aborted = info["aborted"] or ""
    assert ending == ("seated" if info["success"] else "damaged" if aborted.startswith("damaged:") else "timed out")
    assert math.fsum(rewards) == pytest.approx(info["return"], rel=1e-12)
