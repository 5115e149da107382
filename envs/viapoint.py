"""The multi-modal via-point task of §2.9.3 (Fig 2.12), sequenced and episodic.

A second-order point system: state (x, ẋ), the action of the motor primitive
is the acceleration ẍ = u it generates (the DMP's own double integrator, so the
DMP trajectory is the system's trajectory, 100 Hz). At t = 0.25, 0.5, 0.75 and
1.0 s the point should be at one of several via points (Fig 2.12a; its
coordinates are not given in the text, ours are `VIA_POINTS`); the last one
with zero velocity. Reward: -Σ (distance to the closest via point)² at each
via time - `velocity_weight` ẋ(1)² - `accel_weight` Σ u² dt.
Initial state x0 ~ N(0, 0.25²), ẋ0 ~ N(0, 0.1²).

- "viapoint-seq": two DMPs of 0.5 s, each 5 shape weights + goal (goal
  velocity 0), the second starting at 0.5 s from where the first ended: K = 2
  stages, stage state (x, ẋ) at the stage start; stage rewards cover the via
  times inside each stage except t = 1.0, which is the final reward
  r_{K+1}(s_{K+1}) on the end state.
- "viapoint": one DMP of 1 s with 10 shape weights + goal (episodic; the
  context is the initial state).
Shape weights are `action · weight_scale`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from hireps_jax.dmp import DMP
from hireps_jax.step_task import StepTask
from hireps_jax.task import EpisodicTask

FAR = 1e3  # padding for via-point sets with fewer alternatives
VIA_TIMES = (0.25, 0.5, 0.75, 1.0)
VIA_POINTS = (
    (-0.5, 0.5, FAR),
    (-1.0, 0.0, 1.0),
    (-0.5, 0.5, FAR),
    (-1.0, 1.0, FAR),
)
DT = 0.01


def _via_cost(x, which):
    """Squared distance of x to the closest via point of via time `which`."""
    pts = jnp.asarray(VIA_POINTS)[which]
    return jnp.min((x - pts) ** 2)


@dataclasses.dataclass(frozen=True)
class _ViaPoint:
    accel_weight: float = 1e-4
    velocity_weight: float = 1.0
    weight_scale: float = 100.0
    x0_std: float = 0.25
    xd0_std: float = 0.1

    def _initial(self, key):
        k1, k2 = jax.random.split(key)
        return jnp.stack(
            [self.x0_std * jax.random.normal(k1), self.xd0_std * jax.random.normal(k2)]
        )

    def _segment(self, dmp: DMP, state, action, n_weights):
        """Roll out one DMP from state (x, ẋ); returns (positions, end state, accel cost)."""
        weights = self.weight_scale * action[:n_weights][None]
        goal = action[n_weights : n_weights + 1]
        xs, xds, xdds = dmp.rollout(weights, state[:1], state[1:], goal, jnp.zeros(1))
        cost = self.accel_weight * jnp.sum(xdds[:-1] ** 2) * dmp.dt
        return xs[:, 0], jnp.stack([xs[-1, 0], xds[-1, 0]]), cost

    def _final_cost(self, end):
        return _via_cost(end[0], 3) + self.velocity_weight * end[1] ** 2


@dataclasses.dataclass(frozen=True)
class ViaPointSequencing(_ViaPoint, StepTask):
    """Via points with two sequenced DMPs, K = 2 (§2.9.3, Fig 2.12)."""

    state_dim: int = dataclasses.field(default=2, init=False)
    action_dim: int = dataclasses.field(default=6, init=False)
    n_stages: int = dataclasses.field(default=2, init=False)

    @property
    def action_low(self):
        return (-5.0,) * 5 + (-2.0,)

    @property
    def action_high(self):
        return (5.0,) * 5 + (2.0,)

    @property
    def state_low(self):
        return (-1.5, -5.0)

    @property
    def state_high(self):
        return (1.5, 5.0)

    @property
    def dmp(self) -> DMP:
        return DMP(n_basis=5, n_steps=51, dt=DT)

    def reset(self, key, task_state):
        del task_state
        return {"s": self._initial(key), "stage": jnp.int32(0)}

    def from_state(self, task_state, s):
        del task_state
        return {"s": jnp.asarray(s, jnp.float32), "stage": jnp.int32(0)}

    def observe(self, task_state, env):
        del task_state
        return env["s"]

    def step(self, key, task_state, env, action):
        del key, task_state
        xs, end, accel = self._segment(self.dmp, env["s"], action, 5)
        mid = xs[25]  # t = 0.25 s into the segment
        first = _via_cost(mid, 0) + _via_cost(end[0], 1)
        second = _via_cost(mid, 2)  # t = 1.0 is the final reward
        cost = jnp.where(env["stage"] == 0, first, second) + accel
        return {"s": end, "stage": env["stage"] + 1}, -cost

    def final_reward(self, task_state, env):
        del task_state
        return -self._final_cost(env["s"])


@dataclasses.dataclass(frozen=True)
class ViaPointEpisodic(_ViaPoint, EpisodicTask):
    """Via points with one DMP of 10 shape weights + goal (episodic baseline of Fig 2.12b)."""

    context_dim: int = dataclasses.field(default=2, init=False)
    action_dim: int = dataclasses.field(default=11, init=False)

    @property
    def action_low(self):
        return (-5.0,) * 10 + (-2.0,)

    @property
    def action_high(self):
        return (5.0,) * 10 + (2.0,)

    @property
    def context_low(self):
        return (-0.75, -0.3)

    @property
    def context_high(self):
        return (0.75, 0.3)

    def sample_context(self, key, task_state):
        del task_state
        return self._initial(key)

    def reward(self, key, task_state, context, action, iteration):
        del key, task_state, iteration
        xs, end, accel = self._segment(DMP(n_basis=10, n_steps=101, dt=DT), context, action, 10)
        via = sum(_via_cost(xs[r], i) for i, r in enumerate((25, 50, 75)))
        return -(via + self._final_cost(end) + accel)
