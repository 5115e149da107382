"""The batched runner: one jit around scan-over-iterations, vmap over a block of
(sweep point, seed) pairs, run in chunks.

Randomness of iteration t of a seed comes from fold_in(PRNGKey(seed), t), so a
seed's learning curve is bit-identical whatever the chunk size and after an
interrupt-and-resume. The P × S pairs of a run are cut into blocks of a fixed
width W (`default_block()`: 1 on a CPU, 256 on an accelerator; padded with
copies of the last pair) and every block runs the same compiled program, so a
pair's numbers are bit-identical whichever other seeds or sweep points run
beside it, in any order, and however many devices share the blocks; only
another W (or another device kind or package version) may change them by
rounding. All sweep points share the seeds' random streams (common random
numbers).

Shapes: seeds (S,), hp a dict of (P,) arrays; every metric comes back as
(P, S, T, ...).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hireps_jax.learner import Learner
from hireps_jax.task import EpisodicTask, TaskBase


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
        """One learning iteration: contexts, (o, a) from the policy, rollouts with the
        actions clipped to the task's box, update, and the exploration-free policy's
        return on fresh contexts. `clipped`: the fraction of clipped action entries."""
        task, n = self.task, self.samples_per_iteration
        k_ctx, k_ask, k_rew, k_ectx, k_erew = jax.random.split(jax.random.fold_in(carry.key, t), 5)
        contexts = jax.vmap(task.sample_context, (0, None))(jax.random.split(k_ctx, n), carry.task)
        actions, aux = self.learner.ask(k_ask, carry.learner, contexts, hp)
        executed = jax.vmap(task.clip)(actions)  # the learner keeps the sampled actions
        rewards = self._rewards(k_rew, carry.task, contexts, executed, t)
        state, info = self.learner.tell(carry.learner, contexts, actions, aux, rewards, hp)
        m = self.eval_contexts
        e_ctx = jax.vmap(task.sample_context, (0, None))(jax.random.split(k_ectx, m), carry.task)
        e_act = jax.vmap(task.clip)(self.learner.mean_action(state, e_ctx))
        e_rew = self._rewards(k_erew, carry.task, e_ctx, e_act, t)
        metrics = {
            "reward": jnp.mean(rewards),
            "reward_eval": jnp.mean(e_rew),
            "clipped": jnp.mean(executed != actions),
            "bad_reward": first_nonfinite(rewards),
            **info,
        }
        return carry._replace(learner=state), metrics

    def _rewards(self, key, task_state, contexts, actions, t):
        keys = jax.random.split(key, contexts.shape[0])
        return jax.vmap(self.task.reward, (0, None, 0, 0, None))(keys, task_state, contexts, actions, t)

    def chunk(self, carry: Carry, hp, start, end, length: int):
        return scan_iterations(self, carry, hp, start, end, length)


def init_carry(task, learner, seed, hp) -> Carry:
    """Learner state, per-seed task state and the seed's key (shared by all runners)."""
    key = jax.random.PRNGKey(seed)
    k_task, k_learner = jax.random.split(jax.random.fold_in(key, -1 & 0x7FFFFFFF))
    return Carry(learner.init(k_learner, hp), task.init(k_task), key)


def scan_iterations(experiment, carry: Carry, hp, start, end, length: int):
    """Iterations start, start + 1, ... of `experiment.iteration` as one lax.scan of
    `length` steps; steps at or past `end` leave the carry as it is (their metrics
    are zeros, dropped by the runner), so one executable serves every chunk."""
    ts = start + jnp.arange(length, dtype=jnp.int32)

    def body(c, t):
        shapes = jax.eval_shape(lambda: experiment.iteration(c, hp, t)[1])
        skip = lambda: (c, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes))  # noqa: E731
        return jax.lax.cond(t < end, lambda: experiment.iteration(c, hp, t), skip)

    return jax.lax.scan(body, carry, ts)


