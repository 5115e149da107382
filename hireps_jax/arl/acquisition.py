"""Acquisition functions (§4.5.4) and the sample-based query loop (§4.3.1).

Conventions (σ is the predictive std of a rating, β inside, as `gp.predict` gives it):
- the incumbent f(o*) is the largest posterior mean μ over the rated outcomes (the
  ratings themselves are noisy), and ξ is added to it: PI = Φ((μ - f* - ξ)/σ),
  EI = (μ - f* - ξ) Φ(M) + σ φ(M), M = (μ - f* - ξ)/σ (ξ = 0.01 as Hoffman et al.);
- GP-UCB = μ + √(ν γ_n) σ with γ_n = 2 log(n^{d/2+2} π² / (3δ)) (Srinivas et al.),
  n the number of ratings so far (at least 1), d = dim(o), ν = 1, δ = 0.1;
- GP-Hedge (Hoffman et al. 2011): PI, EI and UCB each nominate their maximiser;
  nominee j is taken with probability softmax(η g)_j, and after the rating only the
  chosen function's gain grows, g_j += μ(o_j)/θ0 (the thesis' update), μ under the
  updated model: gains in units of the GP's signal std θ0 (the rating scale), so that
  η = 1 keeps the choice random rather than an argmax of ratings near 1000.

The query loop of one policy-search iteration (§4.3.1): the candidates are the observed
outcomes (optionally only the latest `history`), rated ones included. Repeat: the
candidate maximising u is nominated; if it is already rated, stop (sparse sampling); if
σ(o)/√β ≤ λ, stop; else the rater rates it, the GP is conditioned on the new rating
(hyperparameters fixed; the caller refits them after the loop, Table 4.1) and the
search goes on, at most `max_queries` times and never beyond the GP's capacity (a full
`GPData` asks no more: a rating it could not hold would be lost). `query_loop` runs it
under jit with a rater (key, outcome, Query) -> rating: a pure function (the programmed
expert) or a host callback that asks a person only when `Query.asked` (the web page of
`arl.web`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.stats import norm

from hireps_jax.arl import gp

FUNCTIONS = ("pi", "ei", "ucb", "hedge")
PORTFOLIO = ("pi", "ei", "ucb")  # GP-Hedge's


class Candidates(NamedTuple):
    """Observed outcomes the reward learner may query, padded: x [H, d], mask [H]
    (observed and within the history limit), rated [H] (the expert rated it)."""

    x: jax.Array
    mask: jax.Array
    rated: jax.Array


class Query(NamedTuple):
    """What a rater is told besides the outcome: the candidate's index, whether the
    rating is asked for (the loop also calls the rater when it stops; the rating is
    then discarded) and the number of ratings the GP holds (this query's index)."""

    index: jax.Array
    asked: jax.Array
    count: jax.Array


class QueryResult(NamedTuple):
    data: gp.GPData
    rated: jax.Array  # [H] the candidates' rated flags after the loop
    queries: jax.Array  # () ratings asked for in this loop
    gains: jax.Array  # [3] GP-Hedge gains after the loop


@dataclasses.dataclass(frozen=True)
class Acquisition:
    """A generic acquisition function with the query rules of §4.3.1 (static)."""

    name: str = "pi"
    xi: float = 0.01  # PI / EI exploration offset
    lam: float = 1.1  # query only if σ/√β > λ (thesis' PI: 1.1)
    nu: float = 1.0  # GP-UCB
    delta: float = 0.1  # GP-UCB
    hedge_eta: float = 1.0  # GP-Hedge soft-max temperature
    sparse: bool = True  # stop when the maximiser is already rated
    max_queries: int = 20  # per policy-search iteration

    def __post_init__(self):
        if self.name not in FUNCTIONS:
            raise ValueError(f"acquisition function must be one of {FUNCTIONS}, got {self.name!r}")
        if self.lam < 0 or self.max_queries < 1:
            raise ValueError("lam must be >= 0 and max_queries >= 1")


def incumbent(post: gp.GPPosterior):
    """f(o*): the largest posterior mean over the rated outcomes (-inf with none)."""
    mu, _ = gp.predict(post, post.data.x, noise=False)
    return jnp.max(jnp.where(post.data.mask, mu, -jnp.inf))


def probability_of_improvement(mu, sigma, best, xi):
    return norm.cdf((mu - best - xi) / sigma)


def expected_improvement(mu, sigma, best, xi):
    imp = mu - best - xi
    m = imp / sigma
    return jnp.where(sigma > 0, imp * norm.cdf(m) + sigma * norm.pdf(m), 0.0)


def ucb_scale(n, d: int, nu: float = 1.0, delta: float = 0.1):
    """√(ν γ_n), γ_n = 2 log(n^{d/2+2} π² / (3δ)) (Srinivas et al. 2010)."""
    n = jnp.maximum(n, 1).astype(jnp.float32)
    gamma = 2.0 * ((d / 2.0 + 2.0) * jnp.log(n) + math.log(math.pi ** 2 / (3.0 * delta)))
    return jnp.sqrt(nu * gamma)


def upper_confidence_bound(mu, sigma, n, d: int, nu: float = 1.0, delta: float = 0.1):
    return mu + ucb_scale(n, d, nu, delta) * sigma


def utilities(acq: Acquisition, post: gp.GPPosterior, xs):
    """u(o) of PI, EI and UCB [3, m] at outcomes xs, and (μ, σ)."""
    mu, var = gp.predict(post, xs)
    sigma = jnp.sqrt(var)
    best = incumbent(post)
    best = jnp.where(jnp.isfinite(best), best, -jnp.inf)
    n = jnp.sum(post.data.mask)
    u = jnp.stack([
        jnp.where(jnp.isfinite(best), probability_of_improvement(mu, sigma, best, acq.xi), 1.0),
        jnp.where(jnp.isfinite(best), expected_improvement(mu, sigma, best, acq.xi), sigma),
        upper_confidence_bound(mu, sigma, n, xs.shape[1], acq.nu, acq.delta),
    ])
    return u, mu, sigma


def select(acq: Acquisition, key, post: gp.GPPosterior, cands: Candidates, gains):
    """One step of the query loop -> (candidate index, query it?, portfolio member j)."""
    u, _, sigma = utilities(acq, post, cands.x)
    u = jnp.where(cands.mask[None, :], u, -jnp.inf)
    nominees = jnp.argmax(u, axis=1)  # [3]
    if acq.name == "hedge":
        j = jax.random.categorical(key, acq.hedge_eta * gains)
    else:
        j = jnp.int32(PORTFOLIO.index(acq.name))
    i = nominees[j]
    ok = cands.mask[i] & (sigma[i] / jnp.sqrt(post.params.noise) > acq.lam)
    if acq.sparse:
        ok = ok & ~cands.rated[i]
    return i, ok, j


def query_loop(key, select_fn: Callable, params: gp.GPParams, data: gp.GPData, cands: Candidates,
               rater: Callable, max_queries: int, gains=None) -> QueryResult:
    """The query loop of one iteration under jit: `select_fn(key, post, cands, gains)`
    -> (i, query?, j) (`select` with an `Acquisition`, or `epd.select`), `rater(key, x,
    Query)` -> rating. GP-Hedge's gains (zeros if not given) grow by μ(o_j)/θ0 of each query."""
    gains = jnp.zeros(len(PORTFOLIO), data.y.dtype) if gains is None else gains

    def cond(c):
        return c[-1]

    def body(c):
        data, rated, n, gains, key, _ = c
        key, k_sel, k_rate = jax.random.split(key, 3)
        post = gp.condition(params, data)
        i, ok, j = select_fn(k_sel, post, cands._replace(rated=rated), gains)
        ok = ok & (n < max_queries) & ~jnp.all(data.mask)  # a full GP asks no more
        x = cands.x[i]
        y = rater(k_rate, x, Query(i, ok, jnp.sum(data.mask)))
        new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), gp.add(data, x, y), data)
        mu_j, _ = gp.predict(gp.condition(params, new), x[None], noise=False)
        gains = jnp.where(ok, gains.at[j].add(mu_j[0] / jnp.exp(params.log_signal)), gains)
        return new, rated.at[i].set(rated[i] | ok), n + ok, gains, key, ok

    init = (data, cands.rated, jnp.int32(0), gains, key, jnp.bool_(True))
    data, rated, n, gains, _, _ = jax.lax.while_loop(cond, body, init)
    return QueryResult(data, rated, n, gains)
