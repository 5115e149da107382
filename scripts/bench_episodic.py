"""Throughput of episodic HiREPS: learning iterations × seeds per second, JAX
against a NumPy/SciPy reference of the same algorithm timed in the same process.

Task: the quadratic bandit r(a) = -|clip(a) - a*|² (`registry.make("quadratic",
action_dim=D)`), N samples per iteration, ε = 1, initial std 1. O = 1 is REPS
(`hireps.reps`: entropy bound off; with no value features its dual has η only
and is solved by bisection, so the solver setting is unused), O = 20 HiREPS with
the relative entropy bound (κ = 0.9) and initial option means ~ N(0, I).

JAX: `runner.run(...)` with a fresh `Experiment`, chunk = iterations (one
`lax.scan`), at each width of `--blocks` (`default` = `runner.default_block()`, 1
on a CPU: every seed its own call of one compiled program; `all` = every seed in
one vmapped block) and each dual minimiser of `--solvers`; one call to compile,
then timed calls (repeated for up to 0.5 s, the fastest kept). The time is the
whole `run` call: block set-up, every block's call, metrics back to NumPy and
their finiteness checks.

NumPy reference (`scripts/numpy_hireps.py`, the same O, D, N and seeds): one seed
and one iteration at a time in Python, float64: sampling o ~ π(o), a ~ N(μ_o, Σ_o),
the E-step, the dual A.15 (with the entropy bound for O > 1) by scipy L-BFGS-B
with the analytic gradient, the weights of eq. 2.16 and the weighted ML fits
(tests/test_numpy_reference.py checks it against `HiREPS.update`). Timed over
all seeds (repeated likewise); BLAS single-threaded (OPENBLAS_NUM_THREADS = 1
unless set: threaded OpenBLAS made each tiny scipy call several times slower on a
busy 2-core machine). Ratio = JAX / NumPy throughput.

`--breakdown` times the stages of one learning iteration of all seeds in one
vmapped block (jit of each stage alone, from the state after three iterations):
sampling (`ask`), E-step and dual (`weights`), its dual solve alone, the M-step
(`fit`), the whole iteration, and the whole `run` call, each times the number
of iterations, beside the NumPy reference's time divided by the target ratio
(item 7: 50x for REPS, 20x for HiREPS): a stage above that budget alone rules
the target out with this engine on this machine.

`--xla-ab` reruns the JAX side in one subprocess per XLA setting (the package's
flags with YNNPACK fusions on and off; XLA_FLAGS must be set before jax starts)
and prints the throughput ratio; hireps_jax/_xla.py records the outcome.

    .venv/bin/python scripts/bench_episodic.py --quick            # small subset
    .venv/bin/python scripts/bench_episodic.py                    # full grid
    .venv/bin/python scripts/bench_episodic.py --seeds 100 --blocks 1,4,16,all --solvers optax,newton
    .venv/bin/python scripts/bench_episodic.py --breakdown --options 1,20 --dims 10,50 --samples 10,50
    .venv/bin/python scripts/bench_episodic.py --xla-ab --options 1 --dims 10 --samples 50 --seeds 100
    .venv/bin/python scripts/bench_episodic.py --device-report    # puddle world, 1k/10k seeds
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
# Single-threaded BLAS for the NumPy reference's tiny matrices (set before numpy
# loads; XLA does not use it). Threaded OpenBLAS made every scipy L-BFGS-B call
# several times slower on a busy 2-core machine. An explicit setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import hireps_jax  # noqa: E402,F401  (sets the XLA flags before jax starts)
from hireps_jax.experiment import store  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import numpy_hireps  # noqa: E402
import scipy  # noqa: E402

from hireps_jax import _xla, dual, hireps, registry  # noqa: E402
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
SOLVER = hireps.HiREPS.solver  # the learner's default dual minimiser


# --- JAX --------------------------------------------------------------------------


def make_learner(options: int, action_dim: int, samples: int, solver: str = SOLVER):
    if options == 1:
        return hireps.reps(action_dim, samples_per_iteration=samples, solver=solver)
    return hireps.HiREPS(action_dim, n_options=options, samples_per_iteration=samples,
                         solver=solver)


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


def time_jax(task, learner, samples: int, seeds: int, iterations: int, hp: dict,
             blocks=(None,)) -> dict:
    """Throughput of `run(...)` after compilation at each block width in `blocks`
    (None: `runner.default_block()`), chunk = iterations, a fresh `Experiment`
    per call: one call to compile, then the fastest of the timed calls. Returns
    {"blocks": [{block, first_s, seconds, throughput}], error, and the first
    width's learning diagnostics}."""
    seed_ids = np.arange(seeds)
    result = dict(error=None, blocks=[])
    metrics = None
    for block in blocks:
        def run_once(block=block):
            t0 = time.perf_counter()
            try:
                out, _ = run(Experiment(task, learner, samples), seed_ids, hp, iterations,
                             chunk=iterations, block=block)
            except SolverError as err:  # the computation ran; report the time anyway
                out, result["error"] = None, str(err)
            return time.perf_counter() - t0, out

        first, _ = run_once()
        seconds, out = _repeat(run_once)
        metrics = out if metrics is None else metrics
        result["blocks"].append(dict(block=block or runner.default_block(), first_s=first,
                                     seconds=seconds, throughput=iterations * seeds / seconds))
    if metrics is None:
        return result
    result["final_reward_eval"] = float(np.mean(metrics["reward_eval"][..., -1]))
    result["converged"] = float(np.mean(metrics["converged"]))
    result["entropy_fallback"] = float(np.mean(metrics["entropy_fallback"]))
    result["solver_iterations_mean"] = float(np.asarray(metrics["solver_iterations"]).mean())
    return result


# --- NumPy/SciPy reference (scripts/numpy_hireps.py) -------------------------------


def time_numpy(learner, hp: dict, task, samples: int, seeds: int, iterations: int) -> dict:
    """The reference learning `iterations` iterations for each seed in turn."""
    ref = numpy_hireps.Reference.from_learner(learner, hp)
    _, target = task._coefficients()  # a* = b for context_dim = 0
    low, high = np.asarray(task.action_low), np.asarray(task.action_high)
    t0 = time.perf_counter()
    final = [
        ref.learn(target.astype(np.float64), low, high, samples, iterations,
                  np.random.default_rng(seed), hp["init_std"], hp["init_mean_std"])
        for seed in range(seeds)
    ]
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


def _fmt(x, digits=0):
    return "—" if x is None else f"{x:,.{digits}f}"


def _solver_name(row) -> str:
    # REPS without value features has η as its only variable: bisection, no minimiser
    return "bisection" if row["options"] == 1 else row["solver"]


def print_table(rows) -> None:
    head = (f"{'seeds':>5} {'N':>3} {'D':>3} {'O':>3} {'block':>5} {'solver':>9} | "
            f"{'JAX it·seed/s':>13} {'JAX s':>7} {'compile+1st s':>13} | {'NumPy it·seed/s':>15} "
            f"{'NumPy s':>8} | {'ratio':>7}")
    print(head)
    print("-" * len(head))
    for r in rows:
        n = r["numpy"]
        err = "  [solver error]" if r["jax"].get("error") else ""
        for b, ratio in zip(r["jax"]["blocks"], r["ratios"]):
            print(f"{r['seeds']:>5} {r['samples']:>3} {r['action_dim']:>3} {r['options']:>3} "
                  f"{b['block']:>5} {_solver_name(r):>9} | {_fmt(b['throughput']):>13} "
                  f"{b['seconds']:>7.3f} {b['first_s']:>13.1f} | "
                  f"{_fmt(n['throughput'] if n else None):>15} "
                  f"{(n['seconds'] if n else float('nan')):>8.3f} | {_fmt(ratio, 1):>7}{err}")


def print_targets(rows) -> None:
    """Item 7's targets at 100 seeds: REPS >= 50x (N = 10, 50; D <= 50), HiREPS with
    20 options >= 20x, per block width."""
    for options, target in ((1, 50.0), (20, 20.0)):
        sel = [r for r in rows if r["seeds"] == 100 and r["options"] == options and r["numpy"]]
        if not sel:
            continue
        print(f"\ntarget >= {target:.0f}x at 100 seeds, O = {options}:")
        widths = sorted({b["block"] for r in sel for b in r["jax"]["blocks"]})
        for solver in sorted({_solver_name(r) for r in sel}):
            for w in widths:
                ratios = [(r, q) for r in sel if _solver_name(r) == solver
                          for b, q in zip(r["jax"]["blocks"], r["ratios"]) if b["block"] == w]
                if not ratios:
                    continue
                lo = min(q for _, q in ratios)
                miss = [f"N={r['samples']} D={r['action_dim']}" for r, q in ratios if q < target]
                print(f"  block {w:>4} {solver:>9}: min {lo:.1f}x over {len(ratios)} point(s) -> "
                      + ("met" if not miss else "NOT met at " + ", ".join(miss)))


def parse_blocks(text: str, seeds: int) -> tuple:
    """"default" -> None (runner.default_block()), "all" -> seeds, else an int."""
    out = []
    for part in text.split(","):
        out.append(None if part == "default" else seeds if part == "all" else int(part))
    return tuple(dict.fromkeys(b if b is None else min(b, seeds) for b in out))


def benchmark(options, dims, samples, seeds, iterations, solvers, blocks: str, out: Path,
              mode: str, reference: bool = True) -> list:
    rows, numpy_cache = [], {}
    record = dict(meta=meta(mode), iterations=iterations, epsilon=EPSILON, init_std=INIT_STD,
                  task="quadratic", xla_flags=os.environ.get("XLA_FLAGS", ""), results=rows)
    for o, d, n, s, solver in itertools.product(options, dims, samples, seeds, solvers):
        if o == 1 and solver != solvers[0]:
            continue  # REPS without value features solves by bisection: the solver is unused
        task = registry.make("quadratic", action_dim=d)
        learner = make_learner(o, d, n, solver)
        hp = jax_hp(learner, o)
        j = time_jax(task, learner, n, s, iterations, hp, parse_blocks(blocks, s))
        key = (o, d, n, s)  # the reference has one dual minimiser (L-BFGS-B)
        if reference and key not in numpy_cache:
            numpy_cache[key] = _repeat(
                lambda: (lambda r: (r["seconds"], r))(time_numpy(learner, hp, task, n, s, iterations))
            )[1]
        ref = numpy_cache.get(key)
        row = dict(options=o, action_dim=d, samples=n, seeds=s, solver=solver,
                   algorithm="REPS (hireps.reps)" if o == 1 else "HiREPS", jax=j, numpy=ref,
                   ratios=[b["throughput"] / ref["throughput"] if ref else None
                           for b in j["blocks"]])
        rows.append(row)
        print(f"O={o:<2} D={d:<2} N={n:<2} seeds={s:<3} {_solver_name(row)}: JAX "
              + ", ".join(f"block {b['block']} {b['throughput']:,.0f} it·seed/s" for b in j["blocks"])
              + (f"; NumPy {ref['throughput']:,.0f} it·seed/s" if ref else "")
              + (f"  [{j['error'][:100]}]" if j.get("error") else ""), flush=True)
        store.write_json(out, record)  # partial results survive an interrupt
    print(f"\nthroughput in learning iterations × seeds / s, {iterations} iterations; JAX: a "
          "second `run` call per block width (fresh Experiment, after one to compile); NumPy: "
          "scripts/numpy_hireps.py with the same O, D, N, seeds. XLA_FLAGS="
          f"{os.environ.get('XLA_FLAGS', '')!r}")
    print_table(rows)
    print_targets(rows)
    return rows


def xla_ab(argv, out: Path) -> dict:
    """Rerun this benchmark (JAX only) in one subprocess per XLA setting (the flags
    must be set before jax starts): the package's flags for this jaxlib with and
    without the YNNPACK-fusions-off flag. Prints the throughput ratio off/on per row."""
    base = [f for f in _xla.flags() if not f.startswith(_xla.YNN_OFF.split("=")[0])]
    settings = {"ynn_on": base, "ynn_off": [*base, _xla.YNN_OFF]}
    runs = {}
    for name, flags in settings.items():
        part = out.with_name(f"{out.stem}_{name}.json")
        env = {**os.environ, "XLA_FLAGS": " ".join(flags), "HIREPS_XLA_FLAGS": "0"}
        cmd = [sys.executable, __file__, *argv, "--jax-only", "--out", str(part)]
        print(f"--- {name}: XLA_FLAGS={env['XLA_FLAGS']!r}", flush=True)
        subprocess.run(cmd, env=env, check=True)
        runs[name] = json.loads(part.read_text())
        part.unlink()
    print("\nXLA A/B (jaxlib " + metadata.version("jaxlib") + "): throughput with YNNPACK "
          "fusions off / on")
    ab = []
    for on, off in zip(runs["ynn_on"]["results"], runs["ynn_off"]["results"]):
        for b_on, b_off in zip(on["jax"]["blocks"], off["jax"]["blocks"]):
            ratio = b_off["throughput"] / b_on["throughput"]
            ab.append(dict(options=on["options"], action_dim=on["action_dim"],
                           samples=on["samples"], seeds=on["seeds"], solver=on["solver"],
                           block=b_on["block"], on=b_on["throughput"], off=b_off["throughput"],
                           ratio=ratio))
            print(f"  O={on['options']:<2} D={on['action_dim']:<2} N={on['samples']:<2} "
                  f"seeds={on['seeds']:<3} block={b_on['block']:<3} {_solver_name(on):>9}: "
                  f"on {b_on['throughput']:>9,.0f}  off {b_off['throughput']:>9,.0f} it·seed/s  "
                  f"off/on {ratio:.2f}")
    record = dict(meta=meta("xla-ab"), settings=settings, runs=runs, ab=ab)
    store.write_json(out, record)
    return record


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
        j = time_jax(task, learner, samples, s, iterations, hp, (None, s))
        rows.append(dict(seeds=s, jax=j))
        print(f"puddle HiREPS O=2 N={samples} seeds={s}: "
              + ", ".join(f"block {b['block']} {b['throughput']:,.0f} it·seed/s "
                          f"({b['seconds']:.3f} s, compile+first {b['first_s']:.1f} s)"
                          for b in j["blocks"])
              + (f"  [{j['error'][:100]}]" if j.get("error") else ""), flush=True)
        store.write_json(out, record)
    return rows


TARGETS = {1: 50.0, 20: 20.0}  # item 7: REPS >= 50x, HiREPS with 20 options >= 20x


def breakdown(options, dims, samples, seeds: int, iterations: int, solver: str, out: Path) -> list:
    """Seconds per `iterations` iterations of each stage of the learning iteration,
    all `seeds` in one vmapped block, against the NumPy reference's time / target."""
    rows = []
    record = dict(meta=meta("breakdown"), iterations=iterations, seeds=seeds, solver=solver,
                  xla_flags=os.environ.get("XLA_FLAGS", ""), results=rows)
    for o, d, n in itertools.product(options, dims, samples):
        task = registry.make("quadratic", action_dim=d)
        learner = make_learner(o, d, n, solver)
        hp = jax_hp(learner, o)
        exp = Experiment(task, learner, n)
        hpj = {k: jnp.full((seeds,), v, jnp.float32) for k, v in hp.items()}
        carry = jax.vmap(exp.init)(jnp.arange(seeds), hpj)
        step = jax.jit(jax.vmap(lambda c, h: exp.iteration(c, h, 0)[0]))
        for _ in range(3):
            carry = step(carry, hpj)
        st, ctx = carry.learner, jnp.zeros((seeds, n, task.context_dim))
        keys = jax.random.split(jax.random.PRNGKey(1), seeds)
        w = jax.vmap(lambda s, h: learner.weights(s.policy, s.buffer, h)[0])(st, hpj)

        stages = {
            "ask (sampling)": (lambda s, k, c, h: learner.ask(k, s, c, h), (st, keys, ctx, hpj)),
            "weights (E-step + dual)": (lambda s, h: learner.weights(s.policy, s.buffer, h),
                                        (st, hpj)),
            "  dual.solve alone": (lambda p: dual.solve(p, learner.solver, learner.solver_maxiter,
                                                        learner.solver_tol,
                                                        learner.entropy != "off"),
                                   (jax.vmap(lambda s, h: learner.dual_problem(s.policy, s.buffer, h))(st, hpj),)),
            "fit (M-step)": (lambda s, w: learner.fit(s.policy, s.buffer, w), (st, w)),
            "iteration (all of it)": (lambda c, h: exp.iteration(c, h, 3), (carry, hpj)),
        }
        times = {}
        for name, (fn, args) in stages.items():
            f = jax.jit(jax.vmap(fn))
            _timed(f, args)  # compile
            times[name] = _repeat(lambda f=f, args=args: (_timed(f, args), None), most=7)[0] * iterations
        times["run (whole call)"] = time_jax(task, learner, n, seeds, iterations, hp,
                                             (seeds,))["blocks"][0]["seconds"]
        ref = _repeat(lambda: (lambda r: (r["seconds"], r))(time_numpy(learner, hp, task, n, seeds,
                                                                       iterations)))[1]
        budget = ref["seconds"] / TARGETS.get(o, 20.0)
        rows.append(dict(options=o, action_dim=d, samples=n, seconds=times,
                         numpy_seconds=ref["seconds"], target=TARGETS.get(o, 20.0), budget=budget))
        store.write_json(out, record)
        print(f"\nO={o} D={d} N={n}, {seeds} seeds in one block, {iterations} iterations: NumPy "
              f"{ref['seconds']:.3f} s, budget for {TARGETS.get(o, 20.0):.0f}x {budget * 1e3:.1f} ms")
        for name, sec in times.items():
            print(f"  {name:26s} {sec * 1e3:9.1f} ms  {sec / budget:6.2f}x the budget")
    return rows


def _timed(f, args) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    return time.perf_counter() - t0


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(",") if x)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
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
    ap.add_argument("--blocks", default="default,all",
                    help="block widths, comma list of ints, 'default' (runner.default_block()) "
                         "and 'all' (every seed in one block); default 'default,all'")
    ap.add_argument("--solvers", default=SOLVER,
                    help=f"dual minimisers of the JAX learner, comma list of "
                         f"{','.join(sorted(dual.SOLVERS))} (default {SOLVER})")
    ap.add_argument("--jax-only", action="store_true", help="skip the NumPy reference")
    ap.add_argument("--breakdown", action="store_true",
                    help="time each stage of an iteration (one block of all seeds) against the "
                         "target's budget")
    ap.add_argument("--xla-ab", action="store_true",
                    help="rerun (JAX only) with YNNPACK fusions on and off, print the ratios")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_episodic.json")
    args = ap.parse_args(argv)
    if args.xla_ab:
        rest = [a for a in argv if a != "--xla-ab"]
        if "--out" in rest:
            i = rest.index("--out")
            del rest[i : i + 2]
        xla_ab(rest, args.out)
    elif args.breakdown:
        breakdown(args.options or OPTIONS, args.dims or (10,), args.samples or (10,),
                  (args.seeds or (100,))[0], args.iterations or ITERATIONS, args.solvers.split(",")[0],
                  args.out)
    elif args.device_report:
        device_report(args.seeds or (1000, 10000), args.iterations or ITERATIONS, args.out)
    else:
        base = QUICK if args.quick else dict(options=OPTIONS, dims=ACTION_DIMS, samples=SAMPLES,
                                             seeds=SEEDS, iterations=ITERATIONS)
        benchmark(
            args.options or base["options"], args.dims or base["dims"],
            args.samples or base["samples"], args.seeds or base["seeds"],
            args.iterations or base["iterations"], tuple(args.solvers.split(",")), args.blocks,
            args.out, "quick" if args.quick else "grid", reference=not args.jax_only,
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