def default_block(platform: str | None = None) -> int:
    """(Sweep point, seed) pairs per compiled batch: 1 on a CPU (vmapping seeds
    does not pay there: every seed's dual solve would run as long as the slowest
    one's), 256 on an accelerator, where a block's time is set by the latency of
    the solver's loop iterations more than by its width (H100, docs/bench/
    gpu_blocks_*_h100.json: puddle world, 100 seeds 0.96x of one vmapped block,
    10,000 seeds 0.04x, so large sweeps want a larger --block; width 4096 made
    pendulum-inf at 10 seeds 0.13x)."""
    platform = platform or jax.default_backend()
    return 1 if platform == "cpu" else 256


@dataclasses.dataclass
class BatchedRun:
    """Compiled init/chunk functions of an experiment over one block of `block`
    (sweep point, seed) pairs: `init(seeds (W,), hp {k: (W,)})` and
    `chunk(carry, hp, start, end, length)`, compiled ahead of time per device. Every
    block of a run, on any local device, runs the same executable, so a pair's
    numbers never depend on its neighbours."""

    experiment: Experiment
    block: int
    hp_keys: tuple[str, ...]

    def __post_init__(self):
        exp = self.experiment
        self._init = jax.jit(jax.vmap(exp.init))
        self._chunk = jax.jit(
            jax.vmap(exp.chunk, in_axes=(0, 0, None, None, None)), static_argnums=4
        )
        self._executables: dict = {}
        self._spec_cache: dict = {}
        self._working: dict = {}

    def _specs(self, device):
        """Abstract (seeds, hp, carry) of one block on `device` (init traced once)."""
        if device not in self._spec_cache:
            self._spec_cache[device] = self._abstract(device)
        return self._spec_cache[device]

    def _abstract(self, device):
        sharding = jax.sharding.SingleDeviceSharding(device)
        seeds = jax.ShapeDtypeStruct((self.block,), jnp.int32, sharding=sharding)
        hp = {k: jax.ShapeDtypeStruct((self.block,), jnp.float32, sharding=sharding)
              for k in self.hp_keys}
        carry = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding),
            jax.eval_shape(self._init, seeds, hp),
        )
        return seeds, hp, carry

    def carry_bytes(self) -> int:
        """Bytes of the carry of one block (before compiling anything)."""
        _, _, carry = self._specs(jax.local_devices()[0])
        return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(carry))

    def executable(self, what: str, device, length: int = 0):
        """The compiled `init` or `chunk` (of `length` iterations) for `device`."""
        key = (what, device, length)
        if key not in self._executables:
            seeds, hp, carry = self._specs(device)
            if what == "init":
                lowered = self._init.lower(seeds, hp)
            else:
                start = jax.ShapeDtypeStruct((), jnp.int32, sharding=seeds.sharding)
                lowered = self._chunk.lower(carry, hp, start, start, length)
            self._executables[key] = lowered.compile()
        return self._executables[key]

    def working_bytes(self, length: int) -> int:
        """XLA's estimate of the memory one chunk call of one block needs beyond its
        input carry: temporaries and the metrics it returns (asked once per length:
        the analysis costs as much as a short run)."""
        if length not in self._working:
            exe = self.executable("chunk", jax.local_devices()[0], length)
            mem = exe.memory_analysis()
            self._working[length] = 0 if mem is None else int(
                mem.temp_size_in_bytes + max(0, mem.output_size_in_bytes - self.carry_bytes()))
        return self._working[length]

    def init(self, seeds, hp, device) -> Carry:
        """The initial carry of one block; seeds (W,) and hp {k: (W,)} on `device`."""
        return self.executable("init", device)(seeds, hp)

    def chunk(self, carry, hp, start, end, length: int, device):
        """Iterations start .. end - 1 (end - start <= length) of one block; hp, start
        and end (int32 scalars) on `device`."""
        return self.executable("chunk", device, length)(carry, hp, start, end)


@functools.lru_cache(maxsize=32)
def compiled(experiment: Experiment, block: int, hp_keys: tuple[str, ...]) -> BatchedRun:
    """The compiled functions of an experiment, built once per (hashable) experiment,
    block width and set of hyperparameter names."""
    return BatchedRun(experiment, block, hp_keys)


def _flag(metrics, key, shape):
    """Per (sweep point, seed, iteration): the entries of metrics[key], flattened."""
    x = np.asarray(metrics[key])
    return x.reshape(shape + (-1,))


class PhysicsError(RuntimeError):
    """A rollout produced non-finite simulator states."""


