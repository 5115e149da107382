"""Any `StepTask` as a Gymnasium environment; one gymnasium step is one decision.

    env = gymnasium.make("hireps_jax.gym:hireps/Pendulum-v0")  # no prior import needed
    vec = gymnasium.make_vec("hireps/Pendulum-v0", num_envs=64)  # once registered

`hireps_jax.gym` (imported by Gymnasium for the "module:id" form above, or by
importing this module) registers "hireps/<Name>-v0" for every registered step
task; the env is `StepTaskEnv(registry.make("pendulum"))`. Gymnasium >= 1.0 has
no plugin entry points, so the "module:" prefix is how an id is found without
an import.

Seeding: `reset(seed=s)` draws the task state (`task.init`) and a key chain from
`jax.random.PRNGKey(s)`; every later unseeded reset and every step takes the
next key of that chain, so an episode is a pure function of the seed and the
actions. A first reset without a seed takes the seed from `np_random`.

Spaces: actions are the task's box [action_low, action_high] (float32); actions
outside it are clipped by `task.clip` and flagged in `info["action_clipped"]`.
Observations are float32 with *unbounded* Box limits: `state_low/state_high` is
only the box typical states lie in, and states may leave it (they are kept as
the attributes `state_low`/`state_high`).

Episodes never terminate; they are truncated after `max_steps` decisions
(default `task.n_stages`, or 200 for the infinite-horizon tasks, whose
n_stages is 1), and the truncating step's reward includes the
task's `final_reward` (also in `info["final_reward"]`), so the return is
Σ_k r_k + r_{K+1}. A non-finite physics state, observation or reward raises
`PhysicsError` naming the decision instead of returning a terminal state.

`StepTaskVectorEnv` steps all sub-environments in one jitted `jax.vmap` call and
uses Gymnasium's NEXT_STEP autoreset (the default of `SyncVectorEnv`): the step
after a truncation resets those sub-environments (reward 0, not truncated)
and ignores their actions. Seeds follow `SyncVectorEnv`: `reset(seed=s)` seeds
sub-environment i with s + i, so its results equal `StepTaskEnv`s seeded alike.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hireps_jax import registry
from hireps_jax.step_task import StepTask

ID_PREFIX = "hireps/"
ID_VERSION = "-v0"
INFINITE_HORIZON_STEPS = 200  # episode cut for tasks with n_stages = 1 (infinite horizon)


class PhysicsError(RuntimeError):
    """The task's simulator state, observation or reward became non-finite."""


# --- the pure per-environment functions (shared by the single and vector env) ----


def _check_task(task: StepTask, max_steps: int | None) -> int:
    if not isinstance(task, StepTask):
        raise TypeError(f"task must be a StepTask instance, got {type(task).__name__}")
    low = np.asarray(task.action_low, np.float32)
    high = np.asarray(task.action_high, np.float32)
    if low.shape != (task.action_dim,) or high.shape != (task.action_dim,):
        raise ValueError(
            f"{task.name}: action_low/action_high must have action_dim={task.action_dim} "
            f"entries, got {low.shape[0] if low.ndim else 0} and {high.shape[0] if high.ndim else 0}"
        )
    if not np.all(low < high):
        raise ValueError(f"{task.name}: action_low must be below action_high in every dimension")
    steps = default_max_steps(task) if max_steps is None else max_steps
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"max_steps must be a positive integer (decisions per episode), got {steps!r}")
    return int(steps)


def default_max_steps(task: StepTask) -> int:
    """`task.n_stages` for a sequencing task (K > 1), else INFINITE_HORIZON_STEPS."""
    return task.n_stages if task.n_stages > 1 else INFINITE_HORIZON_STEPS


def _functions(task: StepTask, max_steps: int):
    """(start(seed_key), reset(carry), step(carry, action)) as pure functions."""

    def from_key(key, task_state):
        key, k = jax.random.split(key)
        env = task.reset(k, task_state)
        carry = {"key": key, "task_state": task_state, "env": env, "t": jnp.int32(0)}
        return carry, jnp.asarray(task.observe(task_state, env), jnp.float32)

    def start(seed_key):
        k_task, key = jax.random.split(seed_key)
        return from_key(key, task.init(k_task))

    def reset(carry):
        return from_key(carry["key"], carry["task_state"])

    def step(carry, action):
        key, k = jax.random.split(carry["key"])
        ts = carry["task_state"]
        clipped = task.clip(action)
        env, reward = task.step(k, ts, carry["env"], clipped)
        t = carry["t"] + 1
        truncated = t >= max_steps
        final = jnp.where(truncated, task.final_reward(ts, env), 0.0).astype(jnp.float32)
        reward = jnp.asarray(reward, jnp.float32) + final
        obs = jnp.asarray(task.observe(ts, env), jnp.float32)
        ok = (
            jnp.asarray(task.physics_ok(env))
            & jnp.all(jnp.isfinite(obs))
            & jnp.isfinite(reward)
        )
        out = {
            "obs": obs,
            "reward": reward,
            "truncated": truncated,
            "ok": ok,
            "action_clipped": jnp.any(clipped != action),
            "final_reward": final,
        }
        return {"key": key, "task_state": ts, "env": env, "t": t}, out

    obs_shape = jax.eval_shape(start, jax.random.PRNGKey(0))[1].shape
    if obs_shape != (task.state_dim,):
        raise ValueError(
            f"{task.name}: observe() returns shape {obs_shape}, but state_dim={task.state_dim}; "
            "make state_dim match the observation"
        )
    return start, reset, step


