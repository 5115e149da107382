"""Soft-max gating π(o|s) ∝ exp(φ_G(s)ᵀ β_o) over the active options (§2.8.1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

_NEG = -1e30


def log_probs(beta, phi, active):
    """log π(o|s) for one context's gating features phi (dg,) -> (O,); -inf if inactive."""
    logits = beta @ phi
    logits = jnp.where(active, logits, _NEG)
    return jnp.where(active, jax.nn.log_softmax(logits), -jnp.inf)


def weighted_fit(beta0, phi, weights, active, l2=1e-4, iters=30, constant_only=False):
    """Weighted multinomial logistic regression for the gating (§2.8.1, §2.8.6).

    Maximises Σ_i Σ_o w_{i,o} log π(o|s_i; β) - l2/2 ||β||², i.e. the weighted
    ML estimate of the gating under the HiREPS weight matrix w_{i,o} (eq. 2.16),
    which carries the responsibilities p̃(o|s,a)^{1+ξ/η}. With only a constant
    gating feature (`constant_only`, static) the optimum is closed form,
    π(o) ∝ Σ_i w_{i,o}; otherwise a
    fixed number of L-BFGS steps warm-started at `beta0` (jittable, vmappable).

    Args:
      beta0: (O, dg) previous parameters; phi: (N, dg) gating features;
      weights: (N, O) non-negative, summing to one; active: (O,) bool.
    """
    weights = jnp.where(active[None, :], weights, 0.0)
    if constant_only:
        mass = jnp.sum(weights, axis=0)
        logp = jnp.log(jnp.maximum(mass / jnp.maximum(jnp.sum(mass), 1e-30), 1e-30))
        return jnp.where(active, logp, 0.0)[:, None]

    def loss(beta):
        lp = jax.vmap(log_probs, in_axes=(None, 0, None))(beta, phi, active)
        lp = jnp.where(active[None, :], lp, 0.0)
        return -jnp.sum(weights * lp) + 0.5 * l2 * jnp.sum(beta**2)

    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    def body(_, carry):
        beta, state = carry
        value, grad = value_and_grad(beta, state=state)
        updates, state = opt.update(grad, state, beta, value=value, grad=grad, value_fn=loss)
        return optax.apply_updates(beta, updates), state

    beta, _ = jax.lax.fori_loop(0, iters, body, (beta0, opt.init(beta0)))
    return jnp.where(active[:, None], beta, beta0)
