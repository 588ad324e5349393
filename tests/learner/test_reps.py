"""EREPS and CREPS: the dual's gradient, the KL bound, and learning a context mapping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.optimize import approx_fprime

from learner.features import RBF
from learner.reps import CREPS, EREPS, dual, solve_dual


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1), st.integers(0, 3), st.floats(0.1, 2.0), st.floats(0.05, 5.0))
def test_analytic_gradient_equals_finite_differences(seed, m, epsilon, eta):
    rng = np.random.default_rng(seed)
    N = 20
    R = rng.normal(size=N)
    phi = rng.normal(size=(N, m))
    q = rng.dirichlet(np.ones(N))
    x = np.r_[eta, rng.normal(scale=0.5, size=m)]
    g, grad = dual(x, R, phi, np.log(q), epsilon)
    numeric = approx_fprime(x, lambda y: dual(y, R, phi, np.log(q), epsilon)[0], 1e-7)
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("epsilon", [0.1, 0.5, 1.0])
@pytest.mark.parametrize("m", [0, 2])
def test_weights_spend_exactly_the_kl_bound_and_match_the_features(epsilon, m):
    rng = np.random.default_rng(7)
    R = rng.normal(size=40)
    phi = rng.normal(size=(40, m))
    sol = solve_dual(R, epsilon, phi)
    assert sol.converged and sol.eta > 1e-6
    assert sol.kl == pytest.approx(epsilon, abs=1e-4)
    np.testing.assert_allclose(sol.p @ phi, phi.mean(axis=0), atol=1e-4)
    assert sol.ess <= 40 * np.exp(-epsilon) + 1e-9


def test_creps_update_spends_epsilon():
    rng = np.random.default_rng(0)
    learner = CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), epsilon=0.5)
    s = rng.uniform(0.3, 1.5, 30)
    theta = learner.sample(s, rng)
    info = learner.update(s, theta, -np.sum((theta - s[:, None]) ** 2, axis=1))
    assert info.kl == pytest.approx(0.5, abs=1e-3) and info.n_samples == 30


def optimum(s):
    """The synthetic task's best parameters, a known function of the context."""
    return np.stack([2 * s - 1, np.sin(2 * s), 0.5 * np.ones_like(s)], axis=1)


def synthetic_run(algo: str, seed: int, iterations: int = 25, rollouts: int = 10):
    rng = np.random.default_rng(seed)
    options = dict(epsilon=1.0, reuse=3, prior_strength=3.0)
    learner = (CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), **options) if algo == "creps"
               else EREPS(np.zeros(3), np.eye(3), **options))
    for _ in range(iterations):
        s = rng.uniform(0.3, 1.5, rollouts)
        theta = learner.sample(s, rng)
        learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
    grid = np.linspace(0.3, 1.5, 50)
    return float(np.sqrt(np.mean((learner.mean(grid) - optimum(grid)) ** 2))), learner


def test_creps_recovers_a_context_mapping_that_ereps_cannot():
    grid = np.linspace(0.3, 1.5, 50)
    blind_floor = float(np.sqrt(np.mean((optimum(grid) - optimum(grid).mean(axis=0)) ** 2)))
    creps = [synthetic_run("creps", seed)[0] for seed in range(3)]
    ereps = [synthetic_run("ereps", seed)[0] for seed in range(3)]
    assert max(creps) < 0.5 * blind_floor, (creps, blind_floor)
    assert min(ereps) >= blind_floor * 0.99, (ereps, blind_floor)  # a constant can do no better


def test_a_fixed_seed_gives_the_same_run_twice():
    a, la = synthetic_run("creps", 11, iterations=5)
    b, lb = synthetic_run("creps", 11, iterations=5)
    assert a == b
    np.testing.assert_array_equal(la.W, lb.W)
    np.testing.assert_array_equal(la.cov, lb.cov)


