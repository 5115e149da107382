"""Any `StepTask` as a Brax environment (`brax.envs.base.Env`); one step is one decision.

    env = BraxStepTaskEnv(registry.make("pendulum"))
    env = brax.envs.wrappers.training.wrap(env, episode_length=env.task.n_stages)
    brax.training.agents.ppo.train(environment=BraxStepTaskEnv(task), episode_length=..., ...)

Actions: Brax agents act in [-1, 1]^action_dim (PPO squashes with tanh). An action
u is clipped to [-1, 1] and mapped affinely onto the task's box,
a = low + (u + 1) / 2 · (high − low), so u = −1 is `action_low`, u = 1 is
`action_high` and u = 0 the box centre; the task then sees `task.clip(a)`.

State layout: `pipeline_state = {"env": task env state, "decision": int32}` (what
Brax's AutoResetWrapper swaps back to the episode's first state on `done`),
`info["task_state"]` (drawn by `task.init` at reset, fixed for the env's life)
and `info["rng"]`, split once per decision for `task.step`.

The env itself has no horizon: Brax's EpisodeWrapper (`wrap`, or ppo.train's
`episode_length`) truncates episodes. If `episode_length` is given here too,
the task's `final_reward` is added to the reward of that decision; pass the
same value to the wrapper. `done` is set only when the simulator state,
observation or reward becomes non-finite (it cannot raise under jit): that
decision then returns reward 0 and a zero observation, and
`metrics["physics_failure"]` is 1, so the AutoResetWrapper restarts the episode.

Observations: `task.observe(...)`, or `observation_fn(task.observe(...))` if
given (a jittable map of one observation vector, e.g. an angle to its cosine and
sine to remove a wrap discontinuity); `observation_size` follows its output.

Brax 0.14.2's trainers call `jax.device_put_replicated`, which jax 0.10 removed
from its namespace (the implementation is still in jax._src.api);
`enable_brax_training()`, run on import of this module, puts it back (and
`device_put_sharded`) when missing, so `brax.training.agents.ppo.train` runs.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from hireps_jax.step_task import StepTask


def enable_brax_training() -> None:
    """Restore `jax.device_put_replicated`/`device_put_sharded` for Brax's trainers if absent."""
    from jax._src import api

    for name in ("device_put_replicated", "device_put_sharded"):
        try:
            getattr(jax, name)
        except AttributeError:
            setattr(jax, name, getattr(api, name))


enable_brax_training()


class BraxStepTaskEnv(Env):
    """A `StepTask` behind Brax's `Env` interface (reset(rng) / step(state, action))."""

    def __init__(
        self,
        task: StepTask,
        episode_length: int | None = None,
        observation_fn: Callable[[jax.Array], jax.Array] | None = None,
    ):
        if not isinstance(task, StepTask):
            raise TypeError(f"task must be a StepTask instance, got {type(task).__name__}")
        if episode_length is not None and (
            isinstance(episode_length, bool) or not isinstance(episode_length, (int, np.integer))
            or episode_length < 1
        ):
            raise ValueError(
                f"episode_length must be a positive integer or None, got {episode_length!r}"
            )
        low = np.asarray(task.action_low, np.float32)
        high = np.asarray(task.action_high, np.float32)
        if low.shape != (task.action_dim,) or high.shape != (task.action_dim,) or not np.all(low < high):
            raise ValueError(
                f"{task.name}: action_low/action_high must be action_dim={task.action_dim} "
                "bounds with low < high"
            )
        self.task = task
        self.episode_length = None if episode_length is None else int(episode_length)
        self._low = low
        self._high = high
        self.observation_fn = observation_fn
        size = task.state_dim
        if observation_fn is not None:
            out = jax.eval_shape(observation_fn, jax.ShapeDtypeStruct((task.state_dim,), jnp.float32))
            if len(out.shape) != 1:
                raise ValueError(f"observation_fn must return a vector, got shape {out.shape}")
            size = int(out.shape[0])
        self._observation_size = size

    @property
    def observation_size(self) -> int:
        return self._observation_size

    @property
    def action_size(self) -> int:
        return self.task.action_dim

    @property
    def backend(self) -> str:
        """"jax": the task simulates itself in JAX (no Brax physics pipeline)."""
        return "jax"

    def task_action(self, action: jax.Array) -> jax.Array:
        """The task action for a Brax action in [-1, 1] (clipped there first)."""
        u = jnp.clip(action, -1.0, 1.0)
        low, high = jnp.asarray(self._low), jnp.asarray(self._high)
        return self.task.clip(low + 0.5 * (u + 1.0) * (high - low))

    def observe(self, task_state, env) -> jax.Array:
        """The agent's observation of `env` (float32 vector)."""
        obs = jnp.asarray(self.task.observe(task_state, env), jnp.float32)
        if self.observation_fn is not None:
            obs = jnp.asarray(self.observation_fn(obs), jnp.float32)
        return obs

    def reset(self, rng: jax.Array) -> State:
        rng, k_task, k_reset = jax.random.split(rng, 3)
        task_state = self.task.init(k_task)
        env = self.task.reset(k_reset, task_state)
        obs = self.observe(task_state, env)
        zero = jnp.float32(0.0)
        return State(
            pipeline_state={"env": env, "decision": jnp.int32(0)},
            obs=obs,
            reward=zero,
            done=zero,
            metrics={"physics_failure": zero, "final_reward": zero},
            info={"rng": rng, "task_state": task_state},
        )

    def step(self, state: State, action: jax.Array) -> State:
        rng, key = jax.random.split(state.info["rng"])
        task_state = state.info["task_state"]
        env, reward = self.task.step(key, task_state, state.pipeline_state["env"], self.task_action(action))
        decision = state.pipeline_state["decision"] + 1
        reward = jnp.asarray(reward, jnp.float32)
        final = jnp.float32(0.0)
        if self.episode_length is not None:
            final = jnp.where(
                decision == self.episode_length, self.task.final_reward(task_state, env), 0.0
            ).astype(jnp.float32)
        reward = reward + final
        obs = self.observe(task_state, env)
        ok = jnp.asarray(self.task.physics_ok(env)) & jnp.all(jnp.isfinite(obs)) & jnp.isfinite(reward)
        failed = (~ok).astype(jnp.float32)
        info = dict(state.info)
        info["rng"] = rng
        return state.replace(
            pipeline_state={"env": env, "decision": decision},
            obs=jnp.where(ok, obs, 0.0),
            reward=jnp.where(ok, reward, 0.0),
            done=failed,
            metrics={**state.metrics, "physics_failure": failed, "final_reward": final},
            info=info,
        )


__all__ = ["BraxStepTaskEnv", "enable_brax_training"]
