"""Five-link planar reaching with DMPs, the active-reward-learning task of §4.6.1.

A planar arm of five unit links on a base at the origin starts stretched along +x
(q = 0, end effector at (5, 0)). Each joint follows a DMP (§4.5.2) with 20 basis
functions, 100 steps: the 100-D action holds the 20 shape parameters of each joint,
a = (a_1,1 .. a_1,20, a_2,1, ..., a_5,20). The hand-coded reward (§4.6.1) is
R = 1000 - 100 ‖p_end - p_goal‖ of the end effector after the movement. The outcome the
reward learner sees is the five final joint angles (§4.6.1: "not supplying the outcome
features in task space, but rather in joint space"), so its GP has to learn the forward
kinematics.

Our choices where the thesis is silent: unit links, p_goal = (1, 3) (R = 500 for the
resting arm, 1000 when reached), the DMP goal fixed at the start (q = 0) with a slow
phase decay, z(T) = 0.05 (α_z = log 20), so the late basis functions still move the end
of the movement (with the default z(T) = 1e-3 the DMP lands on its goal whatever the
weights, and the outcome could not change); weights w_ji = αβ a_ji / c_i
(`DMP.offset_weights`, as in envs/reaching.py), so a_ji is roughly the joint offset in radians that basis i adds near
its centre; actions in [-π, π].
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from hireps_jax.dmp import DMP
from hireps_jax.task import EpisodicTask

from .reaching import end_effector


class SlowDMPTask:
    """Shared by the DMP tasks of chapter 4: actions in ±`bound`, and one DMP of
    `n_basis` basis functions over `n_steps` steps of T = 1 s whose phase decays slowly,
    z(T) = 0.05, so the late basis functions still move the end of the movement."""

    @property
    def action_low(self) -> tuple[float, ...]:
        return (-self.bound,) * self.action_dim

    @property
    def action_high(self) -> tuple[float, ...]:
        return (self.bound,) * self.action_dim

    @property
    def dmp(self) -> DMP:
        return DMP(n_basis=self.n_basis, n_steps=self.n_steps + 1, dt=1.0 / self.n_steps,
                   alpha_z=math.log(20.0))


@dataclasses.dataclass(frozen=True)
class FiveLinkReaching(SlowDMPTask, EpisodicTask):
    """Five-link planar reaching with DMPs (§4.6.1): R = 1000 - 100 ‖p_end - p_goal‖; outcome = final joint angles.

    `rater_sd` > 0 adds N(0, rater_sd²) to every reward: the noisy programmed expert of
    §4.6.1 (sd 20) rating every sample, the "vanilla REPS" baseline of Fig 4.4.
    """

    goal_x: float = 1.0
    goal_y: float = 3.0
    rater_sd: float = 0.0
    bound: float = math.pi
    context_dim: int = dataclasses.field(default=0, init=False)
    action_dim: int = dataclasses.field(default=100, init=False)

    n_links = 5
    n_basis = 20
    n_steps = 100
    outcome_dim = 5

    def __post_init__(self):
        if self.rater_sd < 0:
            raise ValueError(f"rater_sd must be >= 0, got {self.rater_sd}")

    def joint_trajectory(self, action: jax.Array) -> jax.Array:
        """Joint angles (n_steps + 1, 5); row t = time step t."""
        weights = self.dmp.offset_weights(action.reshape(self.n_links, self.n_basis))
        zeros = jnp.zeros(self.n_links, action.dtype)
        q, _, _ = self.dmp.rollout(weights, zeros, zeros, zeros, zeros)
        return q

    def outcome(self, context, action) -> jax.Array:
        """o = the final joint angles (5,)."""
        del context
        return self.joint_trajectory(action)[-1]

    def scene(self, context, action) -> tuple[jax.Array, jax.Array]:
        """What the rating page draws (`hireps_jax.arl.web`): the base and the five joint
        ends over the movement (n_steps + 1, 6, 2), and the goal (1, 2)."""
        del context
        angles = jnp.cumsum(self.joint_trajectory(action), -1)
        links = jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)  # unit links
        joints = jnp.concatenate([jnp.zeros_like(links[:, :1]), jnp.cumsum(links, 1)], 1)
        return joints, jnp.array([[self.goal_x, self.goal_y]], joints.dtype)

    def outcome_reward(self, outcome) -> jax.Array:
        """The hand-coded reward of an outcome: 1000 - 100 ‖p_end(q_T) - p_goal‖."""
        ee = end_effector(outcome, jnp.ones(self.n_links, outcome.dtype))
        return 1000.0 - 100.0 * jnp.linalg.norm(ee - jnp.array([self.goal_x, self.goal_y], outcome.dtype))

    def reward(self, key, task_state, context, action, iteration):
        del task_state, iteration
        r = self.outcome_reward(self.outcome(context, action))
        return r + self.rater_sd * jax.random.normal(key, (), r.dtype)