def test_ereps_interface_and_errors():
    learner = EREPS(np.ones(2), np.eye(2))
    rng = np.random.default_rng(0)
    assert learner.sample(5, rng).shape == (5, 2) and learner.sample(None, rng).shape == (1, 2)
    np.testing.assert_array_equal(learner.mean(), np.ones(2))
    with pytest.raises(ValueError, match="cov0"):
        EREPS(np.zeros(2), -np.eye(2))
    with pytest.raises(ValueError, match="update: expected params"):
        learner.update(None, np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        learner.update(None, np.full((3, 2), np.nan), np.zeros(3))
    learner.keep(None, np.zeros((3, 2)), np.zeros(3))  # contexts ignored by keep as by update
    learner.fit()
    with pytest.raises(ValueError, match=r"expected contexts \(N,\), one scalar context per sample, got shape \(3, 2\)"):
        CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2)).keep(np.ones((3, 2)), np.zeros((6, 2)), np.zeros(6))


def test_rbf_features_have_a_bias_and_validate():
    f = RBF((0.3, 1.5), 0.6)
    psi = f(np.array([0.3, 0.9]))
    assert psi.shape == (2, 3) and np.all(psi[:, 0] == 1.0) and psi[0, 1] == 1.0
    with pytest.raises(ValueError, match="width"):
        RBF((0.3,), 0.0)


def test_the_kl_bound_limits_every_policy_step():
    """With ``bound_step`` each update's policy KL (over the samples' contexts) is at most
    epsilon; the plain weighted-ML fit of ten samples moves much further."""
    steps = {}
    for bound in (True, False):
        rng = np.random.default_rng(3)
        learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), epsilon=1.0, reuse=3, bound_step=bound)
        steps[bound] = []
        for _ in range(8):
            s = rng.uniform(0.3, 1.5, 10)
            theta = learner.sample(s, rng)
            info = learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
            steps[bound].append(info.kl_step)
            assert info.kl == pytest.approx(1.0, abs=1e-2) or info.eta <= 1e-6
    assert max(steps[True]) <= 1.0 + 1e-6, steps[True]
    assert max(steps[False]) > 2.0, steps[False]


def test_reused_samples_are_weighted_by_the_mixture_of_their_sampling_policies():
    """With reuse, sample i's weight is ``pi_now(theta_i) / sum_b (n_b / N) pi_b(theta_i)`` over
    the kept batches' policies (balance heuristic), checked against scipy's densities; no
    unnormalised weight exceeds ``N / n_now``, so one old sample cannot take all the weight."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(5)
    learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), epsilon=1.0, reuse=3)
    policies, batches = [], []
    for _ in range(5):
        s = rng.uniform(0.3, 1.5, 10)
        theta = learner.sample(s, rng)
        policies.append((learner.W.copy(), learner.cov.copy()))
        batches.append((s, theta))
        learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
    kept_policies, kept = policies[-4:], batches[-4:]
    s = np.concatenate([b[0] for b in kept])
    theta = np.vstack([b[1] for b in kept])
    psi = learner._psi(s)

    def density(W, cov):
        return np.array([multivariate_normal(mean=m, cov=cov).pdf(t) for m, t in zip(psi @ W, theta)])

    mixture = np.mean([density(W, cov) for W, cov in kept_policies], axis=0)
    now = density(*kept_policies[-1])  # the weights of the last update were computed under it
    expected = now / mixture
    np.testing.assert_allclose(expected / expected.sum(), _last_weights(learner, kept_policies[-1]), rtol=1e-6)
    assert expected.max() <= len(theta) / 10 + 1e-9


def _last_weights(learner: CREPS, policy) -> np.ndarray:
    """The mixture weights the learner's last update used (its policy then restored)."""
    W, cov = learner.W, learner.cov
    learner.W, learner.cov = policy
    psi = np.vstack([h[0] for h in learner._history])
    theta = np.vstack([h[1] for h in learner._history])
    try:
        return learner._mixture_weights(psi, theta)
    finally:
        learner.W, learner.cov = W, cov


