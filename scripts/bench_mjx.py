"""Physics throughput of the step-based robot tasks (pendulum, ball-beam, hockey).

For each task and batch size B, one decision (`task.step`: pendulum d = 5 control
steps of 10 ms, ball-beam a 0.5 s servo target, hockey one 2.2 s strike) for B
environments at once, timed after compilation (repeated for >= 0.5 s, fastest
kept):
  mjx       jit(vmap(task.step)) with physics="mjx" (mjx.step in lax loops)
  mujoco    the same with physics="mujoco" (mujoco.rollout through pure_callback,
            all threads; the whole batch in one callback per rollout)
  analytic  the pendulum's / ball-beam's JAX model (their default), for reference
  mj_step   plain mujoco.mj_step in a Python loop over the B environments, the
            same number of physics steps per decision with the control held; timed
            on min(B, --loop-rows) environments and scaled linearly to B (a
            sequential loop's cost is proportional to B)
Reported: decisions/s (B / time) and physics steps/s, and each backend's speed
relative to the mj_step loop. MJX runs on CPU here; on a GPU the picture flips.

`--learning`: whole learning iterations (rollouts + update + evaluation, one
jit over scan × vmap) per second for pendulum-inf (configs/pendulum_inf.toml,
5 sub-policies) and hockey (configs/hockey.toml, time-indexed) with 10 and 100
seeds on each physics backend, timed after a first compiled iteration.

    .venv/bin/python scripts/bench_mjx.py --quick
    .venv/bin/python scripts/bench_mjx.py --out docs/bench/mjx_cpu.json
    .venv/bin/python scripts/bench_mjx.py --learning --out docs/bench/learning_cpu.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import hireps_envs.hockey

from hireps_jax import registry
import hireps_jax  # noqa: F401  (CPU XLA flags, incl. the MJX hang fix, before jax starts)
from hireps_jax.experiment import build, config, runner
from hireps_jax.experiment.store import atomic_write_bytes, environment_record

TASKS = ("pendulum", "ball-beam", "hockey")


def _physics_steps(task) -> int:
    name = type(task).__name__
    if name == "Pendulum":
        return task.d * task.substeps
    if name == "BallBeam":
        return task.n_control * task.substeps
    return task.n_steps


def _timed(fn, min_time=0.5, max_reps=50):
    jax.block_until_ready(fn())  # compile / warm up
    best, total, reps = float("inf"), 0.0, 0
    while (total < min_time and reps < max_reps) or reps < 2:
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        dt = time.perf_counter() - t0
        best, total, reps = min(best, dt), total + dt, reps + 1
    return best


def _batch(task, b):
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    ts = task.init(keys[0])
    env = jax.vmap(task.reset, (0, None))(keys, ts)
    lo, hi = jnp.asarray(task.action_low), jnp.asarray(task.action_high)
    actions = lo + (hi - lo) * jax.random.uniform(jax.random.PRNGKey(1), (b, task.action_dim))
    if type(task).__name__ == "Hockey":  # strikes that do reach the target puck
        actions = jnp.broadcast_to(jnp.array(hireps_envs.hockey.HOME + (0, -1.0, 0, 0, 0, -2.5, 0)), actions.shape)
    return keys, ts, env, actions


def bench_jax(task, b):
    keys, ts, env, actions = _batch(task, b)
    step = jax.jit(jax.vmap(task.step, (0, None, 0, 0)))
    t0 = time.perf_counter()
    jax.block_until_ready(step(keys, ts, env, actions))
    compile_s = time.perf_counter() - t0
    return _timed(lambda: step(keys, ts, env, actions)), compile_s


def bench_mj_step(task, b, loop_rows):
    sim = task.simulator
    model = sim.model
    keys, _, env, actions = _batch(task, min(b, loop_rows))
    n = _physics_steps(task)
    if type(task).__name__ == "Hockey":
        qpos = np.tile([0.5, 0.0, 0.04, 0.0, 1.2, 0.0, 0.04, 0.0], (len(keys), 1))
        qvel = np.zeros_like(qpos)
        qvel[:, 0] = 2.0
    else:
        qpos, qvel = np.asarray(env.qpos, np.float64), np.asarray(env.qvel, np.float64)
    ctrl = np.asarray(actions)[:, : model.nu] if model.nu else np.zeros((len(keys), 0))
    datas = [mujoco.MjData(model) for _ in range(len(keys))]

    def run():
        for i, d in enumerate(datas):
            d.qpos[:], d.qvel[:], d.time = qpos[i], qvel[i], 0.0
            d.ctrl[:] = ctrl[i]
            for _ in range(n):
                mujoco.mj_step(model, d)

    t0 = time.perf_counter()
    run()
    once = time.perf_counter() - t0
    best = min(once, _timed(run, min_time=0.3, max_reps=3)) if once < 1.0 else once
    return best * b / len(keys)


LEARNING = {  # name -> (config, variant, backends)
    "pendulum-inf": ("pendulum_inf.toml", "5 sub-policies", ("analytic", "mjx", "mujoco")),
    "hockey": ("hockey.toml", "time-indexed HiREPS", ("mjx", "mujoco")),
}


def bench_learning(seeds_list, iterations, record, out, names=tuple(LEARNING)):
    results = record["results"]
    for name in names:
        cfg_file, variant, backends = LEARNING[name]
        for backend in backends:
            cfg = config.variants(config.load(ROOT / "configs" / cfg_file))[variant]
            cfg = config.validate(cfg.model_dump(exclude={"variants"}), {"task.physics": backend})
            exp = build.experiment(cfg)
            hp = build.hyperparameters(cfg, exp.learner)
            for n_seeds in seeds_list:
                seeds = np.arange(n_seeds)
                t0 = time.perf_counter()
                # compile + one chunk, then the timed second chunk (the same executable)
                _, carry = runner.run(exp, seeds, hp, iterations, chunk=iterations)
                first = time.perf_counter() - t0
                t0 = time.perf_counter()
                runner.run(exp, seeds, hp, 2 * iterations, chunk=iterations, carry=carry,
                           start=iterations)
                dt = time.perf_counter() - t0
                res = {"task": name, "backend": backend, "seeds": n_seeds, "iterations": iterations,
                       "seconds": dt, "iterations_per_s": iterations / dt,
                       "iteration_seeds_per_s": iterations * n_seeds / dt,
                       "first_chunk_s": first}
                results.append(res)
                print(f"{name:12s} {backend:8s} {n_seeds:4d} seeds: {iterations / dt:8.3f} it/s, "
                      f"{iterations * n_seeds / dt:9.1f} it·seeds/s (first chunk incl. "
                      f"compile {first:.1f} s)", flush=True)
                _write(out, record, quiet=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="batches 1 and 32 only")
    ap.add_argument("--batches", type=int, nargs="+", default=None)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    ap.add_argument("--backends", nargs="+", default=["mjx", "mujoco", "analytic"],
                    choices=["mjx", "mujoco", "analytic"])
    ap.add_argument("--loop-rows", type=int, default=None,
                    help="environments the mj_step loop really runs (default 64, quick 8)")
    ap.add_argument("--out", type=Path, default=None, help="write a JSON record here")
    ap.add_argument("--learning", action="store_true",
                    help="learning iterations/s of pendulum-inf and hockey instead")
    ap.add_argument("--seeds", type=int, nargs="+", default=[10, 100])
    ap.add_argument("--iterations", type=int, default=2, help="timed iterations (--learning)")
    ap.add_argument("--learning-tasks", nargs="+", default=list(LEARNING), choices=list(LEARNING))
    args = ap.parse_args(argv)
    batches = args.batches or ([1, 32] if args.quick else [1, 32, 256, 1024])
    loop_rows = args.loop_rows or (8 if args.quick else 64)

    record = {
        "benchmark": "bench_mjx",
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "argv": sys.argv[1:],
        **environment_record(),
        "mujoco": {k: metadata.version(k) for k in ("mujoco", "mujoco-mjx")},
        "jax_backend": jax.default_backend(),
        "results": [],
    }
    print(f"jax {jax.__version__} ({jax.default_backend()}), mujoco {mujoco.__version__}, "
          f"{record['host']['cpus']} CPUs: {record['host']['cpu']}")
    if args.learning:
        bench_learning(args.seeds, args.iterations, record, args.out, args.learning_tasks)
        _write(args.out, record)
        return
    print(f"{'task':10s} {'backend':9s} {'B':>5s} {'decisions/s':>12s} {'phys steps/s':>13s} "
          f"{'x mj_step':>9s} {'compile s':>9s}")
    for name in args.tasks:
        for b in batches:
            base_task = registry.make(name, physics="mujoco")
            n = _physics_steps(base_task)
            loop_s = bench_mj_step(base_task, b, loop_rows)
            rows = [("mj_step", loop_s, 0.0)]
            for backend in args.backends:
                if backend == "analytic" and name == "hockey":
                    continue
                t, c = bench_jax(registry.make(name, physics=backend), b)
                rows.append((backend, t, c))
            for backend, t, c in rows:
                res = {
                    "task": name, "backend": backend, "batch": b, "seconds_per_decision": t,
                    "decisions_per_s": b / t, "physics_steps_per_s": b * n / t,
                    "speedup_vs_mj_step": loop_s / t, "compile_s": c,
                    "physics_steps_per_decision": n,
                }
                record["results"].append(res)
                print(f"{name:10s} {backend:9s} {b:5d} {b / t:12.1f} {b * n / t:13.3g} "
                      f"{loop_s / t:9.2f} {c:9.1f}", flush=True)
            _write(args.out, record, quiet=True)  # keep what is measured if a later row hangs
    _write(args.out, record)


def _write(out, record, quiet=False):
    if out:
        atomic_write_bytes(Path(out), json.dumps(record, indent=1).encode())
        if not quiet:
            print(f"wrote {out}")


if __name__ == "__main__":
    main()
