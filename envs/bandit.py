"""Bandit tasks: the bi-modal illustration of §2.4 (Fig 2.2) and a quadratic
test bed with a known optimum."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hireps_jax.task import EpisodicTask


@dataclasses.dataclass(frozen=True)
class BimodalBandit(EpisodicTask):
    """Bi-modal 2-D bandit of §2.4, Fig 2.2: r(a) = -min_i (a - g_i)ᵀ Σ_r (a - g_i).

    The goals g_1 = (1.5, 1.5) and g_2 = (-1.5, -1.5) lie on the diagonal, 4.2
    apart, so an initial Gaussian at the origin with standard deviation ~2 covers
    both and a single Gaussian fitted to its good samples lands between them at
    r ≈ -4.5. Σ_r = diag(sigma_r) (identity by default). Actions live in [-4, 4]².
    """

    goal1: tuple[float, float] = (1.5, 1.5)
    goal2: tuple[float, float] = (-1.5, -1.5)
    sigma_r: tuple[float, float] = (1.0, 1.0)
    bound: float = 4.0
    context_dim: int = dataclasses.field(default=0, init=False)
    action_dim: int = dataclasses.field(default=2, init=False)

    @property
    def action_low(self) -> tuple[float, ...]:
        return (-self.bound,) * 2

    @property
    def action_high(self) -> tuple[float, ...]:
        return (self.bound,) * 2

    def reward(self, key, task_state, context, action, iteration):
        del key, task_state, context, iteration
        goals = jnp.array([self.goal1, self.goal2])
        diff = action[None, :] - goals
        return -jnp.min(jnp.sum(diff**2 * jnp.asarray(self.sigma_r), axis=-1))


@dataclasses.dataclass(frozen=True)
class QuadraticBandit(EpisodicTask):
    """Contextual quadratic bandit r(s, a) = -|a - a*(s)|², a*(s) = b + A s.

    A (action_dim × context_dim, entries ~ N(0, 0.5²)) and b (~ N(0, 0.5²)) are
    fixed by `seed`; contexts are uniform in [-1, 1]^context_dim and actions
    live in [-3, 3]^action_dim. The optimum reward is 0. For tests and benchmarks.
    """

    action_dim: int = 2
    context_dim: int = 0
    seed: int = 0

    def _coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(self.seed)
        a = 0.5 * rng.standard_normal((self.action_dim, self.context_dim))
        b = 0.5 * rng.standard_normal(self.action_dim)
        return a.astype(np.float32), b.astype(np.float32)

    def optimum(self, context: jax.Array) -> jax.Array:
        """a*(s) for a context of shape (context_dim,)."""
        a, b = self._coefficients()
        return jnp.asarray(b) + jnp.asarray(a) @ context

    @property
    def action_low(self) -> tuple[float, ...]:
        return (-3.0,) * self.action_dim

    @property
    def action_high(self) -> tuple[float, ...]:
        return (3.0,) * self.action_dim

    @property
    def context_low(self) -> tuple[float, ...]:
        return (-1.0,) * self.context_dim

    @property
    def context_high(self) -> tuple[float, ...]:
        return (1.0,) * self.context_dim

    def sample_context(self, key, task_state):
        del task_state
        return jax.random.uniform(key, (self.context_dim,), minval=-1.0, maxval=1.0)

    def reward(self, key, task_state, context, action, iteration):
        del key, task_state, iteration
        return -jnp.sum((action - self.optimum(context)) ** 2)
