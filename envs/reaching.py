"""Planar 3-link reaching through task-space via points (§2.9.2, Figs 2.9-2.11)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from hireps_jax.dmp import DMP
from hireps_jax.task import EpisodicTask

# Via points (task space) per via time; column 0 = upper path, column 1 = lower.
VIA_TIMES = (40, 100)
VIA_POINTS = (
    ((2.0, 1.5), (2.0, -1.5)),  # t = 40
    ((0.0, 2.5), (0.0, -2.5)),  # t = 100
)
UPPER, LOWER = 0, 1


def joint_positions(q: jax.Array, link_lengths: jax.Array) -> jax.Array:
    """Planar forward kinematics: base and link end points, (n_links + 1, 2)."""
    angles = jnp.cumsum(q, axis=-1)
    steps = jnp.asarray(link_lengths)[:, None] * jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)
    return jnp.concatenate([jnp.zeros_like(steps[..., :1, :]), jnp.cumsum(steps, axis=-2)], axis=-2)


def end_effector(q: jax.Array, link_lengths: jax.Array) -> jax.Array:
    """End-effector position(s), (..., 2), for joint angles (..., n_links)."""
    angles = jnp.cumsum(q, axis=-1)
    return jnp.stack(
        [jnp.sum(link_lengths * jnp.cos(angles), -1), jnp.sum(link_lengths * jnp.sin(angles), -1)],
        axis=-1,
    )


@dataclasses.dataclass(frozen=True)
class PlanarReaching(EpisodicTask):
    """3-link planar arm reaching via points (§2.9.2, Figs 2.9-2.11).

    Links of length 1 on a base at the origin; start configuration q0 = 0 (arm
    stretched along +x, end effector at (3, 0)). Each joint follows a DMP (§2.8.5,
    2 basis functions, 100 steps of 0.01 s) from rest at q0 to rest at its goal
    angle. The 9-D action holds, per joint j, its 2 shape parameters and its goal
    angle g_j: a = (a_11, a_12, g_1, a_21, a_22, g_2, a_31, a_32, g_3). The goal is
    learned because the last via point (t = 100) is where the DMP ends. The DMP
    weights are w_ji = αβ · a_ji / c_i (c_i the basis centre in phase), so a_ji is
    roughly the joint offset in radians that basis i adds near its centre.

    Via points: at t = 40 upper (2, 1.5) or lower (2, -1.5); at t = 100 upper
    (0, 2.5) or lower (0, -2.5): the arm sweeps up or down. Reward:
    R = -via_weight Σ_k min_j |x_ee(t_k) - v_kj|² - acc_weight Σ_t |q̈_t|² dt.
    If `block_at` is set, from that iteration on one path's via points (chosen by
    `init(key)`: upper or lower with probability 1/2) no longer count, so only the
    other path's via points reward the arm.

    The zero action (arm stays put) scores -18.5. Good actions, found by a
    cross-entropy search: upper (-0.43, 0.86, 0.62, -0.13, 0.16, 0.55, -0.05,
    -0.55, 1.06), R ≈ -0.030, and lower (0.49, -0.68, -0.62, 0.13, 0.03, -0.74,
    -0.04, 0.01, -0.77), R ≈ -0.039; their average scores -18.4. Actions live in
    [-3, 3] (shape) and [-π, π] (goal angle).
    """

    block_at: int | None = None
    via_weight: float = 1.0
    acc_weight: float = 1e-5
    goal_bound: float = 3.14159
    weight_bound: float = 3.0
    context_dim: int = dataclasses.field(default=0, init=False)
    action_dim: int = dataclasses.field(default=9, init=False)

    n_links = 3
    n_basis = 2
    n_steps = 100
    link_lengths = (1.0, 1.0, 1.0)

    @property
    def action_low(self) -> tuple[float, ...]:
        return (-self.weight_bound, -self.weight_bound, -self.goal_bound) * self.n_links

    @property
    def action_high(self) -> tuple[float, ...]:
        return (self.weight_bound, self.weight_bound, self.goal_bound) * self.n_links

    @property
    def dmp(self) -> DMP:
        return DMP(n_basis=self.n_basis, n_steps=self.n_steps + 1, dt=1.0 / self.n_steps)

    def init(self, key):
        """Which path gets blocked: UPPER (0) or LOWER (1)."""
        return {"blocked": jax.random.bernoulli(key).astype(jnp.int32)}

    def joint_trajectory(self, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Joint angles and accelerations, each (n_steps + 1, 3); row t = time step t."""
        dmp = self.dmp
        a = action.reshape(self.n_links, self.n_basis + 1)
        weights = dmp.offset_weights(a[:, : self.n_basis])
        zeros = jnp.zeros(self.n_links, action.dtype)
        q, _, qdd = dmp.rollout(weights, zeros, zeros, a[:, self.n_basis], zeros)
        return q, qdd

    def via_cost(self, ee: jax.Array, task_state, iteration) -> jax.Array:
        """Σ_k min_j |x_ee(t_k) - v_kj|² over the enabled via points."""
        vias = jnp.asarray(VIA_POINTS)  # (n_times, 2 paths, 2)
        d2 = jnp.sum((ee[jnp.asarray(VIA_TIMES), None, :] - vias) ** 2, axis=-1)
        if self.block_at is not None:
            blocked = (jnp.arange(2) == task_state["blocked"]) & (iteration >= self.block_at)
            d2 = jnp.where(blocked[None, :], jnp.inf, d2)
        return jnp.sum(jnp.min(d2, axis=-1))

    def reward(self, key, task_state, context, action, iteration):
        del key, context
        q, qdd = self.joint_trajectory(action)
        ee = end_effector(q, jnp.asarray(self.link_lengths))
        acc = jnp.sum(qdd**2) * self.dmp.dt
        return -self.via_weight * self.via_cost(ee, task_state, iteration) - self.acc_weight * acc
