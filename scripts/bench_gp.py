"""GP reward-model throughput: fits (with restarts) + predictions at 1,000 candidates per
second of `hireps_jax.arl.gp` (jitted, vmapped over seeds) against scikit-learn's
GaussianProcessRegressor on the same data in the same process (one fit per seed in a
Python loop).

The same model on both sides: isotropic squared-exponential kernel θ0² exp(-r²/2θ1²)
plus noise β, ratings standardised (ours: a constant mean fitted, sklearn:
`normalize_y=True`), 5 starts of the optimiser (ours: `gp.fit` restarts=5, vmapped,
with each `--solvers` at its default steps: newton 10, lbfgs 30; sklearn:
`n_restarts_optimizer=4`, its L-BFGS-B to convergence), then the predictive mean and
std at 1,000 candidates. Data per seed: n outcomes
uniform in [-1, 1]^5 (the five-link task's outcome dimension), ratings of a smooth
function around 1000 plus N(0, 20²) (§4.6.1's rater).

Per row (n ratings, S seeds): ours = S / (time of one jitted call for all S seeds),
sklearn = fits per second over min(S, --sklearn-max-fits) seeds (its fits are
independent, so the rate of a few gives its rate for S); the ratio is ours/sklearn per
fit. Agreement: the log marginal likelihood of ours at sklearn's fitted
hyperparameters (float64, on sklearn's standardised ratings) against sklearn's
`log_marginal_likelihood_value_` (ours adds a 1e-6 θ0² jitter, sklearn 1e-10). Quality:
the log marginal likelihood (raw ratings) of ours at its own fit minus sklearn's at its
fit, median over the timed sklearn seeds (ours also fits the constant mean, so ≥ 0 is
expected).

Target (issue): ≥ 10× sklearn's throughput per fit at 100 seeds on the 2-core CPU.

    .venv/bin/pip install -e '.[bench]'        # scikit-learn
    .venv/bin/python scripts/bench_gp.py       # the grid n ∈ {50, 200, 1000} × S ∈ {1, 10, 100}
    .venv/bin/python scripts/bench_gp.py --quick
    .venv/bin/python scripts/bench_gp.py --ratings 50 --seeds 100 --solvers newton lbfgs
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hireps_jax  # noqa: E402,F401  (sets the XLA flags before jax starts)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hireps_jax.arl import gp  # noqa: E402
from hireps_jax.experiment import store  # noqa: E402

DIM, CANDIDATES, RESTARTS = 5, 1000, 5
TARGET = 10.0  # ours / sklearn per fit at 100 seeds


def world(n: int, seeds: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (seeds, n, DIM))
    f = 1000 - 100 * np.linalg.norm(x - 0.3, axis=-1) ** 2 + 30 * np.sin(3 * x[..., 0])
    y = f + 20 * rng.standard_normal((seeds, n))
    cands = rng.uniform(-1, 1, (seeds, CANDIDATES, DIM))
    return x, y, cands


def ours_fn(solver: str):
    def one(key, x, y, cands):
        data = gp.GPData(x, y, jnp.ones(x.shape[0], bool))
        params = gp.fit(key, data, False, "constant", RESTARTS, solver=solver)
        mean, var = gp.predict(gp.condition(params, data), cands)
        return mean, var, gp.log_marginal_likelihood(params, data)

    return jax.jit(jax.vmap(one))


def time_ours(fn, x, y, cands, repeats: int) -> tuple[float, float]:
    keys = jax.random.split(jax.random.PRNGKey(0), x.shape[0])
    args = [jnp.asarray(a, jnp.float32) for a in (x, y, cands)]
    t = time.perf_counter()
    jax.block_until_ready(fn(keys, *args))
    compile_s = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(keys, *args))
        times.append(time.perf_counter() - t)
    return min(times), compile_s, np.asarray(out[2], np.float64)


def sklearn_model():
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    kernel = ConstantKernel(1.0, (1e-4, 1e4)) * RBF(1.0, (1e-2, 1e2)) + WhiteKernel(0.1, (1e-12, 1e1))
    return GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=RESTARTS - 1, random_state=0)


def time_sklearn(x, y, cands, fits: int):
    models, t = [], time.perf_counter()
    for s in range(fits):
        m = sklearn_model().fit(x[s], y[s])
        m.predict(cands[s], return_std=True)
        models.append(m)
    return (time.perf_counter() - t) / fits, models


def sklearn_fitted_lml(model, y) -> float:
    """sklearn's log marginal likelihood at its fit, of the raw ratings (its value is of the
    standardised ones: minus n log std)."""
    return float(model.log_marginal_likelihood_value_ - len(y) * np.log(y.std()))


def lml_agreement(model, x, y) -> tuple[float, float]:
    """(ours, sklearn's) log marginal likelihood at sklearn's fitted hyperparameters."""
    k = model.kernel_
    signal2, length, noise = k.k1.k1.constant_value, k.k1.k2.length_scale, k.k2.noise_level
    z = (y - y.mean()) / y.std()
    with jax.enable_x64(True):
        params = gp.GPParams(jnp.log(jnp.sqrt(jnp.float64(signal2))), jnp.log(jnp.array([length], jnp.float64)),
                             jnp.log(jnp.float64(noise)), jnp.float64(0.0))
        ours = gp.log_marginal_likelihood(params, gp.GPData(jnp.asarray(x, jnp.float64), jnp.asarray(z, jnp.float64),
                                                            jnp.ones(len(y), bool)))
        return float(ours), float(model.log_marginal_likelihood_value_)


def _version(name):
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="n ∈ {50, 200}, S ∈ {1, 10}")
    ap.add_argument("--ratings", type=int, nargs="+", default=[50, 200, 1000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument("--solvers", nargs="+", default=["newton"], choices=sorted(gp.SOLVERS),
                    help="our hyperparameter solvers to time (lbfgs: slow at n = 1000)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls of ours after compiling (the fastest counts)")
    ap.add_argument("--sklearn-max-fits", type=int, default=10,
                    help="sklearn fits timed per row (its per-fit rate; at n = 1000 each takes seconds)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_gp.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.ratings, args.seeds = [50, 200], [1, 10]
    try:
        import sklearn
    except ImportError:
        sys.exit("scikit-learn is not installed: .venv/bin/pip install -e '.[bench]'")
    device = jax.devices()[0]
    print(f"jax {jax.__version__} on {device.platform} ({device.device_kind}), sklearn {sklearn.__version__}, "
          f"{RESTARTS} starts, {CANDIDATES} candidates, dim {DIM}")
    fns, rows, total = {s: ours_fn(s) for s in args.solvers}, [], time.perf_counter()
    print(f"{'solver':>7} {'n':>5} {'seeds':>5} {'ours fits/s':>12} {'sklearn fits/s':>15} {'ours/sklearn':>13} "
          f"{'compile s':>10} {'LML ours':>10} {'LML sklearn':>12} {'fit gap':>8}")
    per_fit_sklearn = {}
    for n in args.ratings:
        for seeds in args.seeds:
            x, y, cands = world(n, seeds)
            fits = min(seeds, args.sklearn_max_fits)
            if n not in per_fit_sklearn or fits > per_fit_sklearn[n][2]:
                t_sk, models = time_sklearn(x, y, cands, fits)
                lml = lml_agreement(models[0], x[0], y[0])
                fitted = [sklearn_fitted_lml(m, y[s]) for s, m in enumerate(models)]
                per_fit_sklearn[n] = (t_sk, lml, fits, np.array(fitted))
            t_sk, lml, fits_done, sk_fitted = per_fit_sklearn[n]
            for solver, fn in fns.items():
                t_ours, compile_s, ours_fitted = time_ours(fn, x, y, cands, args.repeats)
                k = min(len(sk_fitted), seeds)
                gap = float(np.median(ours_fitted[:k] - sk_fitted[:k]))
                row = {"solver": solver, "n": n, "seeds": seeds, "ours_s": t_ours, "ours_fits_per_s": seeds / t_ours,
                       "compile_s": compile_s, "sklearn_s_per_fit": t_sk, "sklearn_fits_timed": fits_done,
                       "sklearn_fits_per_s": 1.0 / t_sk, "ours_over_sklearn": seeds / t_ours * t_sk,
                       "lml_ours": lml[0], "lml_sklearn": lml[1], "fitted_lml_gap_median": gap,
                       "fitted_lml_ours_mean": float(np.mean(ours_fitted))}
                rows.append(row)
                print(f"{solver:>7} {n:>5} {seeds:>5} {row['ours_fits_per_s']:>12.3g} {row['sklearn_fits_per_s']:>15.3g} "
                      f"{row['ours_over_sklearn']:>12.3g}× {compile_s:>10.1f} {lml[0]:>10.3f} {lml[1]:>12.3f} "
                      f"{gap:>+8.3f}", flush=True)
    at = [r["ours_over_sklearn"] for r in rows if r["seeds"] == 100 and r["solver"] == args.solvers[0]]
    verdict = {"need": TARGET, "solver": args.solvers[0], "rows": len(at), "min": min(at, default=None), "max": max(at, default=None),
               "met": bool(at) and min(at) >= TARGET}
    if at:
        print(f"target ours ({args.solvers[0]})/sklearn ≥ {TARGET:g}× per fit at 100 seeds: "
              f"{'met' if verdict['met'] else 'NOT met'} "
              f"(ratio {verdict['min']:.3g}–{verdict['max']:.3g}× over {len(at)} rows)")
    total = time.perf_counter() - total
    print(f"total {total:.0f} s")
    record = {**store.environment_record(), "backend": device.platform, "device_name": device.device_kind,
              "sklearn": _version("scikit-learn"), "platform": platform.platform(),
              "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
              "target": verdict, "total_s": total, "rows": rows}
    store.write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