def test_a_step_bounded_over_the_context_range_cannot_move_far_where_no_sample_was():
    """Samples from the low end of the contexts only: bounded over the samples' contexts the
    policy may swing at the unsampled high end; bounded over a grid of the whole range
    (``kl_contexts``) its mean KL there stays within epsilon and the high end moves less."""
    from learner.reps import gaussian_kl

    grid = np.linspace(0.3, 1.5, 25)
    moved = {}
    for kl_contexts in (None, grid):
        rng = np.random.default_rng(11)
        learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), epsilon=1.0, reuse=0,
                        kl_contexts=kl_contexts)
        old_W, old_cov = learner.W.copy(), learner.cov.copy()
        s = rng.uniform(0.3, 0.6, 10)
        theta = learner.sample(s, rng)
        info = learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
        psi = learner._psi(grid)
        per_context = gaussian_kl(psi @ learner.W, learner.cov, psi @ old_W, old_cov)
        if kl_contexts is not None:
            assert per_context.mean() <= 1.0 + 1e-6 and info.kl_step == pytest.approx(per_context.mean())
        moved[kl_contexts is None] = per_context[-1]
    assert moved[False] < moved[True]


def test_the_context_ridge_shrinks_only_the_weights_of_the_context_features():
    """The bias and two broad RBFs over [0.3, 1.5] are nearly collinear (condition number 63):
    fitted without a ridge, the context weights (rows 1.. of W) and the bias cancel at norms near
    9 for means near 2; with ``context_ridge`` 0.1 the context weights shrink below a fifth."""
    fits = {}
    for ridge in (0.0, 0.1):
        rng = np.random.default_rng(2)
        learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2), epsilon=1.0, reuse=0, bound_step=False,
                        context_ridge=ridge)
        s = rng.uniform(0.3, 1.5, 30)
        theta = learner.sample(s, rng)
        learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
        fits[ridge] = learner.W
    assert np.linalg.norm(fits[0.1][1:]) < 0.2 * np.linalg.norm(fits[0.0][1:])


def test_the_residual_fits_shared_step_is_ereps_step():
    """``context_fit="residual"``: from a context-free policy, the new policy's mean over the step's
    contexts and its covariance are EREPS's update on the same batch (the context-free part takes
    EREPS's step), and its context weights move no shared mean."""
    grid = np.linspace(0.3, 1.5, 25)
    rng = np.random.default_rng(4)
    creps = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2), reuse=3, kl_contexts=grid, context_fit="residual")
    ereps = EREPS(np.zeros(3), np.eye(3), reuse=3)
    s = rng.uniform(0.3, 1.5, 10)
    theta = creps.sample(s, rng)
    returns = -np.sum((theta - optimum(s)) ** 2, axis=1)
    creps.update(s, theta, returns)
    ereps.update(s, theta, returns)
    np.testing.assert_allclose(creps.mean(grid).mean(axis=0), ereps.mean(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(creps.cov, ereps.cov, rtol=1e-12, atol=0)
    assert np.linalg.norm(creps.W[1:]) > 0.01  # the context weights did move


def test_the_residual_fit_learns_a_context_mapping_and_holds_each_step():
    """The residual fit still recovers the synthetic task's context mapping (within half of what
    a context-free policy can reach), and each of its two steps keeps its KL within epsilon."""
    from learner.reps import gaussian_kl

    grid = np.linspace(0.3, 1.5, 50)
    blind_floor = float(np.sqrt(np.mean((optimum(grid) - optimum(grid).mean(axis=0)) ** 2)))
    rng = np.random.default_rng(0)
    learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), reuse=3, prior_strength=3.0, kl_contexts=grid,
                    context_fit="residual")  # synthetic_run's options
    for _ in range(25):
        old_W, old_cov = learner.W.copy(), learner.cov.copy()
        s = rng.uniform(0.3, 1.5, 10)
        theta = learner.sample(s, rng)
        info = learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
        psi = learner._psi(grid)
        assert info.kl_step == pytest.approx(gaussian_kl(psi @ learner.W, learner.cov, psi @ old_W, old_cov).mean())
        assert info.kl_step <= 2.0 + 1e-6  # epsilon + context_epsilon (its default, epsilon)
        shared_old, shared_new = (psi @ old_W).mean(axis=0), (psi @ learner.W).mean(axis=0)
        assert gaussian_kl(shared_new[None], learner.cov, shared_old[None], old_cov)[0] <= 1.0 + 1e-6
    error = float(np.sqrt(np.mean((learner.mean(grid) - optimum(grid)) ** 2)))
    assert error < 0.5 * blind_floor, (error, blind_floor)


def test_an_unknown_context_fit_is_refused():
    with pytest.raises(ValueError, match="context_fit: expected one of"):
        CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="stacked")


