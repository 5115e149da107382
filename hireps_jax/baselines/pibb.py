"""PI^BB: policy improvement with black-box optimisation.

Stulp, F. and Sigaud, O. (2013). Robot skill learning: from reinforcement
learning to evolution strategies. Paladyn, Journal of Behavioral Robotics,
4(1):49-61. PI^BB with covariance matrix adaptation, as in that paper; it is a
context-free baseline of §2.9.2.

Each iteration, with costs S_k = -R_k:

    theta_k ~ N(mu, Sigma),                                  k = 1..N
    P_k     = exp(-h (S_k - min_l S_l) / (max_l S_l - min_l S_l)),  normalised
              so that sum_k P_k = 1 (all P_k = 1/N when the costs are equal)
    mu'     = sum_k P_k theta_k
    Sigma'  = sum_k P_k (theta_k - mu)(theta_k - mu)^T      (old mean mu)

and the eigenvalues of Sigma' are floored at `min_var` so that exploration never
collapses.

Hyperparameters (`hp`): `init_std` (Sigma_0 = init_std^2 I), `h` (eliteness,
10 in the paper), `min_var` (eigenvalue floor of Sigma).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp


class PIBBState(NamedTuple):
    mean: jax.Array  # (action_dim,)
    cov: jax.Array  # (action_dim, action_dim)


@dataclasses.dataclass(frozen=True)
class PIBB:
    """PI^BB as a `Learner`; the context is ignored.

    Attributes:
      action_dim: size of the action vector being optimised.
      init_mean: initial mean, a tuple of length action_dim (empty: zeros).

    `info` from `tell`: `std` (action_dim,), the marginal standard deviations
    sqrt(diag Sigma'), `step_size`, their root mean square, and `ess`, the
    effective sample size 1 / sum_k P_k^2 of the weights.
    """

    action_dim: int
    init_mean: tuple[float, ...] = ()

    def __post_init__(self):
        if self.init_mean and len(self.init_mean) != self.action_dim:
            raise ValueError(f"init_mean has length {len(self.init_mean)}, action_dim is {self.action_dim}")

    def hyperparameters(self) -> dict[str, float]:
        return {"init_std": 0.5, "h": 10.0, "min_var": 1e-6}

    def init(self, key, hp):
        del key
        mean = jnp.asarray(self.init_mean or (0.0,) * self.action_dim, float)
        var = jnp.asarray(hp["init_std"], float) ** 2
        return PIBBState(mean, var * jnp.eye(self.action_dim))

    def ask(self, key, state, contexts, hp):
        del hp
        eps = jax.random.normal(key, (contexts.shape[0], self.action_dim))
        # with eigenvalues floored at min_var far below the largest, float32 Cholesky of
        # the rebuilt Σ can fail (NaN): then a symmetric root from its eigenvectors
        chol = jnp.linalg.cholesky(state.cov)
        eigval, eigvec = jnp.linalg.eigh(state.cov)
        root = jnp.where(jnp.all(jnp.isfinite(chol)), chol, eigvec * jnp.sqrt(jnp.maximum(eigval, 0.0)))
        return state.mean + eps @ root.T, ()

    def tell(self, state, contexts, actions, aux, rewards, hp):
        del contexts, aux
        costs = -rewards
        span = jnp.max(costs) - jnp.min(costs)
        scaled = jnp.where(span > 0, (costs - jnp.min(costs)) / jnp.where(span > 0, span, 1.0), 0.0)
        weights = jax.nn.softmax(-hp["h"] * scaled)

        mean = weights @ actions
        dev = actions - state.mean
        cov = (weights[:, None] * dev).T @ dev
        eigval, eigvec = jnp.linalg.eigh(0.5 * (cov + cov.T))
        cov = (eigvec * jnp.maximum(eigval, hp["min_var"])) @ eigvec.T

        std = jnp.sqrt(jnp.diag(cov))
        info = {"step_size": jnp.sqrt(jnp.mean(std**2)), "std": std, "ess": 1.0 / jnp.sum(weights**2)}
        return PIBBState(mean, cov), info

    def mean_action(self, state, contexts):
        return jnp.broadcast_to(state.mean, (contexts.shape[0], self.action_dim))