class TaskError(RuntimeError):
    """A task returned a non-finite reward."""


class ResourceError(RuntimeError):
    """A run would need more memory than the device has."""


class RewardModelError(RuntimeError):
    """The reward model's GP could not factorise its Gram matrix (active reward learning)."""


class ClippingWarning(UserWarning):
    """Most actions of a run were clipped to TaskBase's default box (`clipping_warnings`)."""


CLIPPED_WARNING = 0.5  # a point whose mean `clipped` fraction exceeds this is warned of


def default_box(task) -> bool:
    """Whether `task` has TaskBase's action box [-1, 1] per dimension: it sets neither
    action_low/action_high nor clip of its own (a box it sets is its actions' range)."""
    return isinstance(task, TaskBase) and all(
        getattr(type(task), k, None) is TaskBase.__dict__[k] for k in ("action_low", "action_high", "clip"))


def clipping_warnings(metrics: dict, task, labels=None, name: str | None = None) -> list[str]:
    """A message if the points (P of the metrics (P, S, T)) of a task on the default box
    (`default_box`) had more than CLIPPED_WARNING of their action entries (the metric
    `clipped`, averaged over seeds and iterations) clipped: the box is then not the range of
    the task's actions. A task with a box of its own is not warned of (the torque-limited
    pendulum clips most of its commands by design); neither is a run without `clipped`."""
    if "clipped" not in metrics or np.size(metrics["clipped"]) == 0 or not default_box(task):
        return []
    x = np.asarray(metrics["clipped"], float)
    share = x.reshape(x.shape[0], -1).mean(axis=1)
    bad = [i for i, f in enumerate(share) if f > CLIPPED_WARNING]
    if not bad:
        return []
    name = name or task.name
    labels = labels if labels is not None else [str(i) for i in range(len(share))]
    if len(share) == 1:
        what = f"{share[0]:.0%} of the sampled action entries"
    else:
        what = "most sampled action entries at " + ", ".join(f"point {labels[i]!r} ({share[i]:.0%})" for i in bad)
    return [f"task {name!r}: {what} were clipped to the default action box [-1, 1] (the task sets "
            "no box of its own), so most samples act as the box's edges; set action_low/action_high "
            "on the task (properties of its class) to the range its actions need"]


