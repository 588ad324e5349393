"""Episodic and contextual REPS (thesis 2.1.2, 2.1.3; Deisenroth, Neumann, Peters 2013;
Kupcsik et al. 2013) with an ask/tell interface.

The upper-level policy is a Gaussian ``N(theta | W^T psi(s), Sigma)`` over the unconstrained
parameters (EREPS: ``psi(s) = [1]``). An update

1. normalises the returns (z-score), so the dual is scale free;
2. minimises the REPS dual over ``(eta, vartheta)`` with scipy's L-BFGS-B and its analytic
   gradient, its log-sum-exp shifted by the largest exponent (the maximum advantage),

       g(eta, vartheta) = eta eps + vartheta^T phi_hat + eta log sum_i q_i exp(A_i / eta),
       A_i = R_i - vartheta^T phi(s_i),  phi_hat = sum_i q_i phi(s_i),

   (``phi`` the features without their bias, which is a flat direction of ``g``; ``q_i`` the
   self-normalised importance weights of reused samples, uniform without reuse);
3. refits the policy by weighted maximum likelihood on ``d_i ~ q_i exp(A_i / eta)``:
   the mean by weighted ridge regression over the features, the covariance by the weighted
   residuals of the new mean, the covariance kept positive definite by an eigenvalue floor.
   The sample weights spend exactly ``epsilon``, but ten weighted samples do not pin a
   linear-Gaussian policy down: its ML fit can move much further than ``epsilon``. With
   ``bound_step`` (the default) the fit is pulled toward the previous policy (a MAP fit with
   pseudo-observations of the old policy at the samples' contexts, learning.md 1.5) with the
   least strength ``kappa`` that brings the policy KL over the samples' contexts (weighted by
   their importance weights ``q_i``, uniform without reuse),

       KL_step = sum_i q_i KL( pi_new(.|s_i) || pi_old(.|s_i) ),

   down to ``epsilon`` (bisection on ``log kappa``); so the thesis's KL bound is what limits
   every step. Given ``kl_contexts`` (a grid over the known context distribution), ``KL_step``
   is the mean over them instead: the expectation the bound is about, so the policy cannot move
   far at contexts the batch happened not to sample. ``context_ridge`` shrinks the context
   features' weights (not the bias) in every fit; with ``context_shrinkage="loocv"`` the
   strength is the data's instead, chosen per update by weighted leave-one-out cross-validation
   of the unpulled fit (``SHRINKAGE_GRID``; residuals in the old policy's metric): context weights
   the batch cannot predict held-out samples with shrink toward an episodic (context-free) fit.
   ``dual_context`` false weighs the samples by the episodic dual (no context baseline, EREPS's
   weights) and fits the contextual policy to those weights. ``prior_strength`` > 0 adds a fixed pull on
   top (the earlier default, kept for the ablation).

``context_fit="residual"`` splits the mean ``W^T psi(s) = mu_bar + D^T (phi(s) - phi_bar)`` into a
context-free part ``mu_bar`` (the mean over the step's contexts, ``phi_bar`` their features' mean) and
the context weights ``D``, and updates them in turn: ``mu_bar`` and ``Sigma`` take EREPS's step
(the episodic dual's weights, fitted to each sample less its old context part ``D_old^T (phi(s_i) -
phi_bar)``, bounded by ``epsilon``); then ``D`` is fitted by the contextual dual's weights to what the
new ``mu_bar`` leaves (ridge or leave-one-out shrinkage as above), its step
``mean_s 1/2 |Sigma_old^-1/2 (D - D_old)^T (phi(s) - phi_bar)|^2`` bounded by ``context_epsilon``.
The features being centred over the step's contexts, the policy's KL over them is the sum of the
two steps' (the cross term averages to zero), so ``KL_step <= epsilon + context_epsilon``. From a
context-free policy the first step's ``mu_bar`` and ``Sigma`` are EREPS's on the same batch (with the
default ``shared_weights``, below).
With ``context_alpha`` (a test level), ``D`` stays where it is until the data show a context
effect: each update tests the kept samples' whitened deviations from the old policy's means
``Sigma_old^-1/2 (theta_i - W_old^T psi(s_i))``, weighted by the episodic dual's weights, against
their centred features, by permutation (not by the contextual dual's weights: that dual balances
them over the features, ``sum_i p_i phi_i = phi_hat``, so they depend on the contexts and
shuffling the contexts under them is no null; a first update's p-values where nothing depends on
the context had a mean of 0.23, a quarter to a third at or below 0.05). The statistic is the
weighted sum of squares the features explain (a weighted least-squares fit with an intercept),
the p-value the share of ``PERMUTATIONS`` shuffles of the contexts over the samples (a fixed
stream: the update stays a function of its batch) that explain at least as much. The first p-value at or below
``context_alpha`` opens the context step for good (``context_open``): a context effect once shown
is learned at the context step's pace from then on, while a task whose batches never show one
keeps EREPS's update exactly (the shared step is EREPS's to the last bit). ``context_test="halves"``
tests another statistic instead (``halves_test_p``): the kept samples split at their median context, each
half weighted by its own episodic dual on its own z-scored returns (so the easy half does not take all
the weight), the squared distance between the halves' weighted mean deviations; on Insertion2D the one of
three tests whose windows carry evidence of a context effect (docs/RESULTS.md section 7). With
``context_open_std`` the update whose test opens the context step also widens the covariance, every
eigenvalue floored at ``context_open_std**2``: by then the search has narrowed, and a REPS fit places
context weights only within the spread of its samples; the widening is a re-exploration outside that
update's KL bound.
``shared_weights="contextual"`` fits ``mu_bar`` and ``Sigma`` by the contextual dual's weights
instead (each sample's advantage over its context's baseline ``V(s)``, so a sample drawn at an easy
friction earns no weight for its context): an ablation, the shared step then no longer EREPS's
(docs/RESULTS.md, section 7: slower on Insertion2D, not adopted).

Sample reuse (``reuse`` = earlier batches kept) weighs every kept sample by mixture importance
sampling (the balance heuristic; Peters's ``mixtureIS``): ``q_i ~ pi_now(theta_i | s_i) /
sum_b (n_b / N) pi_b(theta_i | s_i)`` over the kept batches' sampling policies ``pi_b``. Unlike
the plain ratio ``pi_now / pi_then``, no weight can exceed ``N / n_b`` times the mean, so one old
sample near a narrowed policy cannot take all the weight.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize
from scipy.special import logsumexp

ETA_MIN = 1e-8
SHRINKAGE_GRID = np.logspace(-4.0, 4.0, 33)  # candidate ridges on the context weights (leave-one-out CV)
SHRINKAGES = ("fixed", "loocv")
CONTEXT_FITS = ("joint", "residual")
SHARED_WEIGHTS = ("episodic", "contextual")  # the dual whose weights fit the residual fit's context-free part
CONTEXT_TESTS = ("episodic", "halves")  # the statistic of the context_alpha test (module docstring)
PERMUTATIONS = 199  # context shuffles of the context_alpha test (p-values in steps of 1/200)
LEAST_CONTEXT_ALPHA = 1.0 / (1 + PERMUTATIONS)  # the least p-value the test gives: a lower level never opens


@dataclass(frozen=True)
class DualSolution:
    """The REPS dual's optimum: ``eta``, ``vartheta``, the sample weights ``p`` (sum 1),
    their KL divergence to the sampling distribution ``kl`` and effective sample size ``ess``."""

    eta: float
    vartheta: NDArray[np.float64]
    p: NDArray[np.float64]
    kl: float
    ess: float
    converged: bool


def dual(x: NDArray, returns: NDArray, phi: NDArray, log_q: NDArray, epsilon: float) -> tuple[float, NDArray]:
    """``g(eta, vartheta)`` and its gradient at ``x = [eta, vartheta...]`` (learning.md 1.2), with
    ``log_q`` the log sample weights; the log-sum-exp is shifted by its largest exponent."""
    eta, vartheta = x[0], x[1:]
    q = np.exp(log_q)
    phi_hat = q @ phi
    A = returns - phi @ vartheta
    exponent = log_q + A / eta
    shift = exponent.max()
    Z = np.exp(exponent - shift)
    sum_Z = Z.sum()
    A_bar = Z @ A / sum_Z
    g = eta * epsilon + vartheta @ phi_hat + eta * (shift + np.log(sum_Z))
    d_eta = epsilon + shift + np.log(sum_Z) - A_bar / eta
    d_vartheta = phi_hat - Z @ phi / sum_Z
    return float(g), np.concatenate(([d_eta], d_vartheta))


def solve_dual(returns: ArrayLike, epsilon: float, phi: ArrayLike | None = None, q: ArrayLike | None = None,
               x0: ArrayLike | None = None) -> DualSolution:
    """Minimise the REPS dual for ``returns`` (already normalised), features ``phi`` (N, m)
    without a bias column (None: episodic REPS) and sample weights ``q`` (uniform if None)."""
    R = np.asarray(returns, dtype=float)
    N = R.size
    phi = np.zeros((N, 0)) if phi is None else np.asarray(phi, dtype=float).reshape(N, -1)
    q = np.full(N, 1.0 / N) if q is None else np.asarray(q, dtype=float) / np.sum(q)
    log_q = np.log(np.maximum(q, 1e-300))
    x0 = np.concatenate(([1.0], np.zeros(phi.shape[1]))) if x0 is None else np.asarray(x0, dtype=float)
    bounds = [(ETA_MIN, None)] + [(None, None)] * phi.shape[1]
    result = minimize(dual, x0, args=(R, phi, log_q, epsilon), jac=True, method="L-BFGS-B", bounds=bounds,
                      options={"maxiter": 1000, "ftol": 1e-13, "gtol": 1e-10})
    eta, vartheta = float(result.x[0]), result.x[1:]
    log_w = log_q + (R - phi @ vartheta) / eta
    p = np.exp(log_w - log_w.max())
    p /= p.sum()
    nz = (p > 0) & (q > 0)
    kl = float(np.sum(p[nz] * (np.log(p[nz]) - log_q[nz])))
    return DualSolution(eta=eta, vartheta=vartheta, p=p, kl=kl, ess=float(1.0 / np.sum(p**2)), converged=bool(result.success))


@dataclass(frozen=True)
class UpdateInfo:
    """What an update did: the dual's ``eta``, the weights' ``kl`` and ``ess``, samples used,
    the KL divergence of the new policy from the old (``kl_step``, over the samples' contexts or
    the ``kl_contexts`` grid) and the pull ``kappa`` the step bound needed."""

    eta: float
    kl: float
    ess: float
    n_samples: int
    converged: bool
    kl_step: float = 0.0
    kappa: float = 0.0


def gaussian_kl(mu_new: NDArray, cov_new: NDArray, mu_old: NDArray, cov_old: NDArray) -> NDArray[np.float64]:
    """``KL(N(mu_new_i, cov_new) || N(mu_old_i, cov_old))`` for each row ``i`` of the means (N, d)."""
    L_old = np.linalg.cholesky(cov_old)
    L_new = np.linalg.cholesky(cov_new)
    M = np.linalg.solve(L_old, L_new)
    diff = np.linalg.solve(L_old, (mu_old - mu_new).T)
    d = cov_new.shape[0]
    log_det = 2.0 * (np.sum(np.log(np.diag(L_old))) - np.sum(np.log(np.diag(L_new))))
    return 0.5 * (np.sum(M**2) + np.sum(diff**2, axis=0) - d + log_det)


class CREPS:
    """Contextual REPS over a linear-Gaussian policy ``N(W^T psi(s), Sigma)``.

    ``mean0`` (d,) is the initial mean at every context, ``cov0`` (d, d) the initial covariance,
    ``features`` maps contexts (N,) to (N, m) with a bias first column (``learner.features.RBF``).
    """

    def __init__(self, mean0: ArrayLike, cov0: ArrayLike, features: Callable[[ArrayLike], NDArray],
                 epsilon: float = 1.0, reuse: int = 0, prior_strength: float = 0.0, ridge: float = 1e-6,
                 min_std: ArrayLike | None = None, bound_step: bool = True,
                 kl_contexts: ArrayLike | None = None, context_ridge: float = 0.0,
                 context_shrinkage: str = "fixed", dual_context: bool = True, context_fit: str = "joint",
                 context_epsilon: float | None = None, context_alpha: float | None = None,
                 shared_weights: str = "episodic", context_test: str = "episodic",
                 context_open_std: float | None = None) -> None:
        mean0 = np.asarray(mean0, dtype=float)
        cov0 = np.asarray(cov0, dtype=float)
        d = mean0.shape[0]
        if mean0.ndim != 1 or not np.all(np.isfinite(mean0)):
            raise ValueError(f"mean0: expected a finite vector, got shape {mean0.shape}")
        if cov0.shape != (d, d) or not np.allclose(cov0, cov0.T) or np.linalg.eigvalsh(cov0).min() <= 0:
            raise ValueError(f"cov0: expected a symmetric positive-definite ({d}, {d}) matrix")
        if not epsilon > 0:
            raise ValueError(f"epsilon: expected a positive KL bound, got {epsilon!r}")
        if reuse < 0 or prior_strength < 0:
            raise ValueError(f"reuse, prior_strength: expected non-negative values, got {reuse}, {prior_strength}")
        self.features = features
        self.epsilon = float(epsilon)
        self.reuse = int(reuse)
        self.prior_strength = float(prior_strength)
        self.ridge = float(ridge)
        self.context_ridge = float(context_ridge)
        if context_shrinkage not in SHRINKAGES:
            raise ValueError(f"context_shrinkage: expected one of {list(SHRINKAGES)}, got {context_shrinkage!r}")
        self.context_shrinkage = context_shrinkage
        self.dual_context = bool(dual_context)
        if context_fit not in CONTEXT_FITS:
            raise ValueError(f"context_fit: expected one of {list(CONTEXT_FITS)}, got {context_fit!r}")
        self.context_fit = context_fit
        if context_fit == "residual" and not self.dual_context:
            raise ValueError(f"dual_context: context_fit 'residual' fits the context weights by the contextual dual; "
                             f"expected true with it, got {dual_context!r}")
        self.context_epsilon = self.epsilon if context_epsilon is None else float(context_epsilon)
        if not self.context_epsilon > 0:
            raise ValueError(f"context_epsilon: expected a positive KL bound, got {context_epsilon!r}")
        if context_alpha is not None and not (context_fit == "residual" and 0.0 < context_alpha < 1.0):
            raise ValueError(f"context_alpha: expected a test level in (0, 1) with context_fit 'residual', got "
                             f"{context_alpha!r} with {context_fit!r}")
        if context_alpha is not None and context_alpha < LEAST_CONTEXT_ALPHA:
            raise ValueError(f"context_alpha: expected a test level of at least {LEAST_CONTEXT_ALPHA:g} (the least "
                             f"p-value of the test's {PERMUTATIONS} permutations: a lower level never opens the context "
                             f"step), got {context_alpha!r}")
        self.context_alpha = None if context_alpha is None else float(context_alpha)
        if shared_weights not in SHARED_WEIGHTS:
            raise ValueError(f"shared_weights: expected one of {list(SHARED_WEIGHTS)}, got {shared_weights!r}")
        if shared_weights != "episodic" and context_fit != "residual":
            raise ValueError(f"shared_weights: weighs the context-free part of context_fit 'residual' only; expected "
                             f"'episodic' with {context_fit!r}, got {shared_weights!r}")
        self.shared_weights = shared_weights
        if not isinstance(context_test, str) or context_test not in CONTEXT_TESTS:
            raise ValueError(f"context_test: expected one of {list(CONTEXT_TESTS)}, got {context_test!r}")
        if context_test != "episodic" and context_alpha is None:
            raise ValueError(f"context_test: the statistic of the context_alpha test; expected 'episodic' without a "
                             f"test level, got {context_test!r}")
        self.context_test = context_test
        if context_open_std is not None and not (
                context_alpha is not None and isinstance(context_open_std, (int, float))
                and not isinstance(context_open_std, bool) and math.isfinite(context_open_std) and context_open_std > 0):
            raise ValueError(f"context_open_std: expected a positive standard deviation with a context test "
                             f"(context_alpha), got {context_open_std!r} with context_alpha {context_alpha!r}")
        if context_open_std is not None and not 0.0 < float(context_open_std) * float(context_open_std) < math.inf:
            raise ValueError(f"context_open_std: expected a standard deviation whose square (the floor of every "
                             f"eigenvalue) is a positive finite variance, got {context_open_std!r}")
        self.context_open_std = None if context_open_std is None else float(context_open_std)
        self.last_context_p = None  # the last update's context test p-value (context_alpha)
        self.context_open = context_alpha is None  # the context weights step (context_alpha: once shown)
        self.last_context_ridge = self.context_ridge  # the ridge the last update used
        self.bound_step = bool(bound_step)
        self.kl_psi = None if kl_contexts is None else np.atleast_2d(features(np.asarray(kl_contexts, dtype=float)))
        m = np.atleast_2d(features(np.zeros(1))).shape[1]
        self.W = np.zeros((m, d))
        self.W[0] = mean0
        self.cov = cov0.copy()
        self.min_var = (1e-3 * np.sqrt(np.diag(cov0)) if min_std is None else np.asarray(min_std, dtype=float)) ** 2
        self._history: deque = deque(maxlen=self.reuse + 1)
        self._unfitted = False  # a batch kept since the last fit (what fit needs)
        self._x0: NDArray | None = None
        self._x0_shared: NDArray | None = None  # the episodic dual's start (context_fit="residual")

    @property
    def dim(self) -> int:
        """Dimension of the parameter vector."""
        return int(self.W.shape[1])

    def _psi(self, contexts: ArrayLike) -> NDArray[np.float64]:
        return np.atleast_2d(self.features(np.atleast_1d(np.asarray(contexts, dtype=float))))

    def mean(self, context: ArrayLike) -> NDArray[np.float64]:
        """The policy's mean ``W^T psi(s)``: (d,) for a scalar context, (N, d) for N contexts."""
        psi = self._psi(context)
        out = psi @ self.W
        return out[0] if np.ndim(context) == 0 else out

    def sample(self, contexts: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """One parameter vector per context, (N, d)."""
        mu = self._psi(contexts) @ self.W
        L = np.linalg.cholesky(self.cov)
        return mu + rng.standard_normal(mu.shape) @ L.T

    def _log_density(self, psi: NDArray, params: NDArray, W: NDArray, cov: NDArray) -> NDArray:
        L = np.linalg.cholesky(cov)
        z = np.linalg.solve(L, (params - psi @ W).T)
        return -0.5 * np.sum(z**2, axis=0) - np.sum(np.log(np.diag(L)))

    def update(self, contexts: ArrayLike, params: ArrayLike, returns: ArrayLike) -> UpdateInfo:
        """Tell the learner a batch: contexts (N,), the parameters sampled for them (N, d), returns (N,);
        ``keep`` it, then ``fit``."""
        self.keep(contexts, params, returns)
        return self.fit()

    def keep(self, contexts: ArrayLike, params: ArrayLike, returns: ArrayLike) -> None:
        """Add a batch sampled from the current policy to the kept samples (the oldest beyond ``reuse``
        leaves); the policy moves at the next ``fit``. A wrong shape or a value that is not finite is a
        ValueError and keeps nothing. Two batches kept without a fit between are both the current
        policy's (with ``reuse`` 0 the second replaces the first)."""
        contexts = np.atleast_1d(np.asarray(contexts, dtype=float))
        if contexts.ndim != 1:
            raise ValueError(f"update: expected contexts (N,), one scalar context per sample, got shape {contexts.shape}")
        params = np.asarray(params, dtype=float).reshape(contexts.size, -1)
        returns = np.asarray(returns, dtype=float)
        if params.shape[1] != self.dim or returns.shape != contexts.shape:
            raise ValueError(f"update: expected params ({contexts.size}, {self.dim}) and returns ({contexts.size},), "
                             f"got {params.shape} and {returns.shape}")
        if not (np.all(np.isfinite(params)) and np.all(np.isfinite(returns))):
            raise ValueError("update: expected finite params and returns")
        self._history.append((self._psi(contexts), params, returns, self.W.copy(), self.cov.copy(), contexts.copy()))
        self._unfitted = True

    def fit(self) -> UpdateInfo:
        """One update of the policy from ``kept_samples`` (module docstring); a ValueError unless a batch
        was kept since the last fit (the importance weights take the newest batch's sampling policy for
        the current one, so a second fit of the same samples would weigh them as if drawn from it)."""
        if not self._unfitted:
            raise ValueError("fit: expected a batch kept since the last fit (keep the next batch first), got "
                             + ("none kept yet" if not self._history else "none since"))
        psi, theta, R, q = self.kept_samples()
        if self.context_fit == "residual" and psi.shape[1] > 1:
            sol, kappa, kl_step = self._residual_update(psi, theta, R, q)
        else:
            sol = self._dual(R, psi[:, 1:] if self.dual_context else psi[:, :0], q)
            kappa, kl_step = self._bounded_fit(psi, theta, sol.p, q)
        self._unfitted = False
        return UpdateInfo(eta=sol.eta, kl=sol.kl, ess=sol.ess, n_samples=int(R.size), converged=sol.converged,
                          kl_step=kl_step, kappa=kappa)

    def kept_batches(self) -> list[tuple[NDArray, NDArray, NDArray, NDArray | None]]:
        """The kept batches as told, oldest first: (features, params, returns, contexts); contexts None for
        a batch read from a checkpoint from before they were kept."""
        return [(h[0], h[1], h[2], h[5]) for h in self._history]

    def kept_samples(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """The kept batches' features ``psi`` (N, m), parameters (N, d), returns z-scored under their
        mixture importance weights ``q`` (N,), and ``q``: what an update fits."""
        psi = np.vstack([h[0] for h in self._history])
        theta = np.vstack([h[1] for h in self._history])
        R = np.concatenate([h[2] for h in self._history])
        q = self._mixture_weights(psi, theta)
        return psi, theta, (R - q @ R) / max(np.sqrt(q @ (R - q @ R) ** 2), 1e-12), q

    def _dual(self, R: NDArray, phi: NDArray, q: NDArray) -> DualSolution:
        """The dual over features ``phi``, started from the last update's solution when its size fits."""
        x0 = self._x0 if self._x0 is not None and self._x0.size == phi.shape[1] + 1 else None
        sol = solve_dual(R, self.epsilon, phi, q, x0)
        self._x0 = np.concatenate(([sol.eta], sol.vartheta))
        return sol

    def _mixture_weights(self, psi: NDArray, theta: NDArray) -> NDArray[np.float64]:
        """Self-normalised mixture importance weights of the kept samples (module docstring);
        uniform when only the current batch is kept."""
        sizes = np.array([h[1].shape[0] for h in self._history], dtype=float)
        log_each = np.stack([self._log_density(psi, theta, h[3], h[4]) for h in self._history])
        # the newest batch was sampled from the current policy: its row is pi_now
        log_q = log_each[-1] - logsumexp(log_each, axis=0, b=(sizes / sizes.sum())[:, None])
        q = np.exp(log_q - log_q.max())
        return q / q.sum()

    def _bounded_fit(self, psi: NDArray, theta: NDArray, p: NDArray, q: NDArray) -> tuple[float, float]:
        """Refit with the least extra pull that keeps ``KL_step <= epsilon`` (module docstring);
        returns ``(kappa, KL_step)`` and installs the new policy."""
        old_W, old_cov = self.W, self.cov
        if self.context_shrinkage == "loocv" and psi.shape[1] > 1:
            self.last_context_ridge = self._loocv_ridge(psi, theta, p, old_cov)
        at, weight = (psi, q) if self.kl_psi is None else (self.kl_psi, np.full(len(self.kl_psi), 1.0 / len(self.kl_psi)))
        old_mean = at @ old_W

        def step_kl(kappa: float) -> tuple[float, NDArray, NDArray]:
            W, cov = self._fit(psi, theta, p, q, kappa, old_W, old_cov)
            return float(weight @ gaussian_kl(at @ W, cov, old_mean, old_cov)), W, cov

        kappa, kl, (self.W, self.cov) = self._least_pull(step_kl)
        return kappa, kl

    def _least_pull(self, step_kl: Callable[[float], tuple], bound: float | None = None) -> tuple[float, float, tuple]:
        """The least pull ``kappa >= prior_strength`` whose fit ``step_kl(kappa) = (KL, *fit)`` keeps
        ``KL <= bound`` (``epsilon`` if None; bisection on ``log kappa``; ``prior_strength`` itself
        without ``bound_step``); returns ``(kappa, KL, fit)``."""
        bound = self.epsilon if bound is None else bound
        kappa = self.prior_strength
        kl, *fit = step_kl(kappa)
        if self.bound_step and kl > bound:
            lo, hi = np.log(max(kappa, 1e-3)), np.log(max(kappa, 1e-3)) + 1.0
            while step_kl(np.exp(hi))[0] > bound and hi < 30.0:
                lo, hi = hi, hi + 2.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if step_kl(np.exp(mid))[0] > bound else (lo, mid)
            kappa = float(np.exp(hi))
            kl, *fit = step_kl(kappa)
        return kappa, kl, tuple(fit)

    def _residual_update(self, psi: NDArray, theta: NDArray, R: NDArray, q: NDArray) -> tuple[DualSolution, float, float]:
        """``context_fit="residual"`` (module docstring): EREPS's step for the context-free part of the
        policy (``shared_weights="contextual"``: the same bounded step by the contextual dual's weights),
        then the context features' weights fitted to what it leaves; returns the contextual
        dual's solution, the shared step's ``kappa`` and the policy KL over the step's contexts."""
        episodic = solve_dual(R, self.epsilon, None, q, self._x0_shared)
        self._x0_shared = np.array([episodic.eta])
        phi = psi[:, 1:]
        contextual = self._dual(R, phi, q)
        at, weight = (psi, q) if self.kl_psi is None else (self.kl_psi, np.full(len(self.kl_psi), 1.0 / len(self.kl_psi)))
        phi_bar = weight @ at[:, 1:]  # the features' mean over the step's contexts: their weights then move no shared mean
        old_W, old_cov = self.W, self.cov
        old_D = old_W[1:]
        old_shared = old_W[:1] + phi_bar @ old_D
        centred = phi - phi_bar
        ones = np.ascontiguousarray(psi[:, :1])  # as EREPS's features: the same products to the last bit
        shared_theta = theta - centred @ old_D  # each sample as drawn around the old context-free mean

        shared_p = episodic.p if self.shared_weights == "episodic" else contextual.p

        def shared_kl(kappa: float) -> tuple[float, NDArray, NDArray]:
            W, cov = self._fit(ones, shared_theta, shared_p, q, kappa, old_shared, old_cov)
            return float(q @ gaussian_kl(ones @ W, cov, ones @ old_shared, old_cov)), W, cov

        kappa, _, (shared, cov) = self._least_pull(shared_kl)
        design = np.hstack((ones, centred))
        residual = theta - ones @ shared
        old_dev = np.vstack((np.zeros_like(old_shared), old_D))
        if self.context_shrinkage == "loocv":
            self.last_context_ridge = self._loocv_ridge(design, residual, contextual.p, cov)
        at_centred = at[:, 1:] - phi_bar
        L = np.linalg.cholesky(old_cov)  # the metric of KL(new || old): the two steps' KLs add up

        def deviation_kl(kappa_dev: float) -> tuple[float, NDArray]:
            D = self._fit(design, residual, contextual.p, q, kappa_dev, old_dev, cov)[0][1:]
            moved = np.linalg.solve(L, (at_centred @ (D - old_D)).T)
            return float(weight @ (0.5 * np.sum(moved**2, axis=0))), D

        if not self.context_open:
            deviations = np.linalg.solve(L, (theta - psi @ old_W).T).T
            if self.context_test == "halves":
                contexts = np.concatenate([h[5] for h in self._history])
                self.last_context_p = halves_test_p(contexts, deviations, R, q, self.epsilon)
            else:  # the episodic dual's weights: the contextual dual's match the features' mean (they depend on the contexts)
                self.last_context_p = context_test_p(centred, deviations, episodic.p)
            self.context_open = self.last_context_p <= self.context_alpha
            if self.context_open and self.context_open_std is not None:  # the test opens: search wide again (module docstring)
                eigval, eigvec = np.linalg.eigh(cov)
                cov = (eigvec * np.maximum(eigval, self.context_open_std**2)) @ eigvec.T
        D = self._least_pull(deviation_kl, self.context_epsilon)[2][0] if self.context_open else old_D
        new_W = np.vstack((shared - phi_bar @ D, D))
        kl_step = float(weight @ gaussian_kl(at @ new_W, cov, at @ old_W, old_cov))
        self.W, self.cov = new_W, cov
        return contextual, kappa, kl_step

    def _normal_matrix(self, psi: NDArray, weights: NDArray, context_ridge: float) -> NDArray:
        """``psi^T diag(weights) psi`` with the numerical ridge and the ridge on the context weights."""
        A = psi.T @ (weights[:, None] * psi)
        A += self.ridge * np.trace(A) / A.shape[0] * np.eye(A.shape[0])
        A[1:, 1:] += context_ridge * np.eye(A.shape[0] - 1)  # shrink the context's weights, not the bias
        return A

    def _loocv_ridge(self, psi: NDArray, theta: NDArray, p: NDArray, old_cov: NDArray) -> float:
        """The context ridge of ``SHRINKAGE_GRID`` whose weighted fit best predicts each sample left
        out: ``sum_i p_i |L^-1 (theta_i - mu_-i(s_i))|^2``, the leave-one-out residual of a linear
        smoother ``e_i / (1 - h_ii)``, ``L L^T`` the old covariance."""
        white = np.linalg.solve(np.linalg.cholesky(old_cov), theta.T).T
        best, best_score = float(SHRINKAGE_GRID[-1]), np.inf
        for ridge in SHRINKAGE_GRID:
            A_inv = np.linalg.inv(self._normal_matrix(psi, p, float(ridge)))
            leverage = p * np.einsum("ij,jk,ik->i", psi, A_inv, psi)
            residual = white - psi @ (A_inv @ (psi.T @ (p[:, None] * white)))
            held_out = residual / np.maximum(1.0 - leverage, 1e-6)[:, None]
            score = float(p @ np.sum(held_out**2, axis=1))
            if score < best_score:
                best, best_score = float(ridge), score
        return best

    def _fit(self, psi: NDArray, theta: NDArray, p: NDArray, q: NDArray, kappa: float, old_W: NDArray,
             old_cov: NDArray) -> tuple[NDArray, NDArray]:
        """Weighted (MAP) maximum-likelihood fit of ``W`` and ``Sigma`` (learning.md 1.4, 1.5), pulled
        toward ``(old_W, old_cov)`` with strength ``kappa``."""
        old_mean = psi @ old_W
        v = kappa * q  # pseudo-observations of the old policy at the samples' contexts
        ridge = self.last_context_ridge if self.context_shrinkage == "loocv" else self.context_ridge
        A = self._normal_matrix(psi, p + v, ridge)
        W = np.linalg.solve(A, psi.T @ (p[:, None] * theta + v[:, None] * old_mean))
        residual = theta - psi @ W
        shift = psi @ W - old_mean
        Z = max(1.0 - np.sum(p**2), 1e-3)
        cov = (residual.T @ (p[:, None] * residual) + kappa * old_cov + shift.T @ (v[:, None] * shift)) / (Z + kappa)
        cov = 0.5 * (cov + cov.T)
        eigval, eigvec = np.linalg.eigh(cov)
        floor = float(np.min(self.min_var))
        return W, (eigvec * np.maximum(eigval, floor)) @ eigvec.T

    def state_dict(self) -> dict:
        """Everything an exact resume needs (JSON-ready)."""
        return {"W": self.W.tolist(), "cov": self.cov.tolist(), "x0": None if self._x0 is None else self._x0.tolist(),
                "x0_shared": None if self._x0_shared is None else self._x0_shared.tolist(),
                "context_open": self.context_open,
                "history": [[h.tolist() for h in entry if h is not None] for entry in self._history]}

    def load_state_dict(self, state: dict) -> None:
        """Restore ``state_dict``'s state, checked first against this learner's ``m`` features and
        ``d`` parameters: every array finite and of its shape, every covariance positive definite,
        at most ``reuse + 1`` kept batches. A ValueError naming the field (``W``, ``history[2].cov``),
        its value cut short and what was expected otherwise; nothing is changed then. A batch of a
        checkpoint from before the kept contexts (five entries) is read without them, unless the
        ``halves`` test needs them."""
        m, d = self.W.shape
        missing = [key for key in ("W", "cov", "x0", "history") if key not in state]
        if missing:
            raise ValueError(f"{missing[0]}: missing (expected the keys W, cov, x0, history)")
        W = checked_array(state["W"], "W", (m, d))
        cov = checked_covariance(state["cov"], "cov", d)
        x0 = None if state["x0"] is None else checked_array(state["x0"], "x0", (m,))
        x0_shared = state.get("x0_shared")  # absent in checkpoints from before context_fit
        x0_shared = None if x0_shared is None else checked_array(x0_shared, "x0_shared", (1,))
        history = state["history"]
        if not isinstance(history, list) or len(history) > self.reuse + 1:
            raise ValueError(f"history: expected a list of at most {self.reuse + 1} batches (reuse + 1), "
                             f"got {history!r:.60}")
        batches = []
        for i, entry in enumerate(history):
            if not isinstance(entry, list) or len(entry) not in (5, 6):
                raise ValueError(f"history[{i}]: expected batches of (features, params, returns, W, cov, contexts), got "
                                 f"{len(entry) if isinstance(entry, list) else entry!r:.40} entries per batch (a "
                                 "checkpoint of an earlier civic?); start it in another --out")
            if len(entry) == 5 and self.context_test == "halves":
                raise ValueError(f"history[{i}]: a batch without its contexts (a checkpoint from before they were kept); "
                                 f"expected (features, params, returns, W, cov, contexts) for context_test 'halves'")
            psi = checked_array(entry[0], f"history[{i}].features", (None, m))
            n = psi.shape[0]
            contexts = checked_array(entry[5], f"history[{i}].contexts", (n,)) if len(entry) == 6 else None
            if contexts is not None and not np.allclose(self._psi(contexts), psi, rtol=1e-12, atol=1e-12):
                raise ValueError(f"history[{i}].contexts: expected the contexts of the batch's features, got "
                                 f"{contexts.tolist()!r:.60}")
            batches.append((psi, checked_array(entry[1], f"history[{i}].params", (n, d)),
                            checked_array(entry[2], f"history[{i}].returns", (n,)),
                            checked_array(entry[3], f"history[{i}].W", (m, d)),
                            checked_covariance(entry[4], f"history[{i}].cov", d), contexts))
        if "context_open" not in state and self.context_alpha is not None:  # a tested learner always writes it
            raise ValueError(f"context_open: missing (expected true or false: whether the context test at "
                             f"{self.context_alpha:g} has opened the context step)")
        context_open = state.get("context_open", True)  # absent before context_alpha: the step was always open
        if not isinstance(context_open, bool):
            raise ValueError(f"context_open: expected true or false, got {context_open!r:.40}")
        context_open = context_open or self.context_alpha is None  # no test: always open
        self.W, self.cov, self._x0, self._x0_shared, self.context_open = W, cov, x0, x0_shared, context_open
        self._history.clear()
        self._history.extend(batches)
        self._unfitted = False  # a checkpoint's kept batches were fitted before it was written


def context_test_p(features: NDArray, deviations: NDArray, weights: NDArray) -> float:
    """The permutation p-value of ``context_alpha`` (module docstring): ``features`` (n, k),
    ``deviations`` (n, d), ``weights`` (n,) summing to one. The deviations are taken in units of
    their largest (the p-value is scale free: squared, 1e200 would overflow and 1e-200 vanish), and
    a statistic that is not a number is as extreme as any shuffle's (p 1: no evidence)."""
    n = len(weights)
    largest = float(np.max(np.abs(deviations), initial=0.0))
    if math.isfinite(largest) and largest > 0:
        deviations = deviations / largest
    X = features[permutation_order(n)]  # (1 + PERMUTATIONS, n, k): the contexts' own order first
    X = X - np.einsum("i,bik->bk", weights, X)[:, None, :]
    y = deviations - weights @ deviations
    A = np.einsum("bik,i,bil->bkl", X, weights, X)
    A += (1e-9 * np.trace(A, axis1=1, axis2=2) + 1e-12)[:, None, None] * np.eye(X.shape[2])
    b = np.einsum("bik,i,id->bkd", X, weights, y)
    explained = np.einsum("bkd,bkd->b", np.linalg.solve(A, b), b)
    return permutation_p_value(explained)


def episodic_weights(returns: NDArray, q: NDArray, epsilon: float) -> NDArray:
    """The episodic REPS dual's sample weights for each row of ``returns`` (B, n) and base weights ``q``
    (B, n; zero outside the row's samples): ``q exp(R / eta)`` with ``KL(p || q) = epsilon``, ``eta`` by
    bisection on its logarithm (learning.md 1.2, without context features)."""
    log_q = np.log(np.maximum(q, 1e-300))
    lo, hi = np.full(len(returns), -12.0), np.full(len(returns), 8.0)

    def weights(log_eta: NDArray) -> NDArray:
        log_p = np.where(q > 0, log_q + returns / np.exp(log_eta)[:, None], -np.inf)
        p = np.exp(log_p - log_p.max(axis=1, keepdims=True))
        return p / p.sum(axis=1, keepdims=True)

    for _ in range(60):
        mid = 0.5 * (lo + hi)
        p = weights(mid)
        kl = np.sum(np.where(p > 0, p * (np.log(np.maximum(p, 1e-300)) - log_q), 0.0), axis=1)
        lo, hi = np.where(kl > epsilon, mid, lo), np.where(kl > epsilon, hi, mid)
    return weights(hi)


def halves_test_p(contexts: NDArray, deviations: NDArray, returns: NDArray, q: NDArray, epsilon: float) -> float:
    """The permutation p-value of ``context_test="halves"`` (module docstring): ``contexts`` (n,),
    ``deviations`` (n, d), ``returns`` (n,) z-scored, ``q`` (n,) the samples' importance weights."""
    s = contexts[permutation_order(len(returns))]
    low = s <= np.median(contexts)
    means = []
    for half in (low, ~low):
        w = np.where(half, q, 0.0)
        w /= w.sum(axis=1, keepdims=True)
        centre = np.sum(w * returns, axis=1, keepdims=True)
        spread = np.sqrt(np.sum(w * (returns - centre) ** 2, axis=1, keepdims=True))
        z_scored = np.where(half, (returns - centre) / np.maximum(spread, 1e-12), 0.0)
        means.append(episodic_weights(z_scored, w, epsilon) @ deviations)
    return permutation_p_value(np.sum((means[0] - means[1]) ** 2, axis=1))


def permutation_order(n: int) -> NDArray[np.int64]:
    """The identity and ``PERMUTATIONS`` shuffles of ``n`` samples, (1 + PERMUTATIONS, n): a fixed
    stream, so a test on a batch is a function of the batch."""
    rng = np.random.default_rng(0)
    return np.vstack([np.arange(n)] + [rng.permutation(n) for _ in range(PERMUTATIONS)])


def permutation_p_value(statistics: NDArray) -> float:
    """The share of the orders of ``permutation_order`` (the data's own first) whose statistic is at
    least the data's; a statistic that is not a number is not below any (p 1)."""
    return float((1 + np.sum(~(statistics[1:] < statistics[0]))) / len(statistics))


def checked_array(value: object, field: str, shape: tuple[int | None, ...]) -> NDArray[np.float64]:
    """``value`` as a finite float array of ``shape`` (None: any positive length); a ValueError
    naming ``field``, the value (cut short) and the expected shape otherwise."""
    try:
        raw = np.asarray(value, dtype=object)  # numbers only: not "1.0", not true
        numbers = all(type(x) in (int, float) or isinstance(x, np.floating | np.integer) for x in raw.ravel())
        array = raw.astype(float) if numbers else None
    except (TypeError, ValueError):
        array = None
    fits = (array is not None and array.ndim == len(shape)
            and all(n > 0 if want is None else n == want for n, want in zip(array.shape, shape)))
    if not fits or not np.all(np.isfinite(array)):
        free = iter("mnpq")
        want = "(" + ", ".join(next(free) if n is None else str(n) for n in shape) + ("," if len(shape) == 1 else "") + ")"
        got = ("not an array of numbers" if array is None else f"shape {array.shape}" if not fits
               else f"shape {array.shape} with non-finite entries")
        raise ValueError(f"{field}: expected a finite {want} array, got {got}: {value!r:.60}")
    return array


def checked_covariance(value: object, field: str, d: int) -> NDArray[np.float64]:
    """``value`` as a finite symmetric positive-definite (d, d) matrix (``checked_array``'s errors)."""
    cov = checked_array(value, field, (d, d))
    try:  # entries near the float limit overflow the sum to inf, where eigvalsh does not converge
        with np.errstate(over="ignore"):
            positive = np.allclose(cov, cov.T) and np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() > 0
    except np.linalg.LinAlgError:
        positive = False
    if not positive:
        raise ValueError(f"{field}: expected a symmetric positive-definite ({d}, {d}) matrix, got {value!r:.60}")
    return cov


def _bias_only(contexts: ArrayLike) -> NDArray[np.float64]:
    return np.ones((np.atleast_1d(contexts).size, 1))


class EREPS(CREPS):
    """Episodic REPS: one Gaussian ``N(mu, Sigma)`` for every context (the context-blind baseline)."""

    def __init__(self, mean0: ArrayLike, cov0: ArrayLike, epsilon: float = 1.0, **options) -> None:
        super().__init__(mean0, cov0, _bias_only, epsilon=epsilon, **options)

    def sample(self, contexts: ArrayLike | int | None, rng: np.random.Generator) -> NDArray[np.float64]:
        """``contexts`` (ignored but for their count), an int count, or None for one sample."""
        n = 1 if contexts is None else int(contexts) if np.ndim(contexts) == 0 else np.asarray(contexts).size
        return super().sample(np.zeros(n), rng)

    def mean(self, context: ArrayLike | None = None) -> NDArray[np.float64]:
        """The policy's mean (the same for every context)."""
        return self.W[0].copy() if context is None or np.ndim(context) == 0 else np.tile(self.W[0], (np.size(context), 1))

    def keep(self, contexts: ArrayLike | None, params: ArrayLike, returns: ArrayLike) -> None:
        """Keep a batch (``CREPS.keep``; ``update`` is keep then fit); ``contexts`` do not enter the update
        (they are kept with the batch, as the log holds them) and may be None (kept as zeros)."""
        returns = np.asarray(returns, dtype=float)
        super().keep(np.zeros(returns.size) if contexts is None else contexts, params, returns)
