"""The batched runner: one jit around scan-over-iterations, vmap over seeds and
over sweep points of the traced hyperparameters, run in chunks.

Randomness of iteration t of a seed comes from fold_in(PRNGKey(seed), t), so a
seed's learning curve is bit-identical whatever the chunk size and after an
interrupt-and-resume, and does not depend on which other seeds or sweep points
run beside it: up to floating-point rounding, since XLA may pick other kernels
for another batch shape (bit-identical at `--xla_backend_optimization_level=0`;
ulp-level differences at the default level, which can grow to ~1e-7 over
iterations). All sweep points share the seeds' random streams (common random
numbers).

Shapes: seeds (S,), hp a dict of (P,) arrays; every metric comes back as
(P, S, T, ...).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hireps_jax.learner import Learner
from hireps_jax.task import EpisodicTask


class Carry(NamedTuple):
    learner: Any
    task: Any
    key: jax.Array


class SolverError(RuntimeError):
    """The dual solver failed or produced non-finite values during a run."""


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A task, a learner and the sampling budget: all static structure."""

    task: EpisodicTask
    learner: Learner
    samples_per_iteration: int
    eval_contexts: int = 10

    def __post_init__(self):
        for attr in ("samples_per_iteration", "population_size"):
            n = getattr(self.learner, attr, None)
            if n is not None and n != self.samples_per_iteration:
                raise ValueError(
                    f"Experiment: samples_per_iteration = {self.samples_per_iteration} but the "
                    f"learner was built for {attr} = {n}; use the same number"
                )
        for attr in ("action_dim", "context_dim"):
            mine, theirs = getattr(self.learner, attr, None), getattr(self.task, attr)
            if mine is not None and mine != theirs:
                raise ValueError(
                    f"Experiment: the learner has {attr} = {mine}, the task {type(self.task).__name__} "
                    f"has {attr} = {theirs}"
                )

    def init(self, seed, hp) -> Carry:
        return init_carry(self.task, self.learner, seed, hp)

    def iteration(self, carry: Carry, hp, t) -> tuple[Carry, dict]:
        """One learning iteration: contexts, (o, a) from the policy, rollouts, update,
        and the exploration-free policy's return on fresh contexts."""
        task, n = self.task, self.samples_per_iteration
        k_ctx, k_ask, k_rew, k_ectx, k_erew = jax.random.split(jax.random.fold_in(carry.key, t), 5)
        contexts = jax.vmap(task.sample_context, (0, None))(jax.random.split(k_ctx, n), carry.task)
        actions, aux = self.learner.ask(k_ask, carry.learner, contexts, hp)
        rewards = self._rewards(k_rew, carry.task, contexts, actions, t)
        state, info = self.learner.tell(carry.learner, contexts, actions, aux, rewards, hp)
        m = self.eval_contexts
        e_ctx = jax.vmap(task.sample_context, (0, None))(jax.random.split(k_ectx, m), carry.task)
        e_rew = self._rewards(k_erew, carry.task, e_ctx, self.learner.mean_action(state, e_ctx), t)
        metrics = {"reward": jnp.mean(rewards), "reward_eval": jnp.mean(e_rew), **info}
        return carry._replace(learner=state), metrics

    def _rewards(self, key, task_state, contexts, actions, t):
        keys = jax.random.split(key, contexts.shape[0])
        return jax.vmap(self.task.reward, (0, None, 0, 0, None))(keys, task_state, contexts, actions, t)

    def chunk(self, carry: Carry, hp, start, length: int):
        return scan_iterations(self, carry, hp, start, length)


def init_carry(task, learner, seed, hp) -> Carry:
    """Learner state, per-seed task state and the seed's key (shared by all runners)."""
    key = jax.random.PRNGKey(seed)
    k_task, k_learner = jax.random.split(jax.random.fold_in(key, -1 & 0x7FFFFFFF))
    return Carry(learner.init(k_learner, hp), task.init(k_task), key)


def scan_iterations(experiment, carry: Carry, hp, start, length: int):
    """`length` iterations of `experiment.iteration` from iteration `start`, as one lax.scan."""
    ts = start + jnp.arange(length, dtype=jnp.int32)
    return jax.lax.scan(lambda c, t: experiment.iteration(c, hp, t), carry, ts)


@dataclasses.dataclass
class BatchedRun:
    """Compiled init/chunk functions of an experiment over (sweep points, seeds)."""

    experiment: Experiment

    def __post_init__(self):
        exp = self.experiment
        over_seeds = jax.vmap(exp.init, in_axes=(0, None))
        self._init = jax.jit(jax.vmap(over_seeds, in_axes=(None, 0)))
        chunk_seeds = jax.vmap(exp.chunk, in_axes=(0, None, None, None))
        self._chunk = jax.jit(
            jax.vmap(chunk_seeds, in_axes=(0, 0, None, None)), static_argnums=3
        )

    def init(self, seeds, hp) -> Carry:
        seeds = jnp.asarray(seeds, jnp.int32)
        sharding = _seed_sharding(len(seeds))
        if sharding is not None:  # split the seeds over the local devices
            seeds = jax.device_put(seeds, sharding)
        return self._init(seeds, _as_arrays(hp))

    def chunk(self, carry, hp, start: int, length: int):
        return self._chunk(carry, _as_arrays(hp), jnp.int32(start), length)


