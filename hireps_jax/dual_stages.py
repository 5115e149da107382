"""The time-indexed HiREPS dual (eq. A.26) and its weights (eq. 2.21).

K' decision stages k = 1..K' (the K policy stages, plus the final-state stage
K+1 when the final reward is given as r_{K+1}(s_{K+1})), each with its own
(η_k, ξ_k, θ_k), minimised jointly:

    g = θ_1ᵀφ̂_1 + Σ_k [ η_k ε + ξ_k κ̃_k
          + η_k log 1/N Σ_{i,o} p̃_{iko}^{1+ξ_k/η_k} exp(δ_{ik} / η_k) ],
    δ_{ik} = r_{ik} + θ_{k+1}ᵀφ(s_{i,k+1}) - θ_kᵀφ(s_{ik})        (θ_{K'+1} ≡ 0)

E[V_{k+1}(s')] is the value of the observed successor (sample-based model,
§2.8.3); θ_1ᵀφ̂_1 matches the initial-state features (2.20). The stage
problems are `dual.DualProblem`s stacked on a leading stage axis with
`phi_next` = φ(s_{k+1}); each stage term is `dual.dual_value`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax import dual


class StagedProblem(NamedTuple):
    """`stages`: a DualProblem whose fields carry a leading stage axis (K',), with
    phi_next (K', N, dv) the successor features (zeros for the last stage);
    `phi_init` (dv,): φ̂_1, the mean features of the initial states."""

    stages: dual.DualProblem
    phi_init: jax.Array


def staged_value(problem: StagedProblem, eta, xi, theta):
    """g(η_{1:K'}, ξ_{1:K'}, θ_{1:K'}) of eq. A.26; η, ξ (K',), θ (K', dv)."""
    theta_next = jnp.concatenate([theta[1:], jnp.zeros_like(theta[:1])])
    terms = jax.vmap(dual.dual_value)(problem.stages, eta, xi, theta, theta_next)
    return problem.phi_init @ theta[0] + jnp.sum(terms)


def _standardise(problem: StagedProblem):
    """Shift each stage's rewards to mean 0 (cancels in that stage's weights) and
    divide all by one scale, the std of the summed return, so that η, ξ, θ of all
    stages scale together."""
    st = problem.stages
    m = st.mask
    n = jnp.sum(m, axis=1)
    mean = jnp.sum(st.rewards * m, axis=1) / n
    centred = jnp.where(m, st.rewards - mean[:, None], 0.0)
    total = jnp.sum(centred, axis=0)
    valid = jnp.all(m, axis=0)
    nt = jnp.maximum(jnp.sum(valid), 1)
    std = jnp.sqrt(jnp.sum(jnp.where(valid, total, 0.0) ** 2) / nt)
    spread = jnp.max(jnp.abs(centred))
    scale = jnp.where(std > 1e-12, std, jnp.where(spread > 1e-12, spread, 1.0))
    return problem._replace(stages=st._replace(rewards=centred / scale)), scale


def solve(
    problem: StagedProblem,
    solver: str = "newton",
    maxiter: int = 300,
    tol: float = 1e-5,
    entropy: bool = True,
    l2: float = 1e-3,
) -> dual.DualSolution:
    """Minimise A.26 jointly over all stages; weights of eq. 2.21 per stage.

    `l2`: ridge (l2/2)‖θ‖² in standardised reward units (see `dual.solve`); the
    time-indexed dual with a sample-based model needs it: without it, N = 20
    episodes and 5 value features per stage drove η_1 → 0 and ‖θ‖ → 90 in 5000
    L-BFGS steps, while l2 = 1e-3 converges in ~600 with KL = ε per stage.

    Returns a `dual.DualSolution` with a leading stage axis on log_weights
    (K', N, O, normalised per stage), eta, xi, theta, kl, entropy, kappa and
    entropy_fallback; value, iterations and converged are scalars.

    Each stage's entropy bound is first raised to what its KL bound allows
    (`dual._feasible_kappa`). The minimiser starts each η_k at the KL-only
    temperature of the stage's return-to-go (a stage whose rewards vary little
    needs an η_k orders of magnitude below the others'). If the joint solve fails, every stage falls back
    to KL-bounded weights on its standardised return-to-go Σ_{j≥k} r_j (η_k by
    bisection, θ = 0, no entropy bound; `entropy_fallback` set on all stages).
    """
    if solver not in dual.MINIMISERS:
        raise ValueError(f"unknown dual solver {solver!r}; allowed: {sorted(dual.MINIMISERS)}")
    std, scale = _standardise(problem)
    st = std.stages
    k, dv = st.phi.shape[0], st.phi.shape[2]
    if entropy:
        kappa = jax.vmap(dual._feasible_kappa)(st)
    else:
        kappa = jnp.full((k,), jnp.inf, jnp.float32)
    st = st._replace(kappa=kappa)
    std = std._replace(stages=st)
    on = jnp.isfinite(kappa)

    def value(eta, xi, theta):
        return staged_value(std, eta, xi, theta) + 0.5 * l2 * jnp.sum(theta**2)

    # the KL-only temperatures of each stage's return-to-go: the fallback below, and
    # a start for η of the same scale
    to_go = jnp.flip(jnp.cumsum(jnp.flip(st.rewards, 0), axis=0), 0)
    gains = jnp.broadcast_to(to_go[..., None], st.valid.shape)
    log_eta0, log_w0, kl0 = jax.vmap(dual._bisect_eta)(st, gains)
    (eta, xi, theta), iterations, converged = dual.MINIMISERS[solver](
        value, k, dv, on, maxiter, tol, st.rewards.dtype, eta0=jnp.exp(log_eta0)
    )
    xi = jnp.where(on, xi, 0.0)
    theta_next = jnp.concatenate([theta[1:], jnp.zeros_like(theta[:1])])
    log_w, kl, ent, finite = jax.vmap(dual.measures)(st, eta, xi, theta, theta_next)
    met = jax.vmap(dual._constraints_met)(st, kl, ent, eta, xi)
    grad_theta = jax.grad(staged_value, argnums=3)(std, eta, xi, theta) + l2 * theta
    matched = dual._matched(grad_theta, st.phi, st.mask)
    converged = (converged | (jnp.all(met) & matched)) & jnp.all(finite)

    # fallback: per-stage REPS on the return-to-go, no value function, no entropy bound
    fallback = ~converged
    log_w = jnp.where(fallback, log_w0, log_w)
    eta = jnp.where(fallback, jnp.exp(log_eta0), eta)
    xi = jnp.where(fallback, 0.0, xi)
    theta = jnp.where(fallback, 0.0, theta)
    kl = jnp.where(fallback, kl0, kl)
    ent = jnp.where(
        fallback, -jnp.sum(jnp.where(st.valid, jnp.exp(log_w0) * st.log_resp, 0.0), axis=(1, 2)), ent
    )
    converged = jnp.where(fallback, jnp.all(kl0 <= st.epsilon + 1e-3), converged)
    unscaled = std._replace(stages=st._replace(rewards=problem.stages.rewards))
    return dual.DualSolution(
        log_weights=log_w,
        eta=eta * scale,
        xi=xi * scale,
        theta=theta * scale,
        value=staged_value(unscaled, eta * scale, xi * scale, theta * scale),
        kl=kl,
        entropy=ent,
        iterations=iterations,
        converged=converged,
        kappa=jnp.where(fallback, jnp.inf, kappa),
        entropy_fallback=jnp.broadcast_to(fallback, (k,)),
    )