def test_the_residual_fit_with_the_episodic_dual_is_refused():
    """``context_fit="residual"`` weighs the context weights' fit by the contextual dual; with
    ``dual_context=False`` it was accepted and ran exactly as with True (the option ignored)."""
    with pytest.raises(ValueError, match=r"dual_context: context_fit 'residual' fits the context weights by the "
                                         r"contextual dual; expected true with it, got False"):
        CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="residual", dual_context=False)
    CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="joint", dual_context=False)


def test_the_context_test_holds_its_level_and_finds_a_planted_effect():
    """``context_test_p``: deviations that do not depend on the context are rejected at about the
    test's level; deviations that follow the features are found."""
    from learner.reps import context_test_p

    rng = np.random.default_rng(1)
    features = RBF.spanning(0.3, 1.5, 2)
    null, planted = [], []
    for _ in range(300):
        s = rng.uniform(0.3, 1.5, 40)
        X = features(s)[:, 1:] - features(s)[:, 1:].mean(axis=0)
        w = rng.dirichlet(np.full(40, 0.5))
        noise = rng.standard_normal((40, 15))
        null.append(context_test_p(X, noise, w))
        planted.append(context_test_p(X, noise + 6.0 * X[:, :1], w))
    assert 0.02 <= np.mean(np.array(null) <= 0.05) <= 0.09
    assert np.mean(np.array(planted) <= 0.05) >= 0.9


def test_the_context_test_keeps_context_weights_still_where_the_optimum_ignores_the_context():
    """``context_alpha``: on a task whose optimum is the same at every context the context weights
    stay (nearly) where they start, where the untested residual fit lets them drift; on the synthetic
    task whose optimum moves with the context the test opens the context step early and the fit
    recovers the mapping (re-testing every batch instead, it did not: a batch rarely shows the
    effect once the mapping is half learned)."""
    grid = np.linspace(0.3, 1.5, 50)

    def run(alpha, target, seed=0):
        rng = np.random.default_rng(seed)
        learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), reuse=3, prior_strength=3.0,
                        kl_contexts=grid, context_fit="residual", context_alpha=alpha)
        for _ in range(25):
            s = rng.uniform(0.3, 1.5, 10)
            theta = learner.sample(s, rng)
            learner.update(s, theta, -np.sum((theta - target(s)) ** 2, axis=1) + 3.0 * s)
        return learner

    flat = lambda s: np.tile([0.4, -0.2, 0.5], (len(s), 1))  # noqa: E731
    spread = lambda lr: float(np.abs(lr.mean(grid) - lr.mean(grid).mean(axis=0)).max())  # noqa: E731
    tested = [spread(run(0.01, flat, seed)) for seed in range(8)]
    untested = [spread(run(None, flat, seed)) for seed in range(8)]
    assert np.median(tested) < 0.5 * np.median(untested), (tested, untested)
    blind_floor = float(np.sqrt(np.mean((optimum(grid) - optimum(grid).mean(axis=0)) ** 2)))
    found = run(0.01, optimum)
    assert found.context_open
    assert float(np.sqrt(np.mean((found.mean(grid) - optimum(grid)) ** 2))) < 0.5 * blind_floor


def test_a_context_test_level_outside_zero_one_or_without_the_residual_fit_is_refused():
    for alpha, fit in ((0.0, "residual"), (1.0, "residual"), (float("nan"), "residual"), (0.05, "joint")):
        with pytest.raises(ValueError, match="context_alpha: expected a test level in"):
            CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit=fit, context_alpha=alpha)


def test_the_opened_context_step_survives_a_resume():
    """``context_open`` is part of the state: a learner restored after its test opened the context
    step updates exactly as the one that went on."""
    grid = np.linspace(0.3, 1.5, 25)
    rng = np.random.default_rng(2)
    make = lambda: CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), reuse=3, kl_contexts=grid,  # noqa: E731
                         context_fit="residual", context_alpha=0.05)
    learner = make()
    while not learner.context_open:
        s = rng.uniform(0.3, 1.5, 10)
        theta = learner.sample(s, rng)
        learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
    restored = make()
    restored.load_state_dict(learner.state_dict())
    assert restored.context_open
    s = rng.uniform(0.3, 1.5, 10)
    theta = learner.sample(s, rng)
    for lr in (learner, restored):
        lr.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
    np.testing.assert_array_equal(restored.W, learner.W)
    with pytest.raises(ValueError, match="context_open: expected true or false, got 'yes'"):
        make().load_state_dict({**learner.state_dict(), "context_open": "yes"})