@functools.lru_cache(maxsize=32)
def compiled(experiment: Experiment) -> BatchedRun:
    """The compiled functions of an experiment, built once per (hashable) experiment."""
    return BatchedRun(experiment)


def _seed_sharding(n_seeds: int):
    """Shard the seed axis over the local devices when they divide it (e.g. the two
    host devices of `--xla_force_host_platform_device_count=2` on a 2-core CPU)."""
    devices = jax.local_devices()
    if len(devices) < 2 or n_seeds % len(devices):
        return None
    mesh = jax.sharding.Mesh(np.asarray(devices), ("seeds",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seeds"))


def _as_arrays(hp):
    return {k: jnp.asarray(v, jnp.float32) for k, v in hp.items()}


def _flag(metrics, key, shape):
    """Per (sweep point, seed, iteration): any entry of metrics[key] bad."""
    x = np.asarray(metrics[key])
    return x.reshape(shape + (-1,))


class PhysicsError(RuntimeError):
    """A rollout produced non-finite simulator states."""


def check_finite(metrics: dict, start: int, seeds, labels) -> None:
    """Raise SolverError (or PhysicsError) naming sweep point, seed and iteration
    (and the decision step) of the first failure."""
    shape = np.asarray(metrics["reward"]).shape[:3]
    if "physics_ok" in metrics:
        ok = _flag(metrics, "physics_ok", shape).astype(bool)
        if not ok.all():
            where = np.argwhere(~ok)
            p, s, t, step = (int(i) for i in where[np.lexsort((where[:, 3], where[:, 2]))[0]])
            raise PhysicsError(
                f"sweep point {labels[p]!r}, seed {int(seeds[s])}, iteration {start + t}, "
                f"decision step {step}: the simulator state became non-finite. Lower the "
                "action limits or the controller gains, or use smaller physics time steps."
            )
    bad = ~np.isfinite(np.asarray(metrics["reward"]))
    for key in ("eta", "dual"):
        if key in metrics:
            bad |= ~np.isfinite(_flag(metrics, key, shape)).all(axis=-1)
    if "converged" in metrics:
        bad |= ~_flag(metrics, "converged", shape).astype(bool).all(axis=-1)
    if not bad.any():
        return
    where = np.argwhere(bad)
    p, s, t = (int(i) for i in where[np.argmin(where[:, 2])])  # the earliest iteration
    values = {
        k: _flag(metrics, k, shape)[p, s, t]
        for k in ("eta", "xi", "dual", "kl", "solver_iterations", "reward")
        if k in metrics
    }
    shown = ", ".join(f"{k}={' '.join(f'{x:.4g}' for x in v)}" for k, v in values.items())
    raise SolverError(
        f"sweep point {labels[p]!r}, seed {int(seeds[s])}, iteration {start + t}: the dual "
        f"solver did not converge or returned non-finite values ({shown}). Try a smaller "
        "epsilon, more samples per iteration, reuse > 1, or solver_maxiter larger."
    )


def run(
    experiment: Experiment,
    seeds,
    hp: dict,
    iterations: int,
    chunk: int = 10,
    labels=None,
    carry: Carry | None = None,
    start: int = 0,
    on_chunk: Callable[[int, Carry, dict], None] | None = None,
    progress: bool = False,
):
    """Run `iterations` iterations for every (sweep point, seed), `chunk` at a time.

    Args:
      hp: dict of (P,) arrays (or scalars, broadcast to P = 1).
      carry/start: resume from a saved carry at iteration `start`.
      on_chunk: called after each chunk with (next iteration, carry, metrics so far),
        e.g. to checkpoint.
    Returns:
      (metrics dict of numpy arrays (P, S, T, ...), final carry).
    """
    hp = {k: np.atleast_1d(np.asarray(v, np.float32)) for k, v in hp.items()}
    p = max(len(v) for v in hp.values()) if hp else 1
    hp = {k: np.broadcast_to(v, (p,)) for k, v in hp.items()}
    labels = labels if labels is not None else [str(i) for i in range(p)]
    seeds = np.asarray(seeds, np.int32)
    batched = compiled(experiment)
    if carry is None:
        carry = batched.init(seeds, hp)
    parts: list[dict] = []
    bar = _progress(iterations, start, progress)
    t = start
    while t < iterations:
        length = min(chunk, iterations - t)
        carry, metrics = batched.chunk(carry, hp, t, length)
        metrics = jax.tree.map(np.asarray, metrics)
        check_finite(metrics, t, seeds, labels)
        parts.append(metrics)
        t += length
        if bar is not None:
            bar.update(length)
        if on_chunk is not None:
            on_chunk(t, carry, _concat(parts))
    if bar is not None:
        bar.close()
    return _concat(parts), carry


def _concat(parts):
    if not parts:
        return {}
    return {k: np.concatenate([m[k] for m in parts], axis=2) for k in parts[0]}


def _progress(total, start, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, unit="it", desc="iterations")
