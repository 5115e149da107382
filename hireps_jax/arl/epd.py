"""Expected Policy Divergence (§4.4, eqs. 4.3-4.6): how much a rating of outcome o would
change the next policy update.

For the samples ω_i of the current iteration (outcomes x_i) the policy learner turns
rewards into sample weights, γ = f(r) (`weights_fn`: REPS / HiREPS give eq. 2.16,
`reps_weights`). The baseline γ̃ = f(μ(x)) uses the current GP mean. A hypothetical
rating R of candidate o changes the GP mean everywhere, in closed form (one added
observation with noise β):
    μ*(x) = μ(x) + Cov(x, o) (R - μ(o)) / (Var(o) + β),
and γ* = f(μ*(x)). EPD(o) = E_R[Σ_i γ*_i log(γ*_i / γ̃_i)] (the KL of eq. 4.6 in weight
space), the expectation over R ~ N(μ(o), σ²(o)) taken by (`EPD.mode`):
- "sigma": the sigma points μ ± s without μ (its γ* is γ̃, KL 0: the mean rating
  changes no mean, §4.4.1), averaged;
- "ucb": R = μ + s; "lcb": R = μ - s (one evaluation each);
- "draws": `draws` random R = μ + s ε, ε ~ N(0, 1).
s = σ(o) - √β with the human-noise correction (`noise_correction`, §4.4.1; σ includes β,
so s ≥ 0 is the spread of the latent reward), else σ(o). All candidates and all R run
in one vmapped evaluation of `weights_fn`. The query rule (eq. 4.4): query the maximiser
if EPD ≥ κ; no sparse-sampling, λ or history rule (§4.4: EPD needs none), rated outcomes
stay candidates.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from hireps_jax.arl import gp
from hireps_jax.arl.acquisition import Candidates

MODES = ("sigma", "ucb", "lcb", "draws")


@dataclasses.dataclass(frozen=True)
class EPD:
    """Expected Policy Divergence and its query threshold κ (static)."""

    kappa: float = 0.02  # thesis: 0.02 (five-link reaching), 0.001 (pendulum)
    mode: str = "sigma"
    draws: int = 10
    noise_correction: bool = True
    max_queries: int = 20

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"EPD mode must be one of {MODES}, got {self.mode!r}")
        if self.kappa < 0 or self.draws < 1 or self.max_queries < 1:
            raise ValueError("EPD needs kappa >= 0, draws >= 1 and max_queries >= 1")


def hypothetical_ratings(cfg: EPD, key, mu, sigma, noise):
    """R values [C, K] per candidate (module docstring)."""
    s = jnp.maximum(sigma - jnp.sqrt(noise), 0.0) if cfg.noise_correction else sigma
    if cfg.mode == "sigma":
        return jnp.stack([mu + s, mu - s], axis=1)
    if cfg.mode == "ucb":
        return (mu + s)[:, None]
    if cfg.mode == "lcb":
        return (mu - s)[:, None]
    return mu[:, None] + s[:, None] * jax.random.normal(key, (mu.shape[0], cfg.draws), mu.dtype)


def means_after_rating(post: gp.GPPosterior, sample_x, cand_x, ratings):
    """μ*(x_i) [C, K, N] after one rating R = ratings[c, k] of candidate c."""
    mu_s, _ = gp.predict(post, sample_x, noise=False)
    mu_c, var_c = gp.predict(post, cand_x)  # Var(o) + β
    return _shifted_means(post, sample_x, cand_x, ratings, mu_s, mu_c, var_c)


def _shifted_means(post, sample_x, cand_x, ratings, mu_s, mu_c, var_c):
    gain = gp.posterior_cov(post, sample_x, cand_x) / var_c[None, :]  # [N, C]
    return mu_s + (ratings - mu_c[:, None])[:, :, None] * gain.T[:, None, :]


def kl_weights(p, q):
    """Σ p log(p/q) of two weight vectors (0 log 0 = 0), eq. 4.6."""
    return jnp.sum(jnp.where(p > 0, p * (jnp.log(jnp.where(p > 0, p, 1.0)) - jnp.log(jnp.where(p > 0, q, 1.0))), 0.0))


def divergence(cfg: EPD, key, post: gp.GPPosterior, cand_x, sample_x, weights_fn: Callable):
    """EPD(o) [C] of every candidate, and the baseline weights γ̃."""
    mu_s, _ = gp.predict(post, sample_x, noise=False)
    base = weights_fn(mu_s)
    mu_c, var_c = gp.predict(post, cand_x)
    ratings = hypothetical_ratings(cfg, key, mu_c, jnp.sqrt(var_c), post.params.noise)
    after = _shifted_means(post, sample_x, cand_x, ratings, mu_s, mu_c, var_c)  # [C, K, N]
    w = jax.vmap(jax.vmap(weights_fn))(after)
    kl = jax.vmap(jax.vmap(kl_weights, (0, None)), (0, None))(w, base)  # [C, K]
    return jnp.mean(kl, axis=1), base


def select(cfg: EPD, sample_x, weights_fn: Callable):
    """The `select_fn` of `acquisition.query_loop` for EPD: (i, EPD_i ≥ κ, 0)."""

    def fn(key, post: gp.GPPosterior, cands: Candidates, gains):
        value, _ = divergence(cfg, key, post, cands.x, sample_x, weights_fn)
        value = jnp.where(cands.mask, value, -jnp.inf)
        i = jnp.argmax(value)
        return i, cands.mask[i] & (value[i] >= cfg.kappa), jnp.int32(0)

    return fn


def reps_weights(learner, policy, buffer, hp):
    """f(r) of an engine HiREPS / REPS learner: the flattened sample weights (eq. 2.16)
    of `buffer`'s samples (e.g. `HiREPS.buffered`) under `policy` with rewards r
    [buffer size] (`HiREPS.weights`)."""

    def fn(rewards):
        w, _ = learner.weights(policy, buffer._replace(rewards=jnp.where(buffer.valid, rewards, 0.0)), hp)
        return w.reshape(-1)

    return fn