def test_the_context_test_of_an_update_holds_its_level_where_the_returns_ignore_the_context():
    """``context_alpha`` in the update: where neither the optimum nor the returns depend on the
    context, a first update's p-values are about uniform. Weighted by the contextual dual's
    weights they were not (mean 0.23, a third at or below 0.05): that dual balances its weights
    over the features (``sum_i p_i phi_i = phi_hat``), so the weights depend on the contexts and
    shuffling the contexts under them is no null."""
    grid = np.linspace(0.3, 1.5, 25)
    target = np.array([0.4, -0.2, 0.5])
    p_values = []
    for seed in range(60):
        rng = np.random.default_rng(seed)
        learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), reuse=3, kl_contexts=grid,
                        context_ridge=0.1, context_fit="residual", context_epsilon=0.01, context_alpha=0.01)
        s = rng.uniform(0.3, 1.5, 10)
        theta = learner.sample(s, rng)
        learner.update(s, theta, -np.sum((theta - target) ** 2, axis=1))
        p_values.append(learner.last_context_p)
    p_values = np.array(p_values)
    assert np.mean(p_values <= 0.05) <= 0.12 and np.mean(p_values) >= 0.38, (np.mean(p_values <= 0.05), np.mean(p_values))


def test_the_context_test_p_value_is_scale_free_and_no_number_is_no_evidence():
    """``context_test_p`` depends on the deviations only up to their scale (the statistic is a sum
    of squares: squared, 1e200 overflowed to nan and 1e-200 underflowed to 0), and a statistic
    that is not a number shows no context effect (p 1; nan compared false with every shuffle, so
    nan deviations had the least p-value there is, 1/200)."""
    from learner.reps import PERMUTATIONS, context_test_p

    rng = np.random.default_rng(3)
    s = rng.uniform(0.3, 1.5, 30)
    X = RBF.spanning(0.3, 1.5, 3)(s)[:, 1:]
    w = rng.dirichlet(np.ones(30))
    Y = rng.standard_normal((30, 4)) + 2.0 * X[:, :1]
    p = context_test_p(X, Y, w)
    assert p < 0.05
    for scale in (1e-200, 1e200):
        assert context_test_p(X, scale * Y, w) == p
    assert context_test_p(X, np.full((30, 4), np.nan), w) == 1.0
    assert context_test_p(X, np.zeros((30, 4)), w) == 1.0
    assert 1.0 / (1 + PERMUTATIONS) <= context_test_p(X, rng.standard_normal((30, 4)), w) <= 1.0


def test_a_state_without_context_open_is_refused_by_a_learner_that_tests():
    """A learner with ``context_alpha`` always writes ``context_open``; a state without it is not
    one of its own (it was read as open: a resume that silently skipped the test), while a learner
    without a test still reads the states written before the field."""
    make = lambda alpha: CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2),  # noqa: E731
                               context_fit="residual", context_alpha=alpha)
    state = make(0.01).state_dict()
    del state["context_open"]
    with pytest.raises(ValueError, match=r"^context_open: missing \(expected true or false: whether the context "
                                         r"test at 0.01 has opened the context step\)$"):
        make(0.01).load_state_dict(state)
    untested = make(None)
    untested.load_state_dict(state)
    assert untested.context_open


def test_a_context_test_level_below_the_least_p_value_is_refused():
    """The test's p-values are multiples of 1/200 (199 permutations and the batch's own order): at
    a level below 1/200 no batch ever opens the context step, CREPS silently EREPS; refused."""
    from learner.reps import PERMUTATIONS

    least = 1.0 / (1 + PERMUTATIONS)
    for alpha in (5e-324, 0.001, 0.004999):
        with pytest.raises(ValueError, match=r"context_alpha: expected a test level of at least 0\.005 \(the least "
                                             r"p-value of the test's 199 permutations"):
            CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="residual", context_alpha=alpha)
    CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="residual", context_alpha=least)


