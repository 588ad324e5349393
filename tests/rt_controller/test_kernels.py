"""The compiled kernels equal the numpy reference (1e-12 relative, in the max norm) on random
inputs, and a run through the loop compiles nothing."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rt_controller import imogic, kernels
from rt_controller.panda_model import PandaModel
from rt_controller.params import ParamSpace
from rt_controller.torque_law import CartesianGains, CartesianImogicLaw, Goal, JointImogicLaw

RTOL = 1e-12
KERNELS = [getattr(kernels, name) for name in dir(kernels) if hasattr(getattr(kernels, name), "signatures")]


def assert_close(actual, expected, rtol=RTOL):
    actual, expected = np.asarray(actual), np.asarray(expected)
    scale = max(float(np.abs(expected).max()), np.finfo(float).tiny)
    assert np.abs(actual - expected).max() <= rtol * scale, f"{actual} vs {expected}"


def random_theta(rng, dim, K):
    space = ParamSpace(dim, K, stiffness_ref=rng.uniform(10, 1000), damping_ref=rng.uniform(1, 50),
                       length_ref=10 ** rng.uniform(-4, 0), attractor_scale=rng.uniform(0.01, 0.5))
    return space.to_theta(rng.normal(scale=1.0, size=space.size))


@pytest.fixture(scope="module")
def model() -> PandaModel:
    return PandaModel()


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_imogic_kernels_equal_the_numpy_reference(dim):
    rng = np.random.default_rng(dim)
    for trial in range(200):
        theta = random_theta(rng, dim, trial % 5)
        x, xdot = rng.normal(scale=0.2, size=dim), rng.normal(size=dim)
        w = np.empty(theta.S.shape[0])
        f, S_bar, D_bar = np.empty(dim), np.empty((dim, dim)), np.empty((dim, dim))
        kernels.imogic_force(theta.S, theta.D, theta.Sx_attractor, theta.l, x, xdot, w, f)
        assert_close(f, imogic.force(theta, x, xdot))
        kernels.imogic_stiffness(theta.S, theta.Sx_attractor, theta.l, x, w, S_bar)
        assert_close(S_bar, imogic.stiffness(theta, x))
        kernels.imogic_damping(theta.S, theta.D, theta.Sx_attractor, theta.l, x, w, D_bar)
        assert_close(D_bar, imogic.damping(theta, x))
        assert_close(kernels.imogic_potential(theta.S, theta.Sx_attractor, theta.l, x), imogic.potential(theta, x))
        assert_close(kernels.imogic_stiffness_norm(theta.S, theta.Sx_attractor, theta.l, x, w),
                     np.linalg.norm(imogic.stiffness(theta, x), 2))
        law = JointImogicLaw(rng.normal(size=dim))
        q = law.goal + x
        assert_close(law.torque(theta, q, xdot), law.reference_torque(theta, q, xdot))


def random_rotation(rng, max_angle):
    axis = rng.normal(size=3)
    return pin.exp3(rng.uniform(0.0, max_angle) * axis / np.linalg.norm(axis))


def test_log3_equals_pinocchio():
    """Within 1e-12 up to 3 rad; towards pi ``log`` itself is ill-conditioned (``theta / sin theta``),
    and the two agree to 1e-12 / (pi - theta)."""
    rng = np.random.default_rng(0)
    out = np.empty(3)
    for _ in range(2000):
        R = random_rotation(rng, 3.0)
        kernels.log3(R, out)
        assert_close(out, pin.log3(R))
    for angle in 10.0 ** np.arange(-12.0, -1.0):  # the Taylor branch near 0
        axis = rng.normal(size=3)
        R = pin.exp3(angle * axis / np.linalg.norm(axis))
        kernels.log3(R, out)
        assert_close(out, pin.log3(R))
    for delta in 10.0 ** np.arange(-8.0, -1.0):  # the axis branch near pi, ill-conditioned as 1/delta
        axis = rng.normal(size=3)
        R = pin.exp3((np.pi - delta) * axis / np.linalg.norm(axis))
        kernels.log3(R, out)
        assert_close(out, pin.log3(R), rtol=RTOL / delta)


@pytest.mark.parametrize("compensation", ["nle", "gravity"])
def test_cartesian_torque_and_storage_equal_the_numpy_reference(model, compensation):
    rng = np.random.default_rng(1)
    for trial in range(150):
        theta = random_theta(rng, 3, trial % 5)
        q, dq = rng.uniform(model.lower, model.upper), rng.normal(size=7)
        kin = model.update(q, dq)
        goal = Goal(kin.position + rng.normal(scale=0.1, size=3), kin.rotation @ random_rotation(rng, 3.0))
        gains = CartesianGains(orientation_stiffness=rng.uniform(0, 100), orientation_damping=rng.uniform(0, 10),
                               nullspace_damping=rng.uniform(0, 5), joint_damping=tuple(rng.uniform(0, 1, 7)),
                               singularity_damping=10 ** rng.uniform(-4, -1))
        law = CartesianImogicLaw(goal, gains, compensation)
        assert_close(law.torque(theta, kin, dq), law.reference_torque(theta, kin, dq))
        assert_close(law.storage(theta, kin), law.reference_storage(theta, kin))
        assert_close(0.5 * kernels.upper_quadratic(kin.mass_upper, dq), 0.5 * dq @ kin.mass @ dq)


def test_kernels_accept_read_only_states_and_reject_other_types_without_compiling(model):
    theta = random_theta(np.random.default_rng(2), 3, 2)
    q = np.frombuffer(np.full(7, 0.1).tobytes())  # read-only, as decoded from a message
    dq = np.frombuffer(np.zeros(7).tobytes())
    kin = model.update(q, dq)
    law = CartesianImogicLaw(Goal(kin.position.copy(), kin.rotation.copy()))
    assert_close(law.torque(theta, kin, dq), law.reference_torque(theta, kin, dq))
    before = [len(k.signatures) for k in KERNELS]
    with pytest.raises(TypeError):
        kernels.upper_quadratic(kin.mass_upper, np.zeros(7, dtype=np.float32))
    assert [len(k.signatures) for k in KERNELS] == before


def test_an_episode_through_the_loop_compiles_nothing():
    from gateway.rollout import EpisodeRunner
    from rt_controller.controllers import fixed_gain_params

    before = [len(k.signatures) for k in KERNELS]
    for task in ("insertion2d", "insertion_panda"):
        runner = EpisodeRunner(task)
        env = runner.backend.env
        runner.run(fixed_gain_params(env.spec.baseline_stiffness(0.9), env.spec.effective_mass, runner.dim), 0.9)
    assert [len(k.signatures) for k in KERNELS] == before
