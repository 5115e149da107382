"""Bayesian Policy Gradient (Ghavamzadeh & Engel 2007), the second policy learner of §4.6.1
(Fig 4.9: "BPG models the gradient of the policy using a GP and uses the natural
gradient in the policy update").

The policy is the episodic search distribution π(ω; θ) = N(μ, diag σ²) with
θ = (μ, log σ). The gradient of the expected return, ∇η(θ) = ∫ R(ω) ∇π(ω; θ) dω, is a
Bayesian quadrature estimate: BPG's Model 2 puts a GP prior on R with the Fisher kernel

    k(ω, ω') = u(ω)ᵀ G⁻¹ u(ω'),   u = ∇_θ log π(ω; θ),   G = E[u uᵀ] = diag(1/σ², 2),

under which the posterior of ∇η given the returns y of M episodes is Gaussian with mean
and covariance

    E[∇η | D] = U α,   α = (K + σ_n² I)⁻¹ y,   K = Uᵀ G⁻¹ U,   U = [u(ω_1) ... u(ω_M)],
    Cov[∇η | D] = G - U (K + σ_n² I)⁻¹ Uᵀ.

The update follows the natural gradient g̃ = G⁻¹ E[∇η | D] with the step that moves the
policy by a KL of ε to second order, θ ← θ + √(2ε / g̃ᵀ G g̃) g̃.

Our choices where neither the thesis nor the paper fixes them: the returns are
standardised per iteration (zero mean, unit sd: Model 2's zero-mean prior, and σ_n² = 1
relative to them), σ is floored at `min_std`. Hyperparameters (`hp`): `epsilon` (KL of a
step), `init_std`.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp


class BPGState(NamedTuple):
    mean: jax.Array  # (action_dim,)
    log_std: jax.Array  # (action_dim,)


@dataclasses.dataclass(frozen=True)
class BPG:
    """Bayesian Policy Gradient with the Fisher kernel and natural-gradient steps; the
    context is ignored.

    `info` from `tell`: `std` (action_dim,), `step_size` (their root mean square), `kl`
    (the step's exact KL(π_new ‖ π_old), ≈ ε), `grad_sd` (the posterior sd of the
    gradient along the step, relative to its mean: how sure the GP is of the direction).
    """

    action_dim: int
    init_mean: tuple[float, ...] = ()
    noise: float = 1.0  # σ_n² relative to the standardised returns
    min_std: float = 1e-3

    def __post_init__(self):
        if self.init_mean and len(self.init_mean) != self.action_dim:
            raise ValueError(f"init_mean has length {len(self.init_mean)}, action_dim is {self.action_dim}")

    def hyperparameters(self) -> dict[str, float]:
        return {"epsilon": 0.1, "init_std": 1.0}

    def init(self, key, hp) -> BPGState:
        del key
        mean = jnp.asarray(self.init_mean or (0.0,) * self.action_dim, jnp.float32)
        return BPGState(mean, jnp.full(self.action_dim, jnp.log(hp["init_std"]), mean.dtype))

    def ask(self, key, state, contexts, hp):
        del hp
        eps = jax.random.normal(key, (contexts.shape[0], self.action_dim), state.mean.dtype)
        return state.mean + jnp.exp(state.log_std) * eps, ()

    def gradient(self, state, actions, rewards) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The posterior mean and covariance of ∇η (Model 2, Fisher kernel) and the
        Fisher information's diagonal G, all in θ = (μ, log σ)."""
        var = jnp.exp(2 * state.log_std)
        dev = actions - state.mean
        scores = jnp.concatenate([dev / var, dev**2 / var - 1.0], -1)  # U: (M, 2 da)
        fisher = jnp.concatenate([1.0 / var, jnp.full_like(var, 2.0)])
        y = rewards - jnp.mean(rewards)
        y = y / jnp.maximum(jnp.std(y), jnp.finfo(y.dtype).tiny)
        gram = (scores / fisher) @ scores.T + self.noise * jnp.eye(len(y), dtype=y.dtype)
        chol = jax.scipy.linalg.cho_factor(gram, lower=True)
        mean = scores.T @ jax.scipy.linalg.cho_solve(chol, y)
        cov = jnp.diag(fisher) - scores.T @ jax.scipy.linalg.cho_solve(chol, scores)
        return mean, cov, fisher

    def tell(self, state, contexts, actions, aux, rewards, hp):
        del contexts, aux
        grad, cov, fisher = self.gradient(state, actions, rewards)
        natural = grad / fisher
        quad = jnp.sum(natural * fisher * natural)
        step = jnp.where(quad > 0, jnp.sqrt(2 * hp["epsilon"] / jnp.where(quad > 0, quad, 1.0)), 0.0) * natural
        da = self.action_dim
        mean = state.mean + step[:da]
        log_std = jnp.maximum(state.log_std + step[da:], jnp.log(self.min_std))
        new = BPGState(mean, log_std)
        std = jnp.exp(log_std)
        direction = natural / jnp.sqrt(jnp.maximum(jnp.sum(natural**2), jnp.finfo(natural.dtype).tiny))
        along_mean = direction @ grad
        along_sd = jnp.sqrt(jnp.maximum(direction @ cov @ direction, 0.0))
        info = {"std": std, "step_size": jnp.sqrt(jnp.mean(std**2)), "kl": _kl(new, state),
                "grad_sd": along_sd / jnp.maximum(jnp.abs(along_mean), jnp.finfo(grad.dtype).tiny)}
        return new, info

    def mean_action(self, state, contexts):
        return jnp.broadcast_to(state.mean, (contexts.shape[0], self.action_dim))


def _kl(p: BPGState, q: BPGState) -> jax.Array:
    """KL(p ‖ q) of two diagonal Gaussians."""
    vp, vq = jnp.exp(2 * p.log_std), jnp.exp(2 * q.log_std)
    return 0.5 * jnp.sum(vp / vq + (p.mean - q.mean) ** 2 / vq - 1.0 + 2 * (q.log_std - p.log_std))