def _one_batch() -> tuple[NDArray, NDArray, NDArray]:
    """Ten contexts, parameters drawn from a unit Gaussian around zero there, and their synthetic returns."""
    rng = np.random.default_rng(7)
    s = rng.uniform(0.3, 1.5, 10)
    theta = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2)).sample(s, rng)
    return s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1)


def _residual_means_after(s: NDArray, theta: NDArray, returns: NDArray, shared_weights: str) -> NDArray:
    """The means over a 25-context grid after one residual-fit update of a fresh CREPS on the batch."""
    grid = np.linspace(0.3, 1.5, 25)
    learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2), kl_contexts=grid, context_fit="residual",
                    shared_weights=shared_weights)
    learner.update(s, theta, returns)
    return learner.mean(grid)


def test_contextual_shared_weights_give_an_easy_context_no_weight():
    """``shared_weights="contextual"``: returns raised by a function of the context the features
    span (an easier friction) leave the whole update where it was, the contextual dual's baseline
    taking the rise; the default (EREPS's weights for the context-free part) moves toward the
    samples drawn where the returns rose."""
    s, theta, returns = _one_batch()
    features = RBF.spanning(0.3, 1.5, 2)
    easier = returns + 5.0 * np.std(returns) * features(s)[:, 1] / np.std(features(s)[:, 1])
    means = {(weights, name): _residual_means_after(s, theta, batch_returns, weights)
             for weights in ("episodic", "contextual") for name, batch_returns in (("same", returns), ("easier", easier))}
    np.testing.assert_allclose(means["contextual", "easier"], means["contextual", "same"], rtol=0, atol=1e-4)
    assert np.abs(means["episodic", "easier"] - means["episodic", "same"]).max() > 0.05


def test_contextual_shared_weights_need_the_residual_fit():
    with pytest.raises(ValueError, match=r"shared_weights: weighs the context-free part of context_fit 'residual' "
                                         r"only; expected 'episodic' with 'joint', got 'contextual'"):
        CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="joint", shared_weights="contextual")
    with pytest.raises(ValueError, match=r"shared_weights: expected one of \['episodic', 'contextual'\], got 'both'"):
        CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="residual", shared_weights="both")


def test_contextual_shared_weights_are_the_returns_not_a_return_blind_fit():
    """The invariance above holds for any weights blind to the returns too (uniform ones, the
    importance weights ``q``): the contextual dual's weights must follow the returns. The means'
    average over the step grid is the context-free part alone (the context weights' part averages
    to zero over it), and reversing the returns must move it."""
    s, theta, returns = _one_batch()
    shared = {name: _residual_means_after(s, theta, batch_returns, "contextual").mean(axis=0)
              for name, batch_returns in (("same", returns), ("reversed", -returns))}
    assert np.abs(shared["same"] - shared["reversed"]).max() > 0.1


def test_keep_then_fit_is_update_and_a_refused_batch_keeps_nothing():
    """An update is a batch kept then a fit (what a replay inspects between the two); a batch with a
    value that is not finite is refused by keep and leaves the kept samples as they were."""
    s, theta, returns = _one_batch()
    together, apart = (CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2), reuse=1) for _ in range(2))
    for shift in (0.0, 0.5):
        together.update(s, theta + shift, returns)
        apart.keep(s, theta + shift, returns)
        kept = apart.kept_samples()
        with pytest.raises(ValueError, match="finite"):
            apart.keep(s, np.full_like(theta, np.nan), returns)
        for before, after in zip(kept, apart.kept_samples()):
            np.testing.assert_array_equal(before, after)
        apart.fit()
    np.testing.assert_array_equal(together.W, apart.W)
    np.testing.assert_array_equal(together.cov, apart.cov)


def test_keep_refuses_a_wrong_shape_before_it_keeps_anything():
    """Each of keep's refusals (params of another dimension or count, returns of another length or rank,
    a value that is not finite) leaves the kept samples as they were."""
    s, theta, returns = _one_batch()
    learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2), reuse=1)
    learner.keep(s, theta, returns)
    kept = learner.kept_samples()
    for bad in ((s, theta[:, :2], returns), (s, theta[:7], returns), (s, theta, returns[:7]),
                (s, theta, returns[:, None]), (s, theta, np.where(np.arange(10) == 3, np.inf, returns))):
        with pytest.raises(ValueError):
            learner.keep(*bad)
        assert len(learner._history) == 1
        for before, after in zip(kept, learner.kept_samples()):
            np.testing.assert_array_equal(before, after)


