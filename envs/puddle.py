"""Continuous puddle world (§2.9.1, Fig 2.3)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from hireps_jax.dmp import DMP
from hireps_jax.task import EpisodicTask

# Puddles as capsules (segment end points, radius), Sutton-style.
PUDDLES = (
    ((0.5, 0.35), (0.5, 0.6), 0.1),
)


def _capsule_depth(p: jax.Array, a, b, radius) -> jax.Array:
    """How far p lies inside the capsule around segment ab (0 outside)."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    ab = b - a
    u = jnp.clip(jnp.dot(p - a, ab) / jnp.dot(ab, ab), 0.0, 1.0)
    return jnp.maximum(radius - jnp.linalg.norm(p - (a + u * ab)), 0.0)


@dataclasses.dataclass(frozen=True)
class PuddleWorld(EpisodicTask):
    """Puddle world with a 2-D DMP path (§2.9.1, Fig 2.3); action = the 5 y-weights.

    The path is a 2-D DMP (5 basis functions per dimension, 100 steps, T ≈ 1)
    from start (0, 0.5) to end (1, 0.5). Its x dimension proceeds at constant
    velocity 1/T (x weights fixed at 0, start and goal velocity 1/T, so x(t) = t/T
    exactly); the action a ∈ R⁵ sets the y weights (scaling below).

    Reward: R = -(path length) - puddle_weight · (1/T) ∫ depth(p(t)) dt, where the
    depth is how far the point lies inside a puddle (Sutton, 1996); the length
    includes the closing segment to the end point. One puddle,
    the capsule around (0.5, 0.35)-(0.5, 0.6) with radius 0.1 (y ∈ [0.25, 0.7] at
    x = 0.5), sits on the straight line start → end: the straight path scores
    ≈ -1.99. It can be passed above, a ≈ (0.86, 3.11, 3.12, 1.0, -1.06) with
    R ≈ -1.09, or, slightly worse since the puddle reaches 0.05 further down,
    below, a ≈ (-1.09, -3.94, -3.8, -1.01, 1.19) with R ≈ -1.14. The average of
    the two leads through the puddle (R ≈ -1.99), so averaging over the modes is
    penalised. The y weights are w_i = weight_scale · αβ · a_i / c_i (c_i the
    basis centre in phase), so a_i / 10 is roughly the y offset that basis i adds
    near its centre; actions live in [-10, 10]⁵.
    """

    n_basis: int = 5
    n_steps: int = 100
    weight_scale: float = 0.1
    puddle_weight: float = 100.0
    bound: float = 10.0
    context_dim: int = dataclasses.field(default=0, init=False)
    action_dim: int = dataclasses.field(default=5, init=False)

    def __post_init__(self):
        object.__setattr__(self, "action_dim", self.n_basis)

    @property
    def action_low(self) -> tuple[float, ...]:
        return (-self.bound,) * self.n_basis

    @property
    def action_high(self) -> tuple[float, ...]:
        return (self.bound,) * self.n_basis

    @property
    def dmp(self) -> DMP:
        return DMP(n_basis=self.n_basis, n_steps=self.n_steps, dt=1.0 / self.n_steps)

    def path(self, action: jax.Array) -> jax.Array:
        """The (n_steps, 2) path of an action."""
        dmp = self.dmp
        v = 1.0 / dmp.duration
        c, _ = dmp.centres()
        y_weights = self.weight_scale * dmp.alpha * dmp.beta * action / c
        weights = jnp.stack([jnp.zeros_like(action), y_weights])
        start, end = jnp.array([0.0, 0.5]), jnp.array([1.0, 0.5])
        pos, _, _ = dmp.rollout(weights, start, jnp.array([v, 0.0]), end, jnp.array([v, 0.0]))
        return pos

    def reward_terms(self, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(path length, puddle penalty); the length includes the closing
        segment to the fixed end point, so missing it is never a shortcut."""
        path = self.path(action)
        closed = jnp.concatenate([path, jnp.array([[1.0, 0.5]])])
        length = jnp.sum(jnp.linalg.norm(jnp.diff(closed, axis=0), axis=-1))
        return length, self.puddle_penalty(path)

    def puddle_penalty(self, path: jax.Array) -> jax.Array:
        depth = sum(
            jax.vmap(lambda p, a=a, b=b, r=r: _capsule_depth(p, a, b, r))(path)
            for a, b, r in PUDDLES
        )
        return self.puddle_weight * jnp.mean(depth)

    def reward(self, key, task_state, context, action, iteration):
        del key, task_state, context, iteration
        length, penalty = self.reward_terms(action)
        return -length - penalty
