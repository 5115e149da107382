"""Throughput of episodic HiREPS: learning iterations × seeds per second.

JAX side: the runner of hireps_jax/experiment/runner.py with a fresh
`Experiment` on the quadratic bandit (`registry.make("quadratic", action_dim=D)`),
the iterations one `lax.scan` (chunk = iterations). 1 option
is REPS (`hireps.reps`: O = 1, entropy bound off), 20 options HiREPS with the
relative entropy bound (κ = 0.9) and random initial option means. Timed after
compilation, on a second run of the same iterations (short runs are repeated for
up to 0.5 s and the fastest is kept, on both sides):
  run()  `run(...)` with a fresh `Experiment`, once to compile, then the timed
         second call, at the default block width (every seed its own call of
         one compiled program on a CPU: a seed's numbers never depend on the
         others);
  vmap   the same with all seeds vmapped in one block, for the ratio
         run()/vmap: the cost (or gain) of running seeds in fixed blocks.

NumPy reference (1 option only): plain episodic REPS written here, one seed and
one iteration at a time in Python: Gaussian N(μ, Σ) with full covariance, the
REPS dual g(η) = ηε + η log 1/N Σ exp(R_i/η) minimised by
scipy.optimize.minimize(method="L-BFGS-B") with η > 0 and the analytic
gradient, and the weighted ML update of μ and Σ (with the same covariance
safeguards as the JAX sub-policy fit); BLAS single-threaded (OPENBLAS_NUM_THREADS
= 1 unless set: threaded OpenBLAS made each tiny scipy call several times slower
on a busy 2-core machine). For 20 options the ratio is taken against the
1-option NumPy reference with the same D, N and seeds (there is no NumPy HiREPS
here).

    .venv/bin/python scripts/bench_episodic.py --quick            # small subset
    .venv/bin/python scripts/bench_episodic.py                    # full grid
    .venv/bin/python scripts/bench_episodic.py --seeds 100        # grid at 100 seeds only
    .venv/bin/python scripts/bench_episodic.py --device-report    # puddle world, 1k/10k seeds
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# Single-threaded BLAS for the NumPy reference's tiny matrices (set before numpy
# loads; XLA does not use it). Threaded OpenBLAS made every scipy L-BFGS-B call
# several times slower on a busy 2-core machine. An explicit setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import hireps_jax  # noqa: E402,F401  (sets the XLA flags before jax starts)
from hireps_jax.experiment import store  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from hireps_jax import registry  # noqa: E402
from hireps_jax import hireps  # noqa: E402
from hireps_jax.experiment import runner  # noqa: E402
from hireps_jax.experiment.runner import Experiment, SolverError, run  # noqa: E402

OPTIONS = (1, 20)
ACTION_DIMS = (2, 10, 50)
SAMPLES = (10, 50)
SEEDS = (1, 10, 100)
ITERATIONS = 20
QUICK = dict(options=(1, 20), dims=(10,), samples=(10,), seeds=(10, 100), iterations=10)
EPSILON = 1.0
INIT_STD = 1.0


# --- JAX --------------------------------------------------------------------------


def make_learner(options: int, action_dim: int, samples: int):
    if options == 1:
        return hireps.reps(action_dim, samples_per_iteration=samples)
    return hireps.HiREPS(action_dim, n_options=options, samples_per_iteration=samples)


def jax_hp(learner, options: int, init_std: float = INIT_STD, init_mean_std: float | None = None):
    hp = dict(learner.hyperparameters())
    hp.update(epsilon=EPSILON, init_std=init_std)
    if init_mean_std is None:
        init_mean_std = 0.0 if options == 1 else 1.0  # distinct option means (§2.9.2)
    hp["init_mean_std"] = init_mean_std
    return hp


def _repeat(timed_call, budget: float = 0.5, most: int = 5):
    """Call `timed_call() -> (seconds, result)` until `budget` seconds or `most`
    calls are spent; the fastest call (short runs are noisy on a shared machine)."""
    best, result, spent, calls = float("inf"), None, 0.0, 0
    while calls < most and (calls == 0 or spent < budget):
        seconds, res = timed_call()
        if seconds < best:
            best, result = seconds, res
        spent, calls = spent + seconds, calls + 1
    return best, result


def time_jax(task, learner, samples: int, seeds: int, iterations: int, hp: dict) -> dict:
    """Throughput of the runner after compilation, at two block widths.

    `run`: `run(...)` with a fresh `Experiment`, chunk = iterations and the
    default block width (`runner.default_block()`: every seed its own call on a
    CPU), once to compile, then timed on a second call. `vmap`: the same with
    all seeds in one block (one vmapped program, as before the runner cut seeds
    into fixed blocks): what the batch-independence of the default costs or
    saves.
    """
    seed_ids = np.arange(seeds)
    result = dict(error=None, block=runner.default_block())

    def run_once(block):
        t0 = time.perf_counter()
        try:
            metrics, _ = run(Experiment(task, learner, samples), seed_ids, hp, iterations,
                             chunk=iterations, block=block)
        except SolverError as err:  # the computation ran; report the time anyway
            metrics, result["error"] = None, str(err)
        return time.perf_counter() - t0, metrics

    first, _ = run_once(None)
    seconds, metrics = _repeat(lambda: run_once(None))
    result.update(first_s=first, run_seconds=seconds, run_throughput=iterations * seeds / seconds)
    run_once(seeds)  # compile the one-block program
    vmap_s, vmapped = _repeat(lambda: run_once(seeds))
    result.update(vmap_seconds=vmap_s, vmap_throughput=iterations * seeds / vmap_s)
    metrics = metrics if metrics is not None else vmapped
    if metrics is None:
        return result
    result["final_reward_eval"] = float(np.mean(metrics["reward_eval"][..., -1]))
    if "converged" in metrics:
        result["converged"] = float(np.mean(metrics["converged"]))
    if "solver_iterations" in metrics:
        result["solver_iterations_mean"] = float(np.asarray(metrics["solver_iterations"]).mean())
    return result


# --- NumPy/SciPy reference REPS ---------------------------------------------------


def reps_weights(rewards: np.ndarray, epsilon: float) -> np.ndarray:
    """Episodic REPS weights exp(R_i/η) / Σ exp(R_j/η) with η the dual minimiser."""
    r = rewards - rewards.mean()
    std = r.std()
    r = r / std if std > 1e-12 * (1.0 + abs(rewards.mean())) else r
    adv = r - r.max()  # ≤ 0: exp never overflows
    n = len(r)

    def dual(x):
        eta = x[0]
        z = np.exp(adv / eta)
        s = z.sum()
        w = z / s
        g = eta * epsilon + eta * np.log(s / n) + r.max()
        dg = epsilon + np.log(s / n) - np.dot(w, adv) / eta
        return g, np.array([dg])

    res = minimize(dual, x0=np.array([1.0]), jac=True, method="L-BFGS-B",
                   bounds=[(1e-8, 1e8)])
    z = np.exp(adv / res.x[0])
    return z / z.sum()


def numpy_reps(action_dim: int, samples: int, seeds: int, iterations: int,
               epsilon: float = EPSILON, init_std: float = INIT_STD,
               cov_prior: float = 1.0, cov_floor: float = 1e-8) -> dict:
    """REPS on the quadratic bandit r(a) = -|a - a*|², seeds and iterations looped in Python."""
    task = registry.make("quadratic", action_dim=action_dim)
    _, target = task._coefficients()  # a* = b for context_dim = 0
    target = target.astype(np.float64)
    eye = np.eye(action_dim)
    final = []
    t0 = time.perf_counter()
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        mu = np.zeros(action_dim)
        cov = init_std**2 * eye
        for _ in range(iterations):
            chol = np.linalg.cholesky(cov)
            actions = mu + rng.standard_normal((samples, action_dim)) @ chol.T
            rewards = -np.sum((actions - target) ** 2, axis=1)
            w = reps_weights(rewards, epsilon)
            mu = w @ actions
            diff = actions - mu
            cov_ml = (w[:, None] * diff).T @ diff
            n_eff = 1.0 / np.sum(w**2)
            cov = (n_eff * cov_ml + cov_prior * cov) / (n_eff + cov_prior)
            cov = 0.5 * (cov + cov.T) + cov_floor * eye
            reward_eval = -np.sum((mu - target) ** 2)
        final.append(reward_eval)
    seconds = time.perf_counter() - t0
    return dict(seconds=seconds, throughput=iterations * seeds / seconds,
                final_reward_eval=float(np.mean(final)))


# --- reporting --------------------------------------------------------------------


def meta(mode: str) -> dict:
    nproc = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return dict(
        mode=mode,
        date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        commit=store.git_commit(),
        nproc=nproc,
        cpu=store.cpu_model(),
        jax=jax.__version__,
        numpy=np.__version__,
        scipy=scipy.__version__,
        devices=[str(d) for d in jax.devices()],
        blas_threads=os.environ.get("OPENBLAS_NUM_THREADS"),
        backend=jax.default_backend(),
    )


def write_json_atomic(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _fmt(x, digits=0):
    return "—" if x is None else f"{x:,.{digits}f}"


def print_table(rows) -> None:
    head = (f"{'O':>3} {'D':>3} {'N':>3} {'seeds':>6} | {'JAX run()':>10} {'run s':>7} "
            f"{'JAX vmap':>10} {'vmap s':>7} {'compile+1st s':>13} | {'NumPy':>8} {'NumPy s':>8} | "
            f"{'run/NumPy':>9} {'run/vmap':>9}")
    print("throughput in learning iterations × seeds / s")
    print(head)
    print("-" * len(head))
    for r in rows:
        j, n = r["jax"], r["numpy"]
        note = "  (vs 1-option NumPy REPS)" if r["options"] > 1 else ""
        err = "  [solver error]" if j.get("error") else ""
        print(
            f"{r['options']:>3} {r['action_dim']:>3} {r['samples']:>3} {r['seeds']:>6} | "
            f"{_fmt(j['run_throughput']):>10} {j['run_seconds']:>7.3f} "
            f"{_fmt(j['vmap_throughput']):>10} {j['vmap_seconds']:>7.3f} {j['first_s']:>13.1f} | "
            f"{_fmt(n['throughput']):>8} {n['seconds']:>8.3f} | "
            f"{_fmt(r['ratio'], 1):>9} {_fmt(r['block_ratio'], 2):>9}{note}{err}"
        )


def benchmark(options, dims, samples, seeds, iterations, out: Path, mode: str) -> list:
    rows, numpy_cache = [], {}
    record = dict(meta=meta(mode), iterations=iterations, epsilon=EPSILON, init_std=INIT_STD,
                  task="quadratic", results=rows)
    for o, d, n, s in itertools.product(options, dims, samples, seeds):
        task = registry.make("quadratic", action_dim=d)
        learner = make_learner(o, d, n)
        j = time_jax(task, learner, n, s, iterations, jax_hp(learner, o))
        key = (d, n, s)
        if key not in numpy_cache:
            numpy_cache[key] = _repeat(
                lambda d=d, n=n, s=s: (lambda r: (r["seconds"], r))(numpy_reps(d, n, s, iterations))
            )[1]
        ref = numpy_cache[key]
        row = dict(
            options=o, action_dim=d, samples=n, seeds=s,
            algorithm="REPS (hireps.reps)" if o == 1 else "HiREPS",
            jax=j, numpy=ref,
            numpy_reference="REPS, 1 option" + ("" if o == 1 else "; ratio vs the 1-option reference"),
            ratio=j["run_throughput"] / ref["throughput"],
            block_ratio=j["run_throughput"] / j["vmap_throughput"],
        )
        rows.append(row)
        print(f"O={o:<2} D={d:<2} N={n:<2} seeds={s:<3}: JAX run() {j['run_throughput']:,.0f} "
              f"it·seed/s ({j['run_seconds']:.3f} s; one vmapped block {j['vmap_seconds']:.3f} s; compile+first "
              f"{j['first_s']:.1f} s), NumPy {ref['throughput']:,.0f} it·seed/s "
              f"({ref['seconds']:.3f} s), ratio {row['ratio']:.1f}"
              + (f"  [{j['error'][:100]}]" if j.get("error") else ""), flush=True)
        write_json_atomic(out, record)  # partial results survive an interrupt
    print()
    print(f"{iterations} iterations. JAX run(): a second `run` call (fresh Experiment, after "
          "one to compile) at the default block width; vmap: all seeds in one block. O = 1 is REPS "
          "(hireps.reps); O = 20 HiREPS, its ratios are against the 1-option NumPy REPS "
          "reference (there is no NumPy HiREPS).")
    print_table(rows)
    at100 = [r for r in rows if r["seeds"] == 100 and r["options"] == 1]
    if at100:
        lo = min(r["ratio"] for r in at100)
        print(f"\ntarget >= 20x at 100 seeds (REPS, 1 option, run()): min ratio {lo:.1f}x, max "
              f"{max(r['ratio'] for r in at100):.1f}x -> " + ("met" if lo >= 20 else "NOT met"))
    return rows


def device_report(seeds_list, iterations, out: Path) -> list:
    print("jax.devices():", jax.devices())
    task = registry.make("puddle")
    samples = 10
    learner = hireps.HiREPS(task.action_dim, n_options=2, samples_per_iteration=samples)
    hp = jax_hp(learner, 2, init_std=3.0, init_mean_std=1.0)
    rows = []
    record = dict(meta=meta("device-report"), iterations=iterations, task="puddle",
                  options=2, samples=samples, hp=hp, results=rows)
    for s in seeds_list:
        j = time_jax(task, learner, samples, s, iterations, hp)
        rows.append(dict(seeds=s, jax=j))
        print(f"puddle HiREPS O=2 N={samples} seeds={s}: run() {j['run_throughput']:,.0f} "
              f"it·seed/s ({j['run_seconds']:.3f} s for {iterations} iterations; one vmapped "
              f"block {j['vmap_seconds']:.3f} s; compile+first {j['first_s']:.1f} s)"
              + (f"  [{j['error'][:100]}]" if j.get("error") else ""), flush=True)
        write_json_atomic(out, record)
    return rows


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(",") if x)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="small subset: O 1,20; D 10; N 10; seeds 10,100; 10 iterations")
    ap.add_argument("--device-report", action="store_true",
                    help="puddle world, HiREPS 2 options, N 10, at 1,000 and 10,000 seeds")
    ap.add_argument("--options", type=_ints, default=None, help="comma list (default 1,20)")
    ap.add_argument("--dims", type=_ints, default=None, help="action dims (default 2,10,50)")
    ap.add_argument("--samples", type=_ints, default=None, help="samples per iteration (default 10,50)")
    ap.add_argument("--seeds", type=_ints, default=None,
                    help="seed counts (default 1,10,100; device report 1000,10000)")
    ap.add_argument("--iterations", type=int, default=None, help=f"timed iterations (default {ITERATIONS})")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_episodic.json")
    args = ap.parse_args(argv)
    if args.device_report:
        device_report(args.seeds or (1000, 10000), args.iterations or ITERATIONS, args.out)
        print(f"wrote {args.out}")
        return
    base = QUICK if args.quick else dict(options=OPTIONS, dims=ACTION_DIMS, samples=SAMPLES,
                                         seeds=SEEDS, iterations=ITERATIONS)
    benchmark(
        args.options or base["options"], args.dims or base["dims"],
        args.samples or base["samples"], args.seeds or base["seeds"],
        args.iterations or base["iterations"], args.out,
        "quick" if args.quick else "grid",
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