def first_nonfinite(rewards: jax.Array) -> jax.Array:
    """(sample, decision step) of the first non-finite entry of rewards (N,) or
    (N, K), or (-1, -1) when all are finite (the metric `bad_reward`)."""
    bad = ~jnp.isfinite(rewards.reshape(rewards.shape[0], -1))
    flat = jnp.argmax(bad.reshape(-1))
    k = bad.shape[1]
    where = jnp.stack([flat // k, jnp.where(rewards.ndim > 1, flat % k, -1)]).astype(jnp.int32)
    return jnp.where(jnp.any(bad), where, jnp.full((2,), -1, jnp.int32))


def _earliest(mask):
    """(p, s, t) of the first True of a (P, S, T) mask, earliest iteration first."""
    where = np.argwhere(mask)
    return tuple(int(i) for i in where[np.argmin(where[:, 2])])


def check_finite(metrics: dict, start: int, seeds, labels, task: str = "the task") -> None:
    """Raise PhysicsError, RewardModelError, TaskError or SolverError naming sweep point,
    seed and iteration (and the decision step or sample) of the first failure."""
    shape = np.asarray(metrics["reward"]).shape[:3]
    if "gp_ok" in metrics:
        ok = _flag(metrics, "gp_ok", shape).astype(bool).all(axis=-1)
        if not ok.all():
            p, s, t = _earliest(~ok)
            raise RewardModelError(
                f"sweep point {labels[p]!r}, seed {int(seeds[s])}, iteration {start + t}: the "
                "reward model's Gram matrix K + βI did not factorise even with the largest "
                "jitter (hireps_jax.arl.gp: JITTER escalated up to θ0²), which a finite kernel "
                "never needs: look for non-finite outcomes of the task (its `outcome` for these "
                "actions) or ratings, the usual cause."
            )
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
    if "bad_reward" in metrics:
        where = np.asarray(metrics["bad_reward"])
        if (where[..., 0] >= 0).any():
            p, s, t = _earliest(where[..., 0] >= 0)
            sample, step = (int(x) for x in where[p, s, t])
            at = f"sample {sample}" + (f", decision step {step}" if step >= 0 else "")
            raise TaskError(
                f"sweep point {labels[p]!r}, seed {int(seeds[s])}, iteration {start + t}: "
                f"task {task} returned a non-finite reward ({at}). Fix the task's reward "
                "for these actions, or narrow its action box (actions are clipped to it)."
            )
    if "reward_eval" in metrics and not np.isfinite(metrics["reward_eval"]).all():
        finite = np.isfinite(np.asarray(metrics["reward_eval"]).reshape(shape + (-1,)))
        p, s, t = _earliest(~finite.all(axis=-1))
        raise TaskError(
            f"sweep point {labels[p]!r}, seed {int(seeds[s])}, iteration {start + t}: task "
            f"{task} returned a non-finite reward for the mean policy's evaluation."
        )
    bad = ~np.isfinite(np.asarray(metrics["reward"]))
    for key in ("eta", "dual"):
        if key in metrics:
            bad |= ~np.isfinite(_flag(metrics, key, shape)).all(axis=-1)
    if "converged" in metrics:
        bad |= ~_flag(metrics, "converged", shape).astype(bool).all(axis=-1)
    if not bad.any():
        return
    p, s, t = _earliest(bad)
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


@dataclasses.dataclass
class _Blocks:
    """The P × S (sweep point, seed) pairs of a run, point-major, padded with
    copies of the last pair into `n` blocks of `width`, block b on device b mod D."""

    seeds: np.ndarray
    hp: dict
    width: int

    def __post_init__(self):
        self.points = len(next(iter(self.hp.values()))) if self.hp else 1
        self.n_seeds = len(self.seeds)
        pairs = self.points * self.n_seeds
        self.n = -(-pairs // self.width)
        self.index = np.minimum(np.arange(self.n * self.width), pairs - 1).reshape(self.n, self.width)
        self.pair_seeds = np.tile(self.seeds, self.points)[self.index]
        self.pair_hp = {k: np.repeat(v, self.n_seeds)[self.index] for k, v in self.hp.items()}
        local = jax.local_devices()
        self.devices = [local[b % len(local)] for b in range(self.n)]
        self.hp_on_device = [
            jax.device_put({k: v[b] for k, v in self.pair_hp.items()}, self.devices[b])
            for b in range(self.n)
        ]

    def scalars(self, *values) -> dict:
        """int32 device scalars of `values`, per device."""
        return {d: jax.device_put([np.int32(v) for v in values], d) for d in set(self.devices)}

    def split(self, tree) -> list:
        """A (P, S, ...) pytree as one (W, ...) pytree per block."""
        pairs = self.points * self.n_seeds
        flat = jax.tree.map(lambda x: np.asarray(x).reshape((pairs,) + np.shape(x)[2:]), tree)
        return [jax.tree.map(lambda x: x[self.index[b]], flat) for b in range(self.n)]

    def join(self, trees: list):
        """One (W, ...) pytree per block back to (P, S, ...) numpy arrays."""
        pairs = self.points * self.n_seeds

        def cat(*xs):
            x = np.concatenate([np.asarray(x) for x in xs])[:pairs]
            return x.reshape((self.points, self.n_seeds) + x.shape[1:])

        return jax.tree.map(cat, *trees)


IN_FLIGHT = 2  # block calls queued per device before the oldest is waited for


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
    block: int | None = None,
    desc: str = "",
    warn_clipping: bool = True,
):
    """Run `iterations` iterations for every (sweep point, seed), `chunk` at a time.

    The P × S pairs run in blocks of `block` (default `default_block()`) through
    one compiled program per block shape, spread over the local devices, so a
    pair's numbers depend only on its seed, its hyperparameters and the block
    width, never on the other pairs. Compilation comes first (shown with
    `progress`); then, before anything runs, a run that would not fit in memory
    raises ResourceError. Waiting for a chunk polls, so Ctrl-C
    (KeyboardInterrupt) arrives within a fraction of a second; the chunks that
    finished have been passed to `on_chunk` by then.

    Args:
      hp: dict of (P,) arrays (or scalars, broadcast to P = 1).
      carry/start: resume from a saved (P, S, ...) carry at iteration `start`.
      on_chunk: called after each chunk with (next iteration, carry, metrics so far),
        e.g. to checkpoint.
      desc: what the progress display calls this run (e.g. "group 2/3").
      warn_clipping: a ClippingWarning (`warnings.warn`) if most actions of a point were
        clipped to the default box of a task that sets none (`clipping_warnings`).
    Returns:
      (metrics dict of numpy arrays (P, S, T, ...), final carry (P, S, ...)).
    """
    hp = {k: np.atleast_1d(np.asarray(v, np.float32)) for k, v in hp.items()}
    p = max(len(v) for v in hp.values()) if hp else 1
    hp = {k: np.broadcast_to(v, (p,)) for k, v in hp.items()}
    labels = labels if labels is not None else [str(i) for i in range(p)]
    seeds = np.asarray(seeds, np.int32).reshape(-1)
    if len(seeds) == 0:
        raise ValueError("run: no seeds given")
    if chunk < 1 or (block is not None and block < 1):
        raise ValueError(f"run: chunk and block must be at least 1 (got {chunk}, {block})")
    if start and carry is None:
        raise ValueError(f"run: start = {start} needs the carry saved at that iteration")
    blocks = _Blocks(seeds, hp, block or default_block())
    batched = compiled(experiment, blocks.width, tuple(sorted(hp)))
    length = min(chunk, iterations)  # one executable for every chunk, the last one too
    _prepare(batched, blocks, length if start < iterations else 0, carry is None, progress, desc)
    if carry is None:
        carries = [
            batched.init(jax.device_put(blocks.pair_seeds[b], blocks.devices[b]),
                         blocks.hp_on_device[b], blocks.devices[b])
            for b in range(blocks.n)
        ]
    else:
        carries = blocks.split(carry)
    parts: list[dict] = []
    bar = _progress(iterations, start, progress, desc)
    t = start
    try:
        while t < iterations:
            end = min(t + length, iterations)
            carries, metrics = _run_chunk(batched, blocks, carries, t, end, length, bar)
            metrics = {k: v[:, :, : end - t] for k, v in metrics.items()}
            check_finite(metrics, t, seeds, labels, experiment.task.name)
            parts.append(metrics)
            t = end
            if on_chunk is not None:
                on_chunk(t, blocks.join(carries), _concat(parts))
    finally:
        if bar is not None:
            bar.close()
    metrics = _concat(parts)
    for message in clipping_warnings(metrics, experiment.task, labels) if warn_clipping else ():
        warnings.warn(message, ClippingWarning, stacklevel=2)
    return metrics, blocks.join(carries)


def _run_chunk(batched, blocks, carries, t, end, length, bar):
    """Iterations t .. end - 1 of every block, at most IN_FLIGHT calls queued per device."""
    outs, limit, step = [], IN_FLIGHT * len(set(blocks.devices)), (end - t) / blocks.n
    bounds = blocks.scalars(t, end)
    call = _from_worker if getattr(batched.experiment, "waits_on_host", False) else _direct
    for b in range(blocks.n):
        if b >= limit:
            _wait(outs[b - limit], bar, step)
        dev = blocks.devices[b]
        start_end = bounds[dev]
        outs.append(call(batched.chunk, carries[b], blocks.hp_on_device[b], start_end[0], start_end[1],
                         length, dev))
    for out in outs[max(0, blocks.n - limit):]:
        _wait(out, bar, step)
    metrics = blocks.join([jax.tree.map(np.asarray, o[1]) for o in outs])
    return [o[0] for o in outs], metrics


POLL = 0.02  # seconds between checks for Ctrl-C while a block call runs


def _direct(fn, *args):
    return fn(*args)


def _from_worker(fn, *args):
    """fn(*args) from a worker thread while this one waits (`_in_thread`, which lets
    Ctrl-C through): for an experiment whose host callback waits (a person's rating,
    `waits_on_host`), which the CPU runs in the calling thread, and the whole call with
    it, beyond the reach of a signal handler."""
    return _in_thread(lambda: fn(*args), False, "")


def _wait(tree, bar, advance):
    """Block until `tree` is computed: a helper thread blocks on the arrays, and the
    main thread waits on its event, which returns the moment the call is done (no
    polling delay) and lets Ctrl-C through every POLL seconds."""
    done = threading.Event()

    def block():
        try:
            jax.block_until_ready(tree)
        finally:  # a failed call raises again where its arrays are read
            done.set()

    threading.Thread(target=block, daemon=True).start()
    while not done.wait(POLL):
        pass
    if bar is not None:
        bar.update(advance)


def _prepare(batched, blocks, length, need_init, progress, desc):
    """Compile what the run needs (in a worker thread, so the display ticks and
    Ctrl-C works) and refuse a run that would not fit in memory."""
    devices = sorted(set(blocks.devices), key=lambda d: d.id)
    carry = batched.carry_bytes()
    _check_memory(carry, 0, blocks, devices)
    jobs = [("init", d, 0) for d in devices if need_init]
    jobs += [("chunk", d, length) for d in devices if length]
    _in_thread(lambda: [batched.executable(*job) for job in jobs], progress, desc)
    if length:
        _check_memory(carry, batched.working_bytes(length), blocks, devices)


def _check_memory(carry, working, blocks, devices):
    """Peak per device: the carries of its blocks, old and new while a chunk runs,
    plus XLA's temporaries and outputs of the calls in flight. Host devices share
    the host's memory."""
    shared = devices[0].platform == "cpu"
    n_dev = 1 if shared else len(devices)
    blocks_here = -(-blocks.n // (1 if shared else len(devices)))
    in_flight = min(IN_FLIGHT * (len(devices) if shared else 1), blocks_here)
    need = 2 * blocks_here * carry + in_flight * working
    available = _available_bytes(devices[0])
    if available is None or need <= 0.9 * available:
        return
    gib = 2.0**30
    where = "the host" if shared else f"each of {n_dev} {devices[0].platform} device(s)"
    raise ResourceError(
        f"the run needs about {need / gib:.1f} GiB on {where} ({blocks.n} block(s) of "
        f"{blocks.width} (point, seed) pair(s): carry {carry / gib:.2f} GiB per block"
        + (f", {working / gib:.2f} GiB working memory per chunk call" if working else "")
        + f"), more than 90 % of the {available / gib:.1f} GiB available. Lower "
        "samples_per_iteration, algorithm.reuse, algorithm.max_steps, chunk, or the number "
        "of seeds and sweep points."
    )


def _available_bytes(device) -> int | None:
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
        return None
    found = []
    try:
        with open("/proc/meminfo") as meminfo:
            found += [int(line.split()[1]) * 1024 for line in meminfo if line.startswith("MemAvailable:")]
    except OSError:
        pass
    try:  # a cgroup (container) limit below the host's memory
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        if limit.isdigit():
            found.append(int(limit) - used)
    except (OSError, ValueError):
        pass
    return min(found) if found else None


def _in_thread(fn, progress: bool, desc: str):
    """fn() in a worker thread, under the caller's (thread-local) x64 and matmul
    precision settings; the caller's thread shows the elapsed time."""
    x64, precision = jax.config.jax_enable_x64, jax.config.jax_default_matmul_precision

    def work():
        with jax.enable_x64(x64), jax.default_matmul_precision(precision):
            return fn()

    pool = concurrent.futures.ThreadPoolExecutor(1)
    future = pool.submit(work)
    pool.shutdown(wait=False)  # an interrupt must not wait for the compiler
    what, tty = f"compiling {desc or 'the run'} …", sys.stderr.isatty()
    t0, shown = time.monotonic(), False
    while True:
        try:
            result = future.result(timeout=0.25)
            break
        except concurrent.futures.TimeoutError:
            if progress and (tty or not shown) and time.monotonic() - t0 > 1.0:
                line = f"\r{what} {time.monotonic() - t0:.0f} s" if tty else what
                print(line, end="" if tty else "\n", file=sys.stderr, flush=True)
                shown = True
    if shown:
        print(f"\r{what} done in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    return result


def _concat(parts):
    if not parts:
        return {}
    return {k: np.concatenate([m[k] for m in parts], axis=2) for k in parts[0]}


def _progress(total, start, enabled, desc=""):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, unit="it", desc=desc or "iterations",
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total} it "
                           "[{elapsed}<{remaining}]")