def _spaces(task: StepTask) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, shape=(task.state_dim,), dtype=np.float32)
    act = spaces.Box(
        np.asarray(task.action_low, np.float32), np.asarray(task.action_high, np.float32),
        dtype=np.float32,
    )
    return obs, act


def _physics_error(task: StepTask, decision, seeds, which: str = "") -> PhysicsError:
    return PhysicsError(
        f"{task.name}{which}: the simulator state, observation or reward became non-finite "
        f"at decision {decision} of the episode (seed {seeds}); the episode cannot go on, "
        "call reset(). Check the task's action bounds and integration step."
    )


def _check_seed(seed, what: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise ValueError(f"{what} must be an integer in [0, 2**32), got {seed!r}")
    return int(seed)


def _no_options(options) -> None:
    if options:
        raise ValueError(
            f"options: step-task environments take no reset options, got {sorted(options)}; "
            "pass task parameters to the constructor instead"
        )


# --- single environment ------------------------------------------------------------


class StepTaskEnv(gymnasium.Env):
    """A `StepTask` as a `gymnasium.Env`; one step is one decision of the task."""

    metadata = {"render_modes": []}

    def __init__(self, task: StepTask, max_steps: int | None = None):
        self.task = task
        self.max_steps = _check_task(task, max_steps)
        self.observation_space, self.action_space = _spaces(task)
        self.state_low = np.asarray(task.state_low, np.float32)
        self.state_high = np.asarray(task.state_high, np.float32)
        start, reset, step = _functions(task, self.max_steps)
        self._start = jax.jit(lambda seed: start(jax.random.PRNGKey(seed)))
        self._reset = jax.jit(reset)
        self._step = jax.jit(step)
        self._carry = None
        self._seed: int | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            _check_seed(seed)
        super().reset(seed=seed)
        _no_options(options)
        if seed is not None or self._carry is None:
            self._seed = _check_seed(seed) if seed is not None else int(self.np_random.integers(2**31))
            self._carry, obs = self._start(np.uint32(self._seed))
        else:
            self._carry, obs = self._reset(self._carry)
        return np.array(obs, np.float32), {"decision": 0}

    def step(self, action):
        if self._carry is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, np.float32)
        if a.shape != (self.task.action_dim,):
            raise ValueError(
                f"action must have shape ({self.task.action_dim},) for {self.task.name}, got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        carry, out = self._step(self._carry, a)
        out = jax.device_get(out)
        decision = int(carry["t"])
        if not out["ok"]:
            self._carry = None
            raise _physics_error(self.task, decision, self._seed)
        self._carry = carry
        truncated = bool(out["truncated"])
        info = {"decision": decision, "action_clipped": bool(out["action_clipped"])}
        if truncated:
            info["final_reward"] = float(out["final_reward"])
        return np.array(out["obs"], np.float32), float(out["reward"]), False, truncated, info


# --- vector environment ------------------------------------------------------------


class StepTaskVectorEnv(VectorEnv):
    """`num_envs` copies of a `StepTask`, stepped together in one jitted vmap call.

    Autoreset mode NEXT_STEP; sub-environment i is seeded like a `StepTaskEnv`
    with seed s + i by `reset(seed=s)` (or seed[i] for a list of seeds).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, task: StepTask, num_envs: int, max_steps: int | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.task = task
        self.num_envs = int(num_envs)
        self.max_steps = _check_task(task, max_steps)
        self.single_observation_space, self.single_action_space = _spaces(task)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.state_low = np.asarray(task.state_low, np.float32)
        self.state_high = np.asarray(task.state_high, np.float32)
        start, reset, step = _functions(task, self.max_steps)

        def batch_step(carry, actions, autoreset):
            stepped, out = jax.vmap(step)(carry, actions)
            fresh, fresh_obs = jax.vmap(reset)(carry)

            def pick(a, b):
                return jnp.where(autoreset.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)

            carry = jax.tree.map(pick, fresh, stepped)
            out = dict(out)
            out["obs"] = pick(fresh_obs, out["obs"])
            for k in ("reward", "final_reward"):
                out[k] = jnp.where(autoreset, 0.0, out[k])
            for k in ("truncated", "action_clipped"):
                out[k] = jnp.where(autoreset, False, out[k])
            out["ok"] = out["ok"] | autoreset
            return carry, out

        self._start = jax.jit(jax.vmap(lambda seed: start(jax.random.PRNGKey(seed))))
        self._step = jax.jit(batch_step)
        self._carry = None
        self._seeds: np.ndarray | None = None
        self._autoreset = np.zeros(self.num_envs, bool)

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ):
        _no_options(options)
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            super().reset(seed=_check_seed(seed))
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"seed: a list of seeds needs num_envs={self.num_envs} entries, got {len(seeds)}"
                )
        self._seeds = np.array(
            [
                _check_seed(s, f"seed[{i}]") if s is not None else int(self.np_random.integers(2**31))
                for i, s in enumerate(seeds)
            ],
            np.uint32,
        )
        self._carry, obs = self._start(self._seeds)
        self._autoreset = np.zeros(self.num_envs, bool)
        n = self.num_envs
        return np.array(obs, np.float32), {"decision": np.zeros(n, np.int32), "_decision": np.ones(n, bool)}

    def step(self, actions):
        if self._carry is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"actions must have shape {self.action_space.shape} (num_envs, action_dim), got {a.shape}"
            )
        if not np.all(np.isfinite(a[~self._autoreset])):
            raise ValueError("actions must be finite")
        carry, out = self._step(self._carry, a, self._autoreset)
        out = jax.device_get(out)
        decisions = np.asarray(carry["t"], np.int32)
        if not np.all(out["ok"]):
            bad = np.flatnonzero(~out["ok"])
            self._carry = None
            raise _physics_error(
                self.task, decisions[bad].tolist(), self._seeds[bad].tolist(),
                f" (sub-environments {bad.tolist()})",
            )
        self._carry = carry
        stepped = ~self._autoreset
        truncated = np.asarray(out["truncated"], bool)
        terminated = np.zeros(self.num_envs, bool)
        info = {
            "decision": decisions,
            "_decision": np.ones(self.num_envs, bool),
            "action_clipped": np.asarray(out["action_clipped"], bool),
            "_action_clipped": stepped.copy(),
        }
        if truncated.any():
            info["final_reward"] = np.asarray(out["final_reward"], np.float32)
            info["_final_reward"] = truncated.copy()
        self._autoreset = truncated.copy()
        return (
            np.array(out["obs"], np.float32),
            np.asarray(out["reward"], np.float64),
            terminated,
            truncated,
            info,
        )


# --- registration --------------------------------------------------------------------


def gym_id(task_name: str) -> str:
    """The Gymnasium id of a registered step task: "ball-beam" -> "hireps/BallBeam-v0"."""
    camel = "".join(part[:1].upper() + part[1:] for part in task_name.replace("_", "-").split("-"))
    return f"{ID_PREFIX}{camel}{ID_VERSION}"


def make_env(task: str, max_steps: int | None = None, **task_params) -> StepTaskEnv:
    """`StepTaskEnv(registry.make(task, **task_params), max_steps)` (the Gymnasium entry point)."""
    return StepTaskEnv(registry.make(task, **task_params), max_steps=max_steps)


def make_vector_env(
    task: str, num_envs: int = 1, max_steps: int | None = None, **task_params
) -> StepTaskVectorEnv:
    """`StepTaskVectorEnv` of `registry.make(task, **task_params)` (the vector entry point)."""
    return StepTaskVectorEnv(registry.make(task, **task_params), num_envs, max_steps=max_steps)


def step_task_names() -> list[str]:
    """Names in the task registry whose factory is a `StepTask` class.

    A factory that is not a class is built with its defaults to find out (one
    that cannot be built without parameters is left out).
    """
    names = []
    for name in registry.list_tasks():
        factory = registry.factory(name)
        if isinstance(factory, type):
            is_step = issubclass(factory, StepTask)
        else:
            try:
                is_step = isinstance(registry.make(name), StepTask)
            except Exception:  # needs parameters or cannot be built: not registered
                is_step = False
        if is_step:
            names.append(name)
    return names


def register_gymnasium_envs() -> list[str]:
    """Register "hireps/<Name>-v0" for every registered step task; returns the ids.

    Idempotent: ids already in Gymnasium's registry are left as they are.
    """
    ids = []
    for name in step_task_names():
        env_id = gym_id(name)
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point=f"{__name__}:make_env",
                vector_entry_point=f"{__name__}:make_vector_env",
                kwargs={"task": name},
            )
        ids.append(env_id)
    return ids


register_gymnasium_envs()

__all__ = [
    "PhysicsError",
    "StepTaskEnv",
    "StepTaskVectorEnv",
    "default_max_steps",
    "gym_id",
    "make_env",
    "make_vector_env",
    "register_gymnasium_envs",
    "step_task_names",
]
