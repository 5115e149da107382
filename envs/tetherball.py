"""Planar tetherball (§2.9.1, Fig 2.5), top view."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from hireps_jax.task import EpisodicTask


@dataclasses.dataclass(frozen=True)
class PlanarTetherball(EpisodicTask):
    """Planar tetherball (§2.9.1, Fig 2.5): one 2-D impulse winds the ball round a pole.

    Top view, unit mass. The ball starts at rest at (s, 0); the rope's ceiling
    anchor projects to A = (0, anchor_y), slightly in front of the ball, and the
    rope (rest length `rope_length`) is slack there. Once stretched beyond its rest
    length it pulls towards A like a spring (stiffness k, damping c on the stretch
    rate). The pole, a disc of radius `pole_radius` at (0, pole_y), stands on the
    line from the ball to the target at (0, target_y) behind it; the ball bounces
    off it (normal velocity reflected with restitution `restitution`). The action
    is the impulse (F_x, F_y) (= initial velocity); the reward is
    -min_t |p(t) - target|², so R > -1 means the ball passed within 1 of the target.

    A straight strike hits the pole (R ≈ -(target_y - pole_y - pole_radius)²);
    a strike with a sideways component gives the ball angular momentum about A,
    the rope catches it and swings it round the pole on the left or the right.
    (A ball starting right below A would have no angular momentum about A for any
    impulse; the offset is what lets the rope turn a sideways strike into a swing.)
    Context: s ~ U[-context_range, context_range] if `contextual`, else s = 0.

    Defaults: anchor (0, 1), rope 3.5, k = 50, c = 1, pole radius 0.5 at (0, 3),
    target (0, 5), restitution 0.5, 500 steps of 0.01 (5 s), context range ±0.25.
    The target lies 4 from A, just beyond the rope's rest length, so only strikes
    hard enough to stretch the rope reach it. The action box, F_x ∈ [-10, 10] and
    F_y ∈ [0, 15] (strikes towards the pole), is for initial policies and mode
    counting. Without context, (±2.6, 9.9) hit the target (R ≈ -1e-4); a weaker
    ridge of R > -1 runs from (±0.55, 3) to (±1.3, 8); any (0, F_y) scores -6.25.
    """

    contextual: bool = True
    context_range: float = 0.25
    anchor_y: float = 1.0
    rope_length: float = 3.5
    stiffness: float = 50.0
    damping: float = 1.0
    pole_y: float = 3.0
    pole_radius: float = 0.5
    target_y: float = 5.0
    restitution: float = 0.5
    dt: float = 0.01
    n_steps: int = 500
    impulse_low: tuple[float, float] = (-10.0, 0.0)
    impulse_high: tuple[float, float] = (10.0, 15.0)
    context_dim: int = dataclasses.field(default=1, init=False)
    action_dim: int = dataclasses.field(default=2, init=False)

    def __post_init__(self):
        object.__setattr__(self, "context_dim", 1 if self.contextual else 0)

    @property
    def action_low(self) -> tuple[float, ...]:
        return tuple(self.impulse_low)

    @property
    def action_high(self) -> tuple[float, ...]:
        return tuple(self.impulse_high)

    @property
    def context_low(self) -> tuple[float, ...]:
        return (-self.context_range,) * self.context_dim

    @property
    def context_high(self) -> tuple[float, ...]:
        return (self.context_range,) * self.context_dim

    def sample_context(self, key, task_state):
        del task_state
        return jax.random.uniform(
            key, (self.context_dim,), minval=-self.context_range, maxval=self.context_range
        )

    def simulate(self, context: jax.Array, action: jax.Array) -> jax.Array:
        """Ball positions, shape (n_steps + 1, 2) (semi-implicit Euler, `lax.scan`)."""
        x0 = context[0] if self.contextual else 0.0
        p0 = jnp.zeros(2, action.dtype).at[0].set(x0)
        anchor = jnp.array([0.0, self.anchor_y])
        pole = jnp.array([0.0, self.pole_y])

        def step(carry, _):
            p, v = carry
            d = p - anchor
            r = jnp.linalg.norm(d)
            u = d / jnp.maximum(r, 1e-6)
            stretch = r - self.rope_length
            taut = stretch > 0.0
            force = jnp.where(taut, -(self.stiffness * stretch + self.damping * jnp.dot(v, u)), 0.0) * u
            v = v + self.dt * force
            p = p + self.dt * v
            # Pole contact: push out to the surface, reflect the inward normal velocity.
            q = p - pole
            dist = jnp.linalg.norm(q)
            n = q / jnp.maximum(dist, 1e-6)
            hit = dist < self.pole_radius
            vn = jnp.dot(v, n)
            v = jnp.where(hit & (vn < 0), v - (1.0 + self.restitution) * vn * n, v)
            p = jnp.where(hit, pole + self.pole_radius * n, p)
            return (p, v), p

        _, ps = jax.lax.scan(step, (p0, action), None, length=self.n_steps)
        return jnp.concatenate([p0[None], ps])

    def reward(self, key, task_state, context, action, iteration):
        del key, task_state, iteration
        ps = self.simulate(context, action)
        target = jnp.array([0.0, self.target_y])
        return -jnp.min(jnp.sum((ps - target) ** 2, axis=-1))


def count_modes(
    context_means: jax.Array,
    action_means: jax.Array,
    mean_rewards: jax.Array,
    active: jax.Array,
    low: jax.Array,
    high: jax.Array,
    n_partitions: int = 5,
    threshold: float = -1.0,
) -> jax.Array:
    """Number of modes as counted in §2.9.1 (Fig 2.5d).

    Each dimension of the joint state-action box [low, high] is divided into
    `n_partitions` equal parts; a cell of this grid counts once if it holds the
    (context-mean, action-mean) of at least one active sub-policy whose mean
    reward exceeds `threshold`. Points outside the box go to the edge cells.

    Args:
      context_means: (O, context_dim) (context_dim may be 0);
      action_means: (O, action_dim); mean_rewards, active: (O,);
      low, high: (context_dim + action_dim,), contexts first, e.g.
        task.context_low + task.action_low.
    Returns:
      int32 scalar.
    """
    points = jnp.concatenate([context_means, action_means], axis=-1)
    low, high = jnp.asarray(low), jnp.asarray(high)
    cell = jnp.floor((points - low) / (high - low) * n_partitions)
    cell = jnp.clip(cell, 0, n_partitions - 1).astype(jnp.int32)
    good = active & (mean_rewards > threshold)
    same = jnp.all(cell[:, None, :] == cell[None, :, :], axis=-1)  # (O, O)
    earlier = jnp.tril(jnp.ones_like(same), k=-1)  # j < i
    duplicate = jnp.any(same & earlier & good[None, :], axis=1)
    return jnp.sum(good & ~duplicate).astype(jnp.int32)