def test_fit_needs_a_batch_kept_since_the_last_fit():
    """A fit with nothing kept, or a second fit of the same kept samples (whose importance weights
    would take the policy they were drawn from for the one the first fit installed), is a ValueError
    that leaves the policy where it is; keep then fit again works, and a resumed learner's checkpointed
    batches count as fitted."""
    s, theta, returns = _one_batch()
    learner = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2), reuse=1)
    with pytest.raises(ValueError, match="fit: expected a batch kept since the last fit.*none kept yet"):
        learner.fit()
    learner.update(s, theta, returns)
    W, cov = learner.W.copy(), learner.cov.copy()
    with pytest.raises(ValueError, match="fit: expected a batch kept since the last fit.*none since"):
        learner.fit()
    np.testing.assert_array_equal(learner.W, W)
    np.testing.assert_array_equal(learner.cov, cov)
    resumed = CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 2), reuse=1)
    resumed.load_state_dict(learner.state_dict())
    with pytest.raises(ValueError, match="none since"):
        resumed.fit()
    for each in (learner, resumed):
        each.keep(s, theta + 0.5, returns)
        each.fit()
    np.testing.assert_array_equal(learner.W, resumed.W)


def _tested(test: str, seed: int = 0, **options) -> CREPS:
    return CREPS(np.zeros(3), np.eye(3), RBF.spanning(0.3, 1.5, 3), reuse=3, kl_contexts=np.linspace(0.3, 1.5, 25),
                 context_fit="residual", context_epsilon=0.01, context_alpha=0.01, context_test=test, **options)


def test_the_halves_test_holds_its_level_where_the_returns_ignore_the_context_and_opens_on_a_moving_optimum():
    """``context_test="halves"``: first updates on flat returns give about uniform p-values; over 25
    updates of 12 seeds it opens on most runs of the synthetic task whose optimum moves with the
    context, on few whose optimum is flat, and more often than the episodic test (8, 3 and 3 of 12
    measured); each p-value is ``halves_test_p`` of the kept samples, recomputed."""
    from learner.reps import halves_test_p

    flat = lambda s: np.tile([0.4, -0.2, 0.5], (len(s), 1))  # noqa: E731
    p_values = []
    for seed in range(60):
        rng = np.random.default_rng(seed)
        learner = _tested("halves")
        s = rng.uniform(0.3, 1.5, 10)
        theta = learner.sample(s, rng)
        learner.update(s, theta, -np.sum((theta - flat(s)) ** 2, axis=1))
        p_values.append(learner.last_context_p)
    p_values = np.array(p_values)
    assert np.mean(p_values <= 0.05) <= 0.12 and np.mean(p_values) >= 0.38, (np.mean(p_values <= 0.05), np.mean(p_values))

    def opened(test: str, target, seed: int) -> bool:
        rng = np.random.default_rng(seed)
        learner = _tested(test)
        for _ in range(25):
            s = rng.uniform(0.3, 1.5, 10)
            theta = learner.sample(s, rng)
            old_W, old_cov = learner.W.copy(), learner.cov.copy()
            learner.keep(s, theta, -np.sum((theta - target(s)) ** 2, axis=1))
            psi, kept, R, q = learner.kept_samples()
            contexts = np.concatenate([batch[3] for batch in learner.kept_batches()])
            deviations = np.linalg.solve(np.linalg.cholesky(old_cov), (kept - psi @ old_W).T).T
            expected = halves_test_p(contexts, deviations, R, q, learner.epsilon) if test == "halves" else None
            learner.fit()
            assert expected is None or learner.last_context_p == expected
            if learner.context_open:
                return True
        return False

    moving = sum(opened("halves", optimum, seed) for seed in range(12))
    still = sum(opened("halves", flat, seed) for seed in range(12))
    episodic = sum(opened("episodic", optimum, seed) for seed in range(12))
    assert moving >= 6 and still <= 4 and moving > episodic, (moving, still, episodic)


