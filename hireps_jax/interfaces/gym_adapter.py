"""Infinite-horizon HiREPS on an outside Gymnasium environment (e.g. `Pendulum-v1`).

    env = gymnasium.make("Pendulum-v1")
    learner = pendulum_v1_learner()              # or any InfiniteHiREPS of matching dims
    collector = GymCollector(env, learner, seed=0)
    hp = learner.hyperparameters() | {"epsilon": 0.5, "init_mean_std": 1.0}
    state, history = collector.train(hp, iterations=40)

The environment runs in a plain Python loop on the CPU (no jit, any gymnasium
env with Box spaces); only the policy (`learner.act`) and the update
(`learner.tell`) are jitted. One iteration collects `learner.rollouts` rollouts
of at most `learner.max_steps` decisions in the layout `InfiniteHiREPS.tell`
expects (`infinite.Transitions`: arrays (M, T, ...) with a mask):

  - each rollout starts from `env.reset()` (the first one seeded with `seed`),
    s_1 goes to `initial_states`;
  - after every decision the rollout ends with probability ρ =
    `learner.reset_probability` (the reset kernel of eq. 2.22), or when the
    env terminates or truncates (treated as a reset too), or after T decisions;
  - the sampled action is stored; the env receives it clipped to its action
    Box (the clipped fraction is reported);
  - steps after the end are padding (zeros, mask False).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from hireps_jax import features as F
from hireps_jax.hireps import HiREPS
from hireps_jax.infinite import InfiniteHiREPS, InfiniteState, Transitions


def _box_dim(space, what: str) -> int:
    if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1:
        raise TypeError(f"{what} must be a 1-D gymnasium Box, got {space}")
    return int(space.shape[0])


@dataclasses.dataclass
class GymCollector:
    """Rollouts of an `InfiniteHiREPS` policy in a Gymnasium env, and the learning loop."""

    env: gymnasium.Env
    learner: InfiniteHiREPS
    seed: int = 0

    def __post_init__(self):
        ds = _box_dim(self.env.observation_space, "env.observation_space")
        da = _box_dim(self.env.action_space, "env.action_space")
        if (ds, da) != (self.learner.state_dim, self.learner.action_dim):
            raise ValueError(
                f"learner has state_dim={self.learner.state_dim}, action_dim="
                f"{self.learner.action_dim} (core.context_dim, core.action_dim), but the env has "
                f"observations of size {ds} and actions of size {da}; build the learner for the env"
            )
        self._low = np.asarray(self.env.action_space.low, np.float64)
        self._high = np.asarray(self.env.action_space.high, np.float64)
        self._rng = np.random.default_rng(self.seed)
        self._seeded = False
        self._act = jax.jit(self.learner.act)
        self._tell = jax.jit(self.learner.tell)

    def _reset(self) -> np.ndarray:
        if not self._seeded:
            obs, _ = self.env.reset(seed=self.seed)
            self._seeded = True
        else:
            obs, _ = self.env.reset()
        return np.asarray(obs, np.float32)

    def collect(self, key: jax.Array, state: InfiniteState, hp) -> tuple[Transitions, dict]:
        """M rollouts with the current policy; (Transitions, {"reward_per_decision", ...})."""
        m, t_max = self.learner.rollouts, self.learner.max_steps
        ds, da = self.learner.state_dim, self.learner.action_dim
        states = np.zeros((m, t_max, ds), np.float32)
        actions = np.zeros((m, t_max, da), np.float32)
        options = np.zeros((m, t_max), np.int32)
        rewards = np.zeros((m, t_max), np.float32)
        next_states = np.zeros((m, t_max, ds), np.float32)
        mask = np.zeros((m, t_max), bool)
        initial = np.zeros((m, ds), np.float32)
        clipped = 0
        for i in range(m):
            obs = self._reset()
            initial[i] = obs
            for t in range(t_max):
                key, k = jax.random.split(key)
                a, o = self._act(k, state, jnp.asarray(obs)[None], hp)
                a = np.asarray(a[0], np.float64)
                a_env = np.clip(a, self._low, self._high)
                clipped += int(np.any(a_env != a))
                nxt, r, terminated, truncated, _ = self.env.step(a_env.astype(np.float32))
                nxt = np.asarray(nxt, np.float32)
                if not (np.all(np.isfinite(nxt)) and np.isfinite(r)):
                    raise FloatingPointError(
                        f"env returned a non-finite observation or reward in rollout {i}, "
                        f"decision {t + 1} (seed {self.seed})"
                    )
                states[i, t], actions[i, t], options[i, t] = obs, a, int(o[0])
                rewards[i, t], next_states[i, t], mask[i, t] = r, nxt, True
                obs = nxt
                if terminated or truncated or self._rng.random() < self.learner.reset_probability:
                    break
        n = int(mask.sum())
        tr = Transitions(
            *(jnp.asarray(x) for x in (states, actions, options, rewards, next_states, mask, initial))
        )
        stats = {
            "reward_per_decision": float(rewards[mask].mean()),
            "decisions": n,
            "mean_rollout_length": n / m,
            "clipped_fraction": clipped / n,
        }
        return tr, stats

    def train(
        self, hp: dict[str, Any], iterations: int, key: jax.Array | None = None,
        state: InfiniteState | None = None, log=None,
    ) -> tuple[InfiniteState, list[dict]]:
        """`iterations` of collect + tell; returns the final state and per-iteration stats
        (collection stats plus the learner's kl, entropy, eta, active_options, converged,
        entropy_fallback)."""
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ValueError(f"iterations must be a positive integer, got {iterations!r}")
        key = jax.random.PRNGKey(self.seed) if key is None else key
        hp = {k: jnp.float32(v) for k, v in hp.items()}
        if state is None:
            key, k = jax.random.split(key)
            state = self.learner.init(k, hp)
        history = []
        for it in range(iterations):
            t0 = time.perf_counter()
            key, k = jax.random.split(key)
            tr, stats = self.collect(k, state, hp)
            state, info = self._tell(state, tr, hp)
            info = jax.device_get(info)
            stats.update(
                iteration=it,
                kl=float(info["kl"]),
                entropy=float(info["entropy"]),
                eta=float(info["eta"]),
                active_options=int(info["active_options"]),
                converged=bool(info["converged"]),
                entropy_fallback=bool(info["entropy_fallback"]),
                wall_s=time.perf_counter() - t0,
            )
            if not np.isfinite(stats["kl"]):
                raise FloatingPointError(
                    f"the policy update at iteration {it} returned a non-finite KL (seed {self.seed})"
                )
            history.append(stats)
            if log is not None:
                log(stats)
        return state, history


def pendulum_v1_learner(
    n_options: int = 5, rollouts: int = 30, max_steps: int = 100, reuse: int = 3,
    fourier_order: int | None = None, reset_probability: float = 0.02,
    rbf_grid: tuple[int, int] = (8, 5), solver_maxiter: int = 500,
) -> InfiniteHiREPS:
    """InfiniteHiREPS for Gymnasium's `Pendulum-v1` (obs cos θ, sin θ, θ̇; torque in [-2, 2]).

    Value features (default): a grid of `rbf_grid` = (angles, velocities) RBFs
    centred on the circle (cos φ_j, sin φ_j), φ_j = 2πj/angles, times θ̇_k ∈
    linspace(-8, 8, velocities), with length scales equal to the centre spacing
    (chord 2 sin(π/angles) on the circle, 16/(velocities - 1) in θ̇). With
    `fourier_order` set: the Fourier basis of that order on the box [-1, 1]² ×
    [-8, 8] instead. Order 2 (26 features, the former default) is too smooth
    for the swing-up value function (the observation only covers the unit
    circle of the (cos θ, sin θ) square): with it the example's mean policy
    got to -4.7 per decision in 40 iterations, with the RBFs to -0.7
    (scripts/example_gym_pendulum.py has the numbers); order 4 (124
    features) learns but is slower.
    Gating: constant + squared expansion; sub-policies linear in the
    observation (§2.9.4: several linear sub-policies with a soft-max gating).
    `solver_maxiter`: iterations of the dual minimiser (the default 200 of
    `HiREPS` leaves the value function of this dual under-fitted).
    Use with hp `init_mean_std` > 0 (the example uses 1.0): with identical
    initial options the responsibilities stay uniform and the options never
    separate.
    """
    if fourier_order is not None:
        value = F.Fourier(fourier_order, (-1.0, -1.0, -8.0), (1.0, 1.0, 8.0))
    else:
        n_angle, n_vel = rbf_grid
        if n_angle < 3 or n_vel < 2:
            raise ValueError(f"rbf_grid must be at least (3, 2), got {rbf_grid}")
        angles = 2 * np.pi * np.arange(n_angle) / n_angle
        vels = np.linspace(-8.0, 8.0, n_vel)
        centers = tuple(
            (float(np.cos(a)), float(np.sin(a)), float(v)) for a in angles for v in vels
        )
        chord2 = float((2 * np.sin(np.pi / n_angle)) ** 2)
        value = F.RBF(centers, (chord2, chord2, float((16.0 / (n_vel - 1)) ** 2)))
    core = HiREPS(
        action_dim=1,
        context_dim=3,
        n_options=n_options,
        samples_per_iteration=rollouts * max_steps,
        reuse=reuse,
        value_features=F.Concat((value,)),
        gating_features=F.Concat((F.Constant(), F.Squared())),
        solver_maxiter=solver_maxiter,
    )
    return InfiniteHiREPS(core, rollouts=rollouts, reset_probability=reset_probability)


__all__ = ["GymCollector", "pendulum_v1_learner"]
