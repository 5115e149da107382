"""Compare the three minimisers of the HiREPS duals (eqs. A.15, A.26, A.29).

Solvers, each on batches of random dual problems (one vmapped, jitted call per
batch):

  solve/<name>  `dual.solve(problem, solver=name)` for name in lbfgsb, optax,
                newton: returns standardised, entropy fallback, results mapped
                back;
  raw/<name>    `dual.SOLVERS[name]` called directly on the UNstandardised
                problem, once, no fallback: how robust each solver itself is to
                the reward scale.

Problem families (N = 30 samples, all valid):

  reps       O = 1, entropy bound off (κ̃ = ∞);
  separated  HiREPS, 2..5 active options (of 5) with well-separated
             responsibilities (p̃ of the generating option ≈ 0.8–0.99), relative
             entropy bound κ̃ = κ E_q[H(p̃)] with κ ~ U[0.6, 0.9];
  overlap    HiREPS, 2..5 active options with nearly uniform responsibilities
             (logit noise 0.01..0.5): the entropy bound is hard or infeasible
             within the KL bound; `solve` has to raise κ̃ or fall back.

each without value features and with dv = 3 (rewards depend linearly on φ);
rewards are scaled by 1e-3, 1e-1, 1, 1e2, 1e4. ε ~ U[0.2, 1] < log N - log 2,
so the KL bound binds in every problem (the optimum without it puts all weight
on at most two (i, o) pairs, whose KL is ≥ log N - log 2).

Per cell: mean/max iterations, failures (not converged or non-finite), the
fraction with |KL - ε| ≤ 1e-3 and with KL ≤ ε + 1e-3, the fraction with the
entropy ≤ κ̃ + 1e-3 among the problems where the entropy bound is on and was
not dropped (for raw: the solver converged with ξ < 0.99 ξ_max), the fraction
with ξ > 0 (entropy bound active), fallbacks (raw: would fall back), and the
wall time of one batch after compilation.

    .venv/bin/python scripts/compare_dual_solvers.py            # full, writes docs/DUAL_SOLVERS.md
    .venv/bin/python scripts/compare_dual_solvers.py --quick    # 8 problems, dv = 3, 2 scales
    .venv/bin/python scripts/compare_dual_solvers.py --render runs/dual_solvers.json  # re-render
    .venv/bin/python scripts/compare_dual_solvers.py --runner-only runs/x.json   # runner rates only

Then, in real runs (`RUNNER`: the episodic A.15, time-indexed A.26 and
infinite-horizon A.29 duals), the share of updates that fell back to the KL-only
weights per solver (`--runner-before` adds rates saved at an earlier commit).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hireps_jax  # noqa: E402,F401  (sets the XLA flags before jax starts)
from hireps_jax.experiment import store  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.scipy.special import logsumexp  # noqa: E402

from hireps_jax import dual  # noqa: E402

N_SAMPLES = 30
MAX_OPTIONS = 5
SCALES = (1e-3, 1e-1, 1.0, 1e2, 1e4)
FAMILIES = ("reps", "separated", "overlap")
VALUE_DIMS = (0, 3)
VARIANTS = ("solve/lbfgsb", "solve/optax", "solve/newton", "raw/lbfgsb", "raw/optax", "raw/newton")
TOL_KL = 1e-3
TOL_ENT = 1e-3


# --- problems ---------------------------------------------------------------------


def make_batch(family: str, dv: int, scale: float, batch: int, rng: np.random.Generator):
    """A batch of `batch` dual problems (numpy arrays with a leading batch axis)."""
    n = N_SAMPLES
    phi = rng.standard_normal((batch, n, dv))
    beta = rng.standard_normal((batch, dv))
    u = rng.standard_normal((batch, n, 2))
    base = np.einsum("bnd,bd->bn", phi, beta) - np.sum(u**2, axis=-1)  # like -|a - a*|²
    rewards = scale * base
    epsilon = rng.uniform(0.2, 1.0, batch)
    mask = np.ones((batch, n), bool)
    if family == "reps":
        log_resp = np.zeros((batch, n, 1))
        valid = np.ones((batch, n, 1), bool)
        kappa = np.full(batch, np.inf)
    else:
        o = MAX_OPTIONS
        n_active = rng.integers(2, o + 1, batch)
        active = np.arange(o)[None, :] < n_active[:, None]  # (B, O)
        if family == "separated":
            owner = np.floor(rng.uniform(size=(batch, n)) * n_active[:, None]).astype(int)
            sharp = rng.uniform(3.0, 6.0, (batch, 1, 1))
            logits = sharp * np.eye(o)[owner] + 0.5 * rng.standard_normal((batch, n, o))
            kappa_rel = rng.uniform(0.6, 0.9, batch)
        elif family == "overlap":
            sigma = np.exp(rng.uniform(np.log(0.01), np.log(0.5), (batch, 1, 1)))
            logits = sigma * rng.standard_normal((batch, n, o))
            kappa_rel = np.full(batch, 0.9)
        else:
            raise ValueError(family)
        logits = np.where(active[:, None, :], logits, -np.inf)
        log_resp = logits - np.log(np.sum(np.exp(logits - logits.max(-1, keepdims=True)), -1,
                                          keepdims=True)) - logits.max(-1, keepdims=True)
        valid = np.broadcast_to(active[:, None, :], log_resp.shape).copy()
        log_resp = np.where(valid, log_resp, 0.0)
        p = np.exp(log_resp) * valid
        ent = -np.sum(np.where(valid, p * log_resp, 0.0), axis=-1)  # (B, N)
        kappa = kappa_rel * ent.mean(axis=1)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return dual.DualProblem(
        rewards=f32(rewards),
        log_resp=f32(log_resp),
        valid=jnp.asarray(valid),
        phi=f32(phi),
        mask=jnp.asarray(mask),
        epsilon=f32(epsilon),
        kappa=f32(kappa),
    )


# --- solvers ----------------------------------------------------------------------


def _measures(problem: dual.DualProblem, eta, xi, theta):
    """KL(p || q p̃), -Σ w log p̃ and finiteness of the weights of eq. 2.16 at (η, ξ, θ)
    (`dual.measures`, where the module has it)."""
    if hasattr(dual, "measures"):
        _, kl, ent, finite = dual.measures(problem, eta, xi, theta)
        return kl, ent, finite
    xi = jnp.where(jnp.isfinite(problem.kappa), xi, 0.0)
    z = dual._logits(problem, eta, xi, theta)
    log_w = z - logsumexp(z)
    w = jnp.exp(log_w)
    n = jnp.sum(problem.mask)
    lp = jnp.where(problem.valid, problem.log_resp, 0.0)
    kl = jnp.sum(jnp.where(problem.valid, w * (log_w + jnp.log(n) - lp), 0.0))
    ent = -jnp.sum(jnp.where(problem.valid, w * lp, 0.0))
    finite = jnp.all(jnp.isfinite(jnp.where(problem.valid, log_w, 0.0))) & jnp.isfinite(eta)
    return kl, ent, finite


def _solve_one(variant: str, entropy: bool):
    kind, name = variant.split("/")

    def one(problem):
        if kind == "solve":
            sol = dual.solve(problem, solver=name, entropy=entropy)
            finite = jnp.isfinite(sol.kl) & jnp.isfinite(sol.eta)
            # the entropy bound `solve` used, where it reports one (it may raise κ̃
            # to a value the KL bound allows)
            kappa_used = getattr(sol, "kappa", problem.kappa)
            return dict(
                iterations=sol.iterations, converged=sol.converged & finite, kl=sol.kl,
                entropy=sol.entropy, xi=sol.xi, fallback=sol.entropy_fallback,
                kappa_used=jnp.broadcast_to(kappa_used, sol.kl.shape),
            )
        raw = dual.SOLVERS[name]
        (eta, xi, theta), iters, conv = raw(problem, 200, 1e-5)
        kl, ent, finite = _measures(problem, eta, xi, theta)
        on = jnp.isfinite(problem.kappa)
        xi = jnp.where(on, xi, 0.0)
        # `solve` would drop the entropy bound here (same criterion, raw units)
        fallback = on & (~conv | (xi > 0.99 * dual.XI_MAX))
        return dict(
            iterations=iters, converged=conv & finite & jnp.isfinite(kl), kl=kl,
            entropy=ent, xi=xi, fallback=fallback, kappa_used=problem.kappa,
        )

    return one


_COMPILED: dict = {}
COMPILE_SECONDS: dict = {}


def _key(variant: str, entropy: bool, problem: dual.DualProblem):
    return variant, entropy, tuple(None if x is None else x.shape for x in problem)


def compile_all(jobs, workers: int) -> float:
    """Compile the jitted, vmapped solver of every (variant, entropy, problem shapes)
    ahead of time, so a timed call is a pure execution. Tracing runs here in
    turn; the XLA compilations, which release the GIL, run `workers` at a time."""
    from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

    t_start = time.perf_counter()
    lowered = {}
    for variant, entropy, problem in jobs:
        key = _key(variant, entropy, problem)
        if key not in _COMPILED and key not in lowered:
            lowered[key] = jax.jit(jax.vmap(_solve_one(variant, entropy))).lower(problem)

    def build(item):
        key, low = item
        t0 = time.perf_counter()
        exe = low.compile()
        return key, exe, time.perf_counter() - t0

    with ThreadPoolExecutor(max_workers=max(workers, 1)) as pool:
        for key, exe, seconds in pool.map(build, lowered.items()):
            _COMPILED[key] = exe
            COMPILE_SECONDS[key[0]] = COMPILE_SECONDS.get(key[0], 0.0) + seconds
    return time.perf_counter() - t_start


def run_cell(variant: str, problem: dual.DualProblem, entropy: bool, repeats: int):
    fn = _COMPILED[_key(variant, entropy, problem)]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(problem))
        times.append(time.perf_counter() - t0)
    out = {k: np.asarray(v) for k, v in out.items()}
    return out, min(times)


def summarise(out: dict, problem: dual.DualProblem, family: str, scale: float):
    """The cell's row and per-problem masks (`met`: the entropy bound is on and was
    met by a converged solution that also meets the KL bound)."""
    eps = np.asarray(problem.epsilon)
    kappa = np.asarray(problem.kappa)
    kl, ent = out["kl"], out["entropy"]
    ok = out["converged"] & np.isfinite(kl)
    kl_bind = ok & (np.abs(kl - eps) <= TOL_KL)
    kl_le = ok & (kl <= eps + TOL_KL)
    row = dict(
        n=len(eps),
        it_mean=float(np.mean(out["iterations"])),
        it_max=int(np.max(out["iterations"])),
        failures=int((~ok).sum()),
        kl_bind=float(kl_bind.mean()),
        kl_le=float(kl_le.mean()),
    )
    if family == "reps":
        good = kl_bind
        met = np.zeros_like(ok)
        fallback = np.zeros_like(ok)
        row.update(ent_ok=None, ent_n=0, xi_pos=None, fallback=None, raised=None)
    else:
        fallback = out["fallback"]
        bound = out["kappa_used"]
        eligible = np.isfinite(kappa) & ~fallback & ok
        ent_ok = eligible & (ent <= bound + TOL_ENT)
        good = kl_bind & (~eligible | ent_ok)
        met = kl_bind & eligible & (ent <= kappa + TOL_ENT)  # met the original κ̃
        raised = eligible & (bound > kappa + 1e-6 * np.maximum(1.0, np.abs(kappa)))
        row.update(
            raised=int(raised.sum()),
            ent_ok=float(ent_ok.sum() / eligible.sum()) if eligible.any() else None,
            ent_n=int(eligible.sum()),
            xi_pos=float(np.mean(ok & (out["xi"] > 1e-4 * scale))),  # ξ is in reward units
            fallback=int(fallback.sum()),
        )
    # converged by the solver's own test, yet a bound is missed
    row.update(good=int(good.sum()), silent=int((ok & ~good).sum()))
    return row, dict(met=met, fallback=fallback)


# --- report -----------------------------------------------------------------------


def _git_commit() -> str:
    """Short HEAD, noting uncommitted changes to hireps_jax/dual.py."""
    try:
        git = lambda *a: subprocess.run(  # noqa: E731
            ["git", *a], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
        head = git("rev-parse", "--short", "HEAD").strip()
        dirty = git("status", "--porcelain", "--untracked-files=no", "--", "hireps_jax/dual.py")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    files = [line[3:] for line in dirty.splitlines() if line.strip()]
    return head + (f" (with uncommitted changes to {', '.join(files)})" if files else "")


def _fmt_frac(x):
    return "—" if x is None else f"{100 * x:.0f}%"


def _fmt_time(seconds):
    ms = 1e3 * seconds
    return f"{ms:.1f}" if ms < 100 else f"{ms:.0f}"


def _fmt_scale(s):
    return f"{s:g}"


def totals(rows, variant, families=FAMILIES, scales=None):
    sel = [r for r in rows if r["variant"] == variant and r["family"] in families
           and (scales is None or r["scale"] in scales)]
    n = sum(r["n"] for r in sel)
    ent_n = sum(r["ent_n"] for r in sel)
    ent_ok = sum((r["ent_ok"] or 0.0) * r["ent_n"] for r in sel)
    return dict(
        n=n,
        good=sum(r["good"] for r in sel),
        failures=sum(r["failures"] for r in sel),
        silent=sum(r["silent"] for r in sel),
        kl_bind=sum(r["kl_bind"] * r["n"] for r in sel) / max(n, 1),
        kl_le=sum(r["kl_le"] * r["n"] for r in sel) / max(n, 1),
        ent_ok=ent_ok / ent_n if ent_n else None,
        ent_n=ent_n,
        fallback=sum(r["fallback"] or 0 for r in sel),
        raised=sum(r["raised"] or 0 for r in sel),
        fb_unneeded=sum(r["fb_unneeded"] for r in sel),
        it_mean=sum(r["it_mean"] * r["n"] for r in sel) / max(n, 1),
        it_max=max((r["it_max"] for r in sel), default=0),
        time=sum(r["time"] for r in sel),
    )


CRITERIA = (
    ("problems not solved correctly (failed, or a bound missed)", lambda t: t["n"] - t["good"]),
    ("unneeded fallbacks (entropy bound dropped although another solver met it)",
     lambda t: t["fb_unneeded"]),
    ("fallbacks (the entropy-bounded solve failed, KL-only weights used)",
     lambda t: t["fallback"]),
)


def _decide(ta, tb):
    """(winner 0|1, reason): the first criterion whose counts differ by more than
    0.5% of the problems decides; else the summed batch time, if it differs by
    more than 20%; else a tie (None)."""
    margin = max(2, int(0.005 * ta["n"]))
    for label, get in CRITERIA:
        va, vb = get(ta), get(tb)
        if abs(va - vb) > margin:
            return (0 if va < vb else 1), f"fewer {label}: {min(va, vb)} vs {max(va, vb)}"
    if max(ta["time"], tb["time"]) > 1.2 * min(ta["time"], tb["time"]):
        return (0 if ta["time"] < tb["time"] else 1), (
            f"equally accurate and faster: {_fmt_time(min(ta['time'], tb['time']))} vs "
            f"{_fmt_time(max(ta['time'], tb['time']))} ms summed batch time")
    return None, "no clear difference in accuracy or time"


def _describe(v, t):
    return (
        f"`{v}`: {t['n'] - t['good']}/{t['n']} not solved correctly ({t['failures']} "
        f"failures, {t['silent']} reported converged but missing a bound), |KL-ε| ≤ 1e-3 in "
        f"{_fmt_frac(t['kl_bind'])}, entropy bound met in {_fmt_frac(t['ent_ok'])} of "
        f"{t['ent_n']} eligible, {t['fallback']} fallbacks ({t['fb_unneeded']} unneeded), "
        f"mean {t['it_mean']:.1f} / max {t['it_max']} iterations, "
        f"{_fmt_time(t['time'])} ms summed batch time"
    )


SOLVE = tuple(v for v in VARIANTS if v.startswith("solve/"))
RAW = tuple(v for v in VARIANTS if v.startswith("raw/"))


def conclusion(rows, scales, compile_seconds=None) -> list[str]:
    """The best `solve/*` variant (`_decide` against each other in turn) and the
    totals behind it."""
    tot = {v: totals(rows, v) for v in VARIANTS}
    best = SOLVE[0]
    for v in SOLVE[1:]:
        if _decide(tot[v], tot[best])[0] == 0:
            best = v
    others = [v for v in SOLVE if v != best]
    verdicts = [(v, *_decide(tot[best], tot[v])) for v in others]
    if all(w is None for _, w, _ in verdicts):
        head = "**Through `dual.solve`, no solver is clearly better** (" + "; ".join(
            f"against `{v}`: {why}" for v, _, why in verdicts) + ")"
    else:
        head = f"**Through `dual.solve`, `{best.split('/')[1]}` is the best solver**: " + "; ".join(
            f"against `{v}`: {why if w is not None else 'no clear difference'}"
            for v, w, why in verdicts)
    lines = [head + f". Over all {tot[best]['n']} problems per solver:", ""]
    lines += [f"- {_describe(v, tot[v])};" for v in (best, *others)]
    lines[-1] = lines[-1][:-1] + "."
    lines.append("")
    overlap = {v: totals(rows, v, families=("overlap",))["fallback"] for v in SOLVE}
    lines += [
        "Fallbacks to the KL-only weights (the entropy-bounded solve failed): "
        + ", ".join(f"`{v}` {tot[v]['fallback']} (overlap family {overlap[v]})" for v in SOLVE)
        + ".",
        "",
    ]
    if compile_seconds:
        lines += [
            "Compilation (vmapped, all shapes of this run, summed): "
            + ", ".join(f"`{v}` {t:.0f} s" for v, t in compile_seconds.items()) + ".",
            "",
        ]
    for fams, label in ((("reps", "separated"), "feasible families (reps, separated)"),
                        (("overlap",), "overlap family")):
        parts = []
        for v in SOLVE:
            t = totals(rows, v, families=fams)
            parts.append(f"`{v}` {t['n'] - t['good']}/{t['n']} not solved correctly, "
                         f"{t['fb_unneeded']} unneeded fallbacks, {_fmt_time(t['time'])} ms")
        lines += [f"On the {label}: " + "; ".join(parts) + ".", ""]

    def per_scale(v):
        per = []
        for s in scales:
            t = totals(rows, v, scales=(s,))
            per.append(f"{_fmt_scale(s)}: {t['n'] - t['good']} + {t['fb_unneeded']}")
        return f"`{v}` {', '.join(per)}"

    n_scale = totals(rows, best, scales=(scales[0],))["n"]
    lines.append(
        f"Reward-scale robustness, per reward scale (of {n_scale} problems each) the problems "
        "not solved correctly + the unneeded fallbacks: without standardisation "
        + "; ".join(per_scale(v) for v in RAW)
        + "; through `solve` " + "; ".join(per_scale(v) for v in SOLVE) + "."
    )
    return lines


# --- in the runner ------------------------------------------------------------------

RUNNER = {  # dual -> (config file, variant, iterations)
    "A.15 episodic: puddle, HiREPS κ = 0.9": ("puddle.toml", "HiREPS bounded (κ=0.9)", 20),
    "A.26 time-indexed: via-point sequencing": ("viapoint_seq.toml", "time-indexed HiREPS", 20),
    "A.29 infinite horizon: pendulum, 5 sub-policies": ("pendulum_inf.toml", "5 sub-policies", 10),
}


def runner_rates(seeds: int, solvers=tuple(dual.SOLVERS), configs: Path = ROOT / "configs") -> list[dict]:
    """Per (dual, solver): the fraction of (seed, iteration[, stage]) updates that fell
    back to the KL-only weights (`entropy_fallback`) in real runs, and the wall
    time of the run after compilation (all seeds in one vmapped block)."""
    from hireps_jax.experiment import build, config, runner  # noqa: PLC0415

    out = []
    for label, (file, variant, iterations) in RUNNER.items():
        for solver in solvers:
            cfg = config.load(configs / file, {"algorithm.solver": solver})
            cfg = config.variants(cfg)[variant]
            exp = build.experiment(cfg)
            hp = build.hyperparameters(cfg, exp.learner)

            def once():
                t0 = time.perf_counter()
                m, _ = runner.run(exp, np.arange(seeds), hp, iterations, chunk=iterations,
                                  block=seeds)
                return m, time.perf_counter() - t0

            _, first = once()
            metrics, seconds = once()
            fb = np.asarray(metrics["entropy_fallback"], bool)
            row = dict(dual=label, solver=solver, seeds=seeds, iterations=iterations,
                       device=f"{jax.devices()[0].platform} {jax.devices()[0].device_kind}",
                       updates=int(fb.size), fallback=float(fb.mean()),
                       not_converged=float(1.0 - np.asarray(metrics["converged"]).mean()),
                       seconds=seconds, first_s=first)
            out.append(row)
            print(f"{label:50s} {solver:7s} fallback {row['fallback']:6.1%} not converged "
                  f"{row['not_converged']:6.1%} {seconds:7.2f} s (first {first:5.1f} s)", flush=True)
    return out


def runner_markdown(tables: list[list[dict]]) -> list[str]:
    """One table per saved or measured set of in-runner rates (its commit and device)."""
    tables = [t for t in tables if t]
    if not tables:
        return []
    out = [
        "## Fallback rates in the runner",
        "",
        "Real runs, all seeds in one vmapped block: the share of updates (seed × iteration) "
        "whose entropy-bounded solve fell back to the KL-only weights (`entropy_fallback`; "
        "A.26: any stage), the share whose solution was not accepted (`converged` false), "
        "and the run's wall time after compilation; each table's configs (`--configs`) with "
        "`algorithm.solver` set.",
        "",
    ]
    for rows in tables:
        r0 = rows[0]
        out += [f"Commit {r0['commit']}, {r0['device']}, jax {r0['jax']}, {r0['seeds']} seeds, "
                f"configs: {r0.get('configs', 'configs/')}:", "",
                "| dual | solver | iterations | updates | fallback | not converged | wall s |",
                "|---|---|---|---|---|---|---|"]
        out += [f"| {r['dual']} | {r['solver']} | {r['iterations']} | {r['updates']} | "
                f"{r['fallback']:.1%} | {r['not_converged']:.1%} | {r['seconds']:.2f} |"
                for r in rows]
        out.append("")
    return out


def markdown(rows, meta, scales) -> str:
    out = [
        "# Dual solvers: jaxopt L-BFGS-B, optax L-BFGS and fixed-trip Newton",
        "",
        "Generated by `scripts/compare_dual_solvers.py`"
        + (" (`--quick`)" if meta["quick"] else "")
        + "; rerun it to refresh.",
        "",
        f"- machine: {meta['nproc']} cores, {meta['cpu']} ({meta['platform']})",
        f"- jax {meta['jax']} (backend {meta['backend']}), jaxopt {meta['jaxopt']}, optax {meta['optax']}",
        f"- git commit: {meta['commit']}",
        f"- date: {meta['date']}",
        f"- batch: {meta['batch']} problems per cell, "
        f"N = {N_SAMPLES} samples, maxiter 200, tol 1e-5, {meta['repeats']} timed run(s) per "
        f"cell after ahead-of-time compilation; total runtime {meta['runtime']:.0f} s, of it "
        f"compilation: {meta['compile']}",
        "",
        "## Conclusion",
        "",
        *conclusion(rows, scales, meta.get("compile_seconds")),
        "",
        "## Setup",
        "",
        "- `solve/<solver>`: `dual.solve(problem, solver=...)` (returns standardised, "
        "entropy fallback, REPS with `entropy=False`).",
        "- `raw/<solver>`: `dual.SOLVERS[solver]` on the problem as "
        "given (no standardisation, one run, no fallback, maxiter 200, tol 1e-5); "
        "*fallback* counts the problems where `solve` would drop the entropy bound "
        "(not converged, or ξ > 0.99 ξ_max with ξ_max = 1e3 in reward units here).",
        "- families: **reps** (O = 1, κ̃ = ∞); **separated** (2..5 active options of 5, "
        "p̃ of the generating option ≈ 0.8–0.99, κ̃ = κ E_q[H(p̃)], κ ~ U[0.6, 0.9]); "
        "**overlap** (2..5 options, logit noise 0.01..0.5, κ = 0.9: hard or infeasible).",
        "- rewards `scale · (φᵀβ - |u|²)`, u ~ N(0, I₂), φ, β ~ N(0, I_dv) (dv = 0: no value "
        "features); ε ~ U[0.2, 1] < log N - log 2, so the KL bound binds in every problem "
        "(without it the optimum puts all weight on at most two (i, o) pairs, KL ≥ log N - log 2).",
        "- columns: *iters* mean/max, as the solver reports them; *fail*: not "
        "converged (solver's own test) or non-finite; *silent*: converged by the solver's "
        "test yet |KL - ε| > 1e-3 or entropy > κ̃ + 1e-3; *KL=ε*: |KL - ε| ≤ 1e-3; *KL≤ε*: "
        "KL ≤ ε + 1e-3; *ent≤κ̃*: entropy ≤ κ̃ + 1e-3 among the *n* problems with the bound "
        "on, converged and not fallen back, κ̃ being the bound the solver used (`solve` "
        "reports it in `DualSolution.kappa` where it raises an infeasible κ̃; raw solvers "
        "use the given κ̃); *κ̃ raised*: of those *n*, how many had κ̃ raised; "
        "*ξ>0*: entropy bound active (ξ > 1e-4·scale); "
        "*fallback (unneeded)*: the entropy bound was dropped (although some solver met "
        "both bounds, with the original κ̃, on that problem); *time*: ms per jitted, vmapped batch (min of runs).",
        "- *not solved correctly*: failed, or a bound missed (KL not at ε, or entropy above "
        "κ̃ where the bound was kept).",
        "",
        "## Totals per solver",
        "",
        "| solver | problems | not correct | fail | silent | KL=ε | KL≤ε | ent≤κ̃ (n) | κ̃ raised | fallback (unneeded) | iters mean/max | Σ time ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for fams, label in ((FAMILIES, "all"), (("reps", "separated"), "feasible"), (("overlap",), "overlap")):
        for v in VARIANTS:
            t = totals(rows, v, families=fams)
            out.append(
                f"| {v} ({label}) | {t['n']} | {t['n'] - t['good']} | {t['failures']} | "
                f"{t['silent']} | {_fmt_frac(t['kl_bind'])} | {_fmt_frac(t['kl_le'])} | "
                f"{_fmt_frac(t['ent_ok'])} ({t['ent_n']}) | {t['raised']} | "
                f"{t['fallback']} ({t['fb_unneeded']}) | "
                f"{t['it_mean']:.1f}/{t['it_max']} | {_fmt_time(t['time'])} |"
            )
    for family in FAMILIES:
        out += [
            "",
            f"## {family}",
            "",
            "| dv | scale | solver | iters mean/max | fail | silent | KL=ε | KL≤ε | ent≤κ̃ (n) | κ̃ raised | ξ>0 | fallback (unneeded) | time ms |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            if r["family"] != family:
                continue
            ent = "—" if r["ent_ok"] is None else f"{_fmt_frac(r['ent_ok'])} ({r['ent_n']})"
            fb = "—" if r["fallback"] is None else f"{r['fallback']} ({r['fb_unneeded']})"
            raised = "—" if r["raised"] is None else str(r["raised"])
            out.append(
                f"| {r['dv']} | {_fmt_scale(r['scale'])} | {r['variant']} | "
                f"{r['it_mean']:.1f}/{r['it_max']} | {r['failures']} | {r['silent']} | "
                f"{_fmt_frac(r['kl_bind'])} | {_fmt_frac(r['kl_le'])} | {ent} | {raised} | "
                f"{_fmt_frac(r['xi_pos'])} | {fb} | {_fmt_time(r['time'])} |"
            )
    out.append("")
    out += runner_markdown(meta.get("runner_tables", []))
    return "\n".join(out)


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true",
        help="short version: 8 problems per cell, dv = 3 only, scales 1 and 1e4",
    )
    ap.add_argument(
        "--batch", type=int, default=None,
        help="problems per cell (default 32, quick 8)",
    )
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per cell (min is reported)")
    ap.add_argument("--compile-workers", type=int, default=2,
                    help="XLA compilations run in parallel (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--out", type=Path, default=None,
        help="markdown output (default docs/DUAL_SOLVERS.md; --quick: runs/dual_solvers_quick.md)",
    )
    ap.add_argument("--render", type=Path, default=None,
                    help="only rewrite the markdown from a saved runs/dual_solvers.json")
    ap.add_argument("--runner-seeds", type=int, default=0,
                    help="measure the in-runner fallback rates here with this many seeds")
    ap.add_argument("--runner-only", type=Path, default=None, metavar="JSON",
                    help="only measure the in-runner fallback rates, save them to JSON")
    ap.add_argument("--runner-saved", type=Path, nargs="*", default=[], metavar="JSON",
                    help="in-runner rates saved by --runner-only (other commits or devices)")
    ap.add_argument("--configs", type=Path, default=ROOT / "configs",
                    help="where the runner rates' configs are (e.g. an earlier commit's)")
    ap.add_argument("--commit", default=None,
                    help="the commit of the code measured, where git cannot tell (a copy)")
    args = ap.parse_args(argv)
    if args.runner_only is not None:
        commit = args.commit or _git_commit()  # before measuring: the code now imported
        rows = runner_rates(args.runner_seeds or 10, configs=args.configs)
        for r in rows:
            r.update(commit=commit, jax=jax.__version__, configs=str(args.configs))
        write_atomic(args.runner_only, json.dumps(rows, indent=1))
        print(f"wrote {args.runner_only}")
        return
    if args.render is not None:
        saved = json.loads(args.render.read_text())
        saved["meta"]["runner_tables"] = saved["meta"].get("runner_tables", []) + [
            json.loads(f.read_text()) for f in args.runner_saved]
        out = args.out or ROOT / ("runs/dual_solvers_quick.md" if saved["meta"]["quick"]
                                  else "docs/DUAL_SOLVERS.md")
        write_atomic(out, markdown(saved["rows"], saved["meta"], tuple(saved["meta"]["scales"])))
        print(f"wrote {out}")
        return
    if args.out is None:
        args.out = ROOT / ("runs/dual_solvers_quick.md" if args.quick else "docs/DUAL_SOLVERS.md")
    batch = args.batch or (8 if args.quick else 32)
    repeats = max(args.repeats, 1)
    scales = (1.0, 1e4) if args.quick else SCALES
    value_dims = (3,) if args.quick else VALUE_DIMS
    start = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    cells = [
        (family, dv, scale, make_batch(family, dv, scale, batch, rng))
        for family in FAMILIES for dv in value_dims for scale in scales
    ]
    jobs = [(v, family != "reps", p) for family, _, _, p in cells for v in VARIANTS]
    compile_wall = compile_all(jobs, args.compile_workers)
    print(f"compiled {len(_COMPILED)} solver functions in {compile_wall:.0f} s", flush=True)
    run_cell(VARIANTS[0], cells[0][3], cells[0][0] != "reps", 1)  # warm-up (first execution)
    rows = []
    for family, dv, scale, problem in cells:
        cell_rows, cell_masks = [], []
        for variant in VARIANTS:
            out, t = run_cell(variant, problem, family != "reps", repeats)
            row, masks = summarise(out, problem, family, scale)
            row.update(family=family, dv=dv, scale=scale, variant=variant, time=t)
            cell_rows.append(row)
            cell_masks.append(masks)
        # a fallback is unneeded where some solver met both bounds on that problem
        feasible = np.any([m["met"] for m in cell_masks], axis=0)
        for row, masks in zip(cell_rows, cell_masks):
            row["fb_unneeded"] = int(np.sum(masks["fallback"] & feasible))
            rows.append(row)
        for row in cell_rows:
            print(
                f"{family:9s} dv={dv} scale={scale:<7g} {row['variant']:12s} "
                f"it {row['it_mean']:6.1f}/{row['it_max']:3d} fail {row['failures']:3d} "
                f"KL=ε {_fmt_frac(row['kl_bind']):>4s} ent {_fmt_frac(row['ent_ok']):>4s} "
                f"fb {row['fallback'] if row['fallback'] is not None else '-'} "
                f"(unneeded {row['fb_unneeded']}) silent {row['silent']} "
                f"{1e3 * row['time']:7.1f} ms",
                flush=True,
            )
    import optax  # noqa: PLC0415
    from importlib.metadata import version  # noqa: PLC0415

    meta = dict(
        quick=args.quick,
        nproc=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        cpu=store.cpu_model(),
        platform=platform.platform(terse=True),
        jax=jax.__version__,
        backend=jax.default_backend(),
        jaxopt=version("jaxopt"),
        optax=optax.__version__,
        commit=_git_commit(),
        date=datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        batch=batch,
        repeats=repeats,
        compile=f"{compile_wall:.0f} s wall, {len(_COMPILED)} functions, "
        f"{args.compile_workers} in parallel (" + ", ".join(
            f"{v} {t:.0f} s" for v, t in COMPILE_SECONDS.items()) + ")",
        runtime=time.perf_counter() - start,
    )
    meta["compile_seconds"] = dict(COMPILE_SECONDS)
    meta["runner_tables"] = [json.loads(f.read_text()) for f in args.runner_saved]
    if args.runner_seeds > 0:
        measured = runner_rates(args.runner_seeds, configs=args.configs)
        for r in measured:
            r.update(commit=meta["commit"], jax=jax.__version__, configs=str(args.configs))
        meta["runner_tables"].append(measured)
    meta["runtime"] = time.perf_counter() - start
    meta["scales"] = list(scales)
    text = markdown(rows, meta, scales)
    write_atomic(args.out, text)
    data = args.out.with_suffix(".json") if args.quick else ROOT / "runs" / "dual_solvers.json"
    write_atomic(data, json.dumps(dict(meta=meta, rows=rows), indent=1))
    print("\n".join(conclusion(rows, scales, meta["compile_seconds"])))
    print(f"wrote {args.out} ({meta['runtime']:.0f} s)")


if __name__ == "__main__":
    main()