def test_a_halves_learner_resumes_exactly_and_needs_the_kept_contexts():
    """The kept contexts are part of the state: a restored ``halves`` learner tests and updates as the
    one that went on; a batch of a checkpoint from before they were kept (five entries) loads for the
    episodic test and is refused for ``halves``; contexts that are not the features' are refused."""
    rng = np.random.default_rng(3)
    learner = _tested("halves")
    for _ in range(3):
        s = rng.uniform(0.3, 1.5, 10)
        theta = learner.sample(s, rng)
        learner.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
    state = learner.state_dict()
    assert all(len(batch) == 6 for batch in state["history"])
    restored = _tested("halves")
    restored.load_state_dict(state)
    s = rng.uniform(0.3, 1.5, 10)
    theta = learner.sample(s, rng)
    for lr in (learner, restored):
        lr.update(s, theta, -np.sum((theta - optimum(s)) ** 2, axis=1))
    assert restored.last_context_p == learner.last_context_p
    np.testing.assert_array_equal(restored.W, learner.W)
    older = {**state, "history": [batch[:5] for batch in state["history"]]}
    episodic = _tested("episodic")
    episodic.load_state_dict(older)
    assert len(episodic.state_dict()["history"][0]) == 5  # written back as read: no contexts invented
    with pytest.raises(ValueError, match=r"history\[0\]: a batch without its contexts .* for context_test 'halves'"):
        _tested("halves").load_state_dict(older)
    moved = {**state, "history": [batch[:5] + [[c + 0.1 for c in batch[5]]] for batch in state["history"]]}
    with pytest.raises(ValueError, match=r"history\[0\]\.contexts: expected the contexts of the batch's features"):
        _tested("halves").load_state_dict(moved)
    with pytest.raises(ValueError, match=r"history\[0\]\.contexts: expected"):
        _tested("halves").load_state_dict({**state, "history": [batch[:5] + [[float("nan")] * 10]
                                                                 for batch in state["history"]]})


def test_an_unknown_context_test_or_one_without_a_test_level_is_refused():
    for test in ("returns", 1, None):
        with pytest.raises(ValueError, match="context_test: expected one of"):
            _tested(test)
    with pytest.raises(ValueError, match="context_test: the statistic of the context_alpha test; expected 'episodic'"):
        CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="residual", context_test="halves")


def test_context_open_std_widens_the_search_at_the_update_whose_test_opens_and_changes_nothing_before():
    """``context_open_std``: until the test opens, every update is the plain tested learner's to the
    bit; the opening update floors every eigenvalue of the covariance at ``context_open_std**2``; later
    updates narrow it again by the KL-bounded fit."""
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    plain, widened = _tested("halves"), _tested("halves", context_open_std=0.5)
    for _ in range(25):
        s = rng_a.uniform(0.3, 1.5, 10)
        assert np.array_equal(s, rng_b.uniform(0.3, 1.5, 10))
        theta = plain.sample(s, rng_a)
        assert np.array_equal(theta, widened.sample(s, rng_b))
        returns = -np.sum((theta - optimum(s)) ** 2, axis=1)
        before = np.linalg.eigvalsh(widened.cov).min()
        plain.update(s, theta, returns)
        widened.update(s, theta, returns)
        if widened.context_open:
            break
        np.testing.assert_array_equal(widened.W, plain.W)
        np.testing.assert_array_equal(widened.cov, plain.cov)
    assert widened.context_open and before < 0.5**2
    assert np.linalg.eigvalsh(widened.cov).min() >= 0.5**2 * (1 - 1e-9)
    assert np.linalg.eigvalsh(plain.cov).min() < 0.5**2
    with pytest.raises(ValueError, match="context_open_std: expected a positive standard deviation with a context test"):
        CREPS(np.zeros(2), np.eye(2), RBF.spanning(0.3, 1.5, 2), context_fit="residual", context_open_std=0.5)
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="context_open_std: expected a positive standard deviation"):
            _tested("halves", context_open_std=bad)
    for bad in (1e200, 1e-200):  # a square that overflows (the opening update would raise) or vanishes (no floor)
        with pytest.raises(ValueError, match="context_open_std: expected a standard deviation whose square"):
            _tested("halves", context_open_std=bad)
