"""Pendulum swing-up with a DMP, the active-reward-learning task of §4.6.2 (Fig 4.14).

The plant is the pendulum of `envs/pendulum.py` with the thesis' values of §4.6.2: 10 kg
at 0.5 m (a point mass, as in chapter 2: "distributed equally along the pendulum length"
would put the centre of mass at 0.25 m, where the static torque m g l/2 = 24.5 N m is
within the 30 N m limit and no pre-swing would be needed, against the text), friction
0.3, |τ| ≤ 30 N m, simulated at 1 kHz with a 100 Hz controller for T = 250 control
steps. One DMP (§4.5.2) gives the desired angle q_d(t) from the hanging position
(q = 0) over the 2.5 s; a PD law τ = clip(kp (q_d - q) + kd (q̇_d - q̇), ±30) tracks it.
The action holds the 10 shape parameters and the DMP goal g (upright is g = ±π, one
per swing direction): a = (a_1 .. a_10, g), weights w = αβ a_i / c_i
(`DMP.offset_weights`), with the slow phase decay z(T) = 0.05 of that task.

The outcome the reward learner sees is φ1(τ) = -Σ_t (1 - cos(q_t + π)) (§4.6.2, q = 0
hanging): 0 for a pendulum upright throughout, -500 hanging still; the programmed
expert's true reward is φ1 itself. Our choices where the thesis is silent: the number
of basis functions, the PD gains (those of chapter 2), the action box (shape ±5 rad,
goal ±2π).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from hireps_jax.dmp import DMP
from hireps_jax.physics import SimState
from hireps_jax.task import EpisodicTask

from .pendulum import Pendulum


@dataclasses.dataclass(frozen=True)
class DMPPendulum(EpisodicTask):
    """Pendulum swing-up with a PD-tracked DMP (§4.6.2): outcome and reward φ1 = -Σ(1 - cos(q_t + π))."""

    mass: float = 10.0
    length: float = 0.5
    friction: float = 0.3
    max_torque: float = 30.0
    horizon: int = 250
    kp: float = 100.0
    kd: float = 10.0
    context_dim: int = dataclasses.field(default=0, init=False)
    action_dim: int = dataclasses.field(default=11, init=False)

    n_basis = 10
    outcome_dim = 1

    def __post_init__(self):
        if self.horizon < 2:
            raise ValueError(f"horizon must be >= 2, got {self.horizon}")
        Pendulum(mass=self.mass, length=self.length, friction=self.friction, max_torque=self.max_torque)

    @property
    def plant(self) -> Pendulum:
        return Pendulum(mass=self.mass, length=self.length, friction=self.friction,
                        max_torque=self.max_torque, control_dt=0.01, substeps=10, init_noise=0.0)

    @property
    def action_low(self) -> tuple[float, ...]:
        return (-5.0,) * self.n_basis + (-2 * math.pi,)

    @property
    def action_high(self) -> tuple[float, ...]:
        return (5.0,) * self.n_basis + (2 * math.pi,)

    @property
    def dmp(self) -> DMP:
        return DMP(n_basis=self.n_basis, n_steps=self.horizon + 1, dt=0.01, alpha_z=math.log(20.0))

    def desired(self, action):
        """The DMP's desired angles and velocities (horizon + 1,), from hanging (q = 0)."""
        weights = self.dmp.offset_weights(action[None, :self.n_basis])
        zero = jnp.zeros(1, action.dtype)
        q, qd, _ = self.dmp.rollout(weights, zero, zero, action[self.n_basis:], zero)
        return q[:, 0], qd[:, 0]

    def angles(self, action) -> jax.Array:
        """The pendulum's angle q_t from hanging (q = 0) at control steps t = 1..T."""
        plant = self.plant
        q_d, qd_d = self.desired(action)

        def control(env, target):
            q, qd = env.qpos[0] - jnp.pi, env.qvel[0]  # the plant's angle is 0 upright
            torque = jnp.clip(self.kp * (target[0] - q) + self.kd * (target[1] - qd),
                              -self.max_torque, self.max_torque)
            env = plant.advance(env, torque)
            return env, env.qpos[0] - jnp.pi

        start = SimState(jnp.full(1, jnp.pi, action.dtype), jnp.zeros(1, action.dtype), jnp.zeros((), action.dtype))
        _, q = jax.lax.scan(control, start, (q_d[:-1], qd_d[:-1]))
        return q

    def outcome(self, context, action) -> jax.Array:
        """o = (φ1,), φ1 = -Σ_t (1 - cos(q_t + π))."""
        del context
        return -jnp.sum(1.0 - jnp.cos(self.angles(action) + jnp.pi), keepdims=True)

    def outcome_reward(self, outcome) -> jax.Array:
        """The programmed expert's true reward: φ1."""
        return outcome[0]

    def scene(self, context, action) -> tuple[jax.Array, jax.Array]:
        """What the rating page draws: pivot and tip over the movement (T + 1, 2, 2), and
        the upright tip position (1, 2)."""
        del context
        q = jnp.concatenate([jnp.zeros(1, action.dtype), self.angles(action)])
        tip = self.length * jnp.stack([jnp.sin(q), -jnp.cos(q)], -1)
        points = jnp.stack([jnp.zeros_like(tip), tip], 1)
        return points, jnp.asarray([[0.0, self.length]], points.dtype)

    def reward(self, key, task_state, context, action, iteration):
        del key, task_state, iteration
        return self.outcome_reward(self.outcome(context, action))
