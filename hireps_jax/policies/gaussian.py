"""Linear-Gaussian sub-policies N(a | μ + F s, Σ) with full covariance (§2.8.1).

Functions act on one option; vmap over the option axis for all of them.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular


def mean(mu, gain, s):
    """μ + F s for one context s (ds,) -> (da,)."""
    return mu + gain @ s


def logpdf(mu, gain, cov, s, a):
    """log N(a | μ + F s, Σ) for one sample."""
    chol = jnp.linalg.cholesky(cov)
    return _logpdf_chol(mu + gain @ s, chol, a)


def _logpdf_chol(m, chol, a):
    z = solve_triangular(chol, a - m, lower=True)
    d = a.shape[-1]
    half_logdet = jnp.sum(jnp.log(jnp.diagonal(chol)))
    return -0.5 * jnp.dot(z, z) - half_logdet - 0.5 * d * jnp.log(2 * jnp.pi)


def logpdf_batch(mu, gain, cov, contexts, actions):
    """log N(a_i | μ + F s_i, Σ) for all N samples of one option -> (N,)."""
    chol = jnp.linalg.cholesky(cov)
    means = mu[None, :] + contexts @ gain.T
    z = solve_triangular(chol, (actions - means).T, lower=True)  # one solve, N right-hand sides
    d = actions.shape[-1]
    half_logdet = jnp.sum(jnp.log(jnp.diagonal(chol)))
    return -0.5 * jnp.sum(z**2, axis=0) - half_logdet - 0.5 * d * jnp.log(2 * jnp.pi)


REL_FLOOR = 1e-5  # relative floor: condition number ≲ 1e5, so float32 Cholesky stays finite
RIDGE_RETRY = 1e-3  # relative ridge of the second solve of `weighted_fit` (condition ≲ 1e3)


def weighted_fit(contexts, actions, weights, prior, cov_prior, cov_floor, ridge=1e-6):
    """Weighted maximum-likelihood fit of one sub-policy (eq. 2.7 with weights w_{i,o}).

    Weighted least squares for [μ, F] on the design [1, s], and the weighted
    residual covariance. Two safeguards keep Σ full rank when the effective
    number of samples is below the action dimension (§2.8.4): a prior blend
    Σ = (n_eff Σ_ML + ν Σ_old) / (n_eff + ν), with n_eff = (Σw)² / Σw² the Kish
    effective sample size and ν = `cov_prior`, and a floor (`cov_floor` +
    REL_FLOOR · tr Σ / d)·I, which keeps Σ well-conditioned in float32. If the
    Gram matrix of the weighted design is too ill-conditioned for float32 Cholesky
    (weight on fewer samples than 1 + ds), the regression is solved again with the
    ridge RIDGE_RETRY. An option whose weights are all zero, or whose fit is still
    not finite, keeps its old parameters.

    Args:
      contexts: (N, ds); actions: (N, da); weights: (N,) non-negative.
      prior: (mu, gain, cov) of the old sub-policy.
    Returns:
      (mu, gain, cov).
    """
    mu_old, gain_old, cov_old = prior
    total = jnp.sum(weights)
    usable = total > 1e-30
    w = weights / jnp.where(usable, total, 1.0)
    n, ds = contexts.shape
    design = jnp.concatenate([jnp.ones((n, 1), contexts.dtype), contexts], axis=1)
    gram = design.T @ (w[:, None] * design)
    scale = jnp.maximum(jnp.trace(gram) / (ds + 1), 1e-12)
    rhs = design.T @ (w[:, None] * actions)

    def solve(r):
        g = gram + r * scale * jnp.diag(jnp.ones(ds + 1).at[0].set(0.0)) + 1e-12 * jnp.eye(ds + 1)
        return cho_solve((jnp.linalg.cholesky(g), True), rhs)

    # weight on fewer samples than the design has columns leaves the Gram matrix
    # singular up to the ridge, and float32 Cholesky can then return NaN: solve again
    # with a ridge that keeps the condition number within float32
    coef = solve(ridge)
    coef = jnp.where(jnp.all(jnp.isfinite(coef)), coef, solve(RIDGE_RETRY))
    mu, gain = coef[0], coef[1:].T
    resid = actions - design @ coef
    cov_ml = resid.T @ (w[:, None] * resid)
    n_eff = 1.0 / jnp.maximum(jnp.sum(w**2), 1e-30)
    cov = (n_eff * cov_ml + cov_prior * cov_old) / (n_eff + cov_prior)
    d = cov.shape[0]
    floor = cov_floor + REL_FLOOR * jnp.trace(cov) / d
    cov = 0.5 * (cov + cov.T) + floor * jnp.eye(d, dtype=cov.dtype)
    usable = usable & jnp.all(jnp.isfinite(coef)) & jnp.all(jnp.isfinite(cov))
    keep = lambda new, old: jnp.where(usable, new, old)  # noqa: E731
    return keep(mu, mu_old), keep(gain, gain_old), keep(cov, cov_old)
