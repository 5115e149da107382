"""Run the chapter-2 experiments and regenerate docs/RESULTS.md.

Each experiment of docs/CLAIMS.md (rows bimodal, puddle,
tetherball-planar, reaching, tetherball-arm, viapoint-seq, hockey,
pendulum-inf, ball-beam) runs from its config in configs/ with the config's
seeds (10 unless the thesis says otherwise) into results/<name>/ (resumable;
finished groups are reused), then each thesis claim is checked on the saved
metrics. Usage:

    .venv/bin/python scripts/reproduce.py            # run what is missing, write the report
    .venv/bin/python scripts/reproduce.py --report   # only rewrite the report from saved runs
    .venv/bin/python scripts/reproduce.py --only puddle bimodal
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hireps_jax  # noqa: E402,F401  (sets XLA flags)
from hireps_envs.tetherball import count_modes  # noqa: E402
from hireps_jax import registry  # noqa: E402
from hireps_jax.experiment import config, plots, store, sweep  # noqa: E402

RESULTS = ROOT / "results"
DOCS = ROOT / "docs"

# name -> (config file, sweep over dotted keys)
EXPERIMENTS = {
    "bimodal": ("bimodal.toml", {}),
    "puddle": ("puddle.toml", {}),
    "tetherball_planar": ("tetherball_planar.toml", {}),
    "tetherball_planar_nocontext": ("tetherball_planar_nocontext.toml", {}),
    "reaching_baselines": ("reaching_baselines.toml", {"hyperparameters.init_std": [0.1, 0.3, 1.0]}),
    "reaching_kappa": ("reaching.toml", {"hyperparameters.kappa": [0.7, 0.8, 0.9, 1.0, float("inf")]}),
    "reaching_sigma_mu": ("reaching.toml", {"hyperparameters.init_mean_std": [0.0, 0.5, 1.5]}),
    "reaching_assignment": ("reaching.toml", {"algorithm.assignment": ["soft", "hard"]}),
    "reaching_blocking": ("reaching_blocking.toml", {}),
    "ball_beam": ("ball_beam.toml", {}),
    "viapoint_seq": ("viapoint_seq.toml", {}),
    "pendulum_options": ("pendulum_inf.toml", {}),
    "pendulum_flat": ("pendulum_flat.toml", {}),
    "pendulum_hold": ("pendulum_hold.toml", {"task.d": [1, 3, 5, 10]}),
    "pendulum_kmeans": ("pendulum_kmeans.toml", {}),
    "hockey": ("hockey.toml", {}),
    "tetherball_arm": ("tetherball_arm.toml", {}),
}


def run_all(names, seeds):
    for name in names:
        cfg_file, grid = EXPERIMENTS[name]
        path = ROOT / "configs" / cfg_file
        cfg = config.load(path)
        out = RESULTS / name
        record = out / "record.json"
        if record.exists() and '"complete"' in record.read_text():
            print(f"{name}: saved run found in {out.relative_to(ROOT)}")
            continue
        t0 = time.time()
        groups = sweep.plan(cfg, grid, source=str(path))
        base = {"config": cfg_file, "sweep": grid}
        sweep.execute(groups, seeds or cfg.seeds, out, progress=True, base=base)
        plots.plot_runs([out])
        print(f"{name}: {time.time() - t0:.0f} s")


# ---------------------------------------------------------------- analysis helpers


def by_label(name):
    return {p["label"]: p for p in store.load_run(RESULTS / name)}


def auc(point, metric="reward_eval"):
    """Mean over iterations and seeds: area under the learning curve."""
    return float(np.mean(point["metrics"][metric]))


def final(point, metric="reward_eval", last=5):
    return float(np.mean(point["metrics"][metric][:, -last:]))


def per_seed_final(point, metric="reward_eval", last=5):
    return np.mean(point["metrics"][metric][:, -last:], axis=1)


def fmt(x):
    return f"{x:.3g}"


def row(exp, claim, ours, holds):
    return {"exp": exp, "claim": claim, "ours": ours, "holds": holds}


def covered_goals(point, goals, radius=0.3):
    """Per seed: how many goals have an active option mean within `radius` at the end."""
    mean = point["metrics"]["option_mean"][:, -1]  # (S, O, 2)
    active = point["metrics"]["option_active"][:, -1]  # (S, O)
    d = np.linalg.norm(mean[:, :, None, :] - np.asarray(goals)[None, None], axis=-1)  # (S, O, G)
    near = (d < radius) & active[:, :, None]
    return near.any(axis=1).sum(axis=1)


# ---------------------------------------------------------------- claims


def check_bimodal():
    pts = by_label("bimodal")
    task = registry.make("bimodal")
    goals = np.array([task.goal1, task.goal2])
    both = {k: float(np.mean(covered_goals(p, goals) == 2)) for k, p in pts.items()}
    early = {k: float(np.mean(p["metrics"]["reward"][:, :10])) for k, p in pts.items()}
    ours = "; ".join(
        f"{k}: both goals held in {both[k]:.0%} of seeds, mean sample return (it. 1-10) {fmt(early[k])}"
        for k in pts
    )
    holds = both["HiREPS κ=0.8"] >= 0.7 and both["HiREPS κ=0.8"] > both["HiREPS κ=∞"]
    return [row("bimodal", "REPS and HiREPS κ̃=∞ average over both modes; κ̃=0.8 separates its two "
                "sub-policies onto both modes", ours, holds)]


def puddle_modes(point):
    """Per seed: 1 if active options go both above and below the puddle at the end."""
    mean = point["metrics"]["option_mean"][:, -1]
    active = point["metrics"]["option_active"][:, -1]
    side = np.sign(mean[:, :, 1] + mean[:, :, 2])
    up = ((side > 0) & active).any(axis=1)
    down = ((side < 0) & active).any(axis=1)
    return up & down


def check_puddle():
    pts = by_label("puddle")
    r, u, b = pts["REPS"], pts["HiREPS unbounded (κ=∞)"], pts["HiREPS bounded (κ=0.9)"]
    a = {k: auc(p) for k, p in pts.items()}
    ours = "; ".join(f"{k}: AUC {fmt(a[k])}, final {fmt(final(p))}" for k, p in pts.items())
    modes = {k: float(np.mean(puddle_modes(p))) for k, p in pts.items() if k != "REPS"}
    ours2 = "; ".join(f"{k}: both modes in {v:.0%} of seeds" for k, v in modes.items())
    return [
        row("puddle", "bounded HiREPS > unbounded HiREPS > REPS in learning speed (area under "
            "the mean-policy learning curve)", ours, auc(b) > auc(u) > auc(r)),
        row("puddle", "bounded HiREPS finds both modes", ours2,
            modes["HiREPS bounded (κ=0.9)"] >= 0.7),
    ]


def tetherball_mode_count(point, task, last=10):
    """Per seed: modes by the count of §2.9.1 at the end (no-context task)."""
    m = point["metrics"]
    counts = []
    for s in range(m["option_mean"].shape[0]):
        n = m["option_samples"][s, -last:]
        rew = np.where(n > 0, m["option_reward"][s, -last:], 0.0).sum(0) / np.maximum(n.sum(0), 1)
        used = (n.sum(0) > 0) & m["option_active"][s, -1]
        means = m["option_mean"][s, -1]
        low = np.asarray(task.context_low + task.action_low)
        high = np.asarray(task.context_high + task.action_high)
        ctx = np.zeros((means.shape[0], task.context_dim))
        counts.append(int(count_modes(ctx, means, rew, used, low, high)))
    return np.asarray(counts)


def check_tetherball():
    out = []
    pts = by_label("tetherball_planar")
    r, u, b = pts["REPS"], pts["HiREPS κ=∞"], pts["HiREPS κ=0.9"]
    ours = "; ".join(f"{k}: AUC {fmt(auc(p))}, final {fmt(final(p))}" for k, p in pts.items())
    out.append(row("tetherball-planar", "with context: bounded HiREPS > unbounded > REPS",
                   ours, auc(b) > auc(u) > auc(r)))
    pts = by_label("tetherball_planar_nocontext")
    r, u, b = pts["REPS"], pts["HiREPS κ=∞"], pts["HiREPS κ=0.9"]
    ours = "; ".join(f"{k}: AUC {fmt(auc(p))}, final {fmt(final(p))}" for k, p in pts.items())
    same_level = abs(final(r) - final(b)) <= 0.1 * max(abs(final(b)), 0.1)
    out.append(row("tetherball-planar", "no context: REPS is slower but reaches the same level",
                   ours, auc(r) < min(auc(u), auc(b)) and same_level))
    task = registry.make("tetherball-planar", contextual=False)
    modes = {k: tetherball_mode_count(p, task) for k, p in pts.items() if k != "REPS"}
    active = {k: float(np.mean(p["metrics"]["active_options"][:, -1])) for k, p in pts.items()
              if k != "REPS"}
    ours = "; ".join(f"{k}: {active[k]:.1f} sub-policies left, {modes[k].mean():.1f} modes"
                     for k in modes)
    out.append(row("tetherball-planar", "bounding uses fewer sub-policies yet finds more modes "
                   "(5 partitions per dimension, mean reward > -1)", ours,
                   active["HiREPS κ=0.9"] < active["HiREPS κ=∞"]
                   and modes["HiREPS κ=0.9"].mean() > modes["HiREPS κ=∞"].mean()))
    return out


def best_by_label_prefix(pts, prefix):
    cands = {k: p for k, p in pts.items() if k.startswith(prefix + " ")}
    k = max(cands, key=lambda k: auc(cands[k]))
    return k, cands[k]


def check_reaching():
    out = []
    pts = by_label("reaching_baselines")
    best = {m: best_by_label_prefix(pts, m) for m in ("HiREPS", "PI^BB", "CMA-ES", "NES")}
    ours = "; ".join(f"{lab}: AUC {fmt(auc(p))}, final {fmt(final(p))}" for lab, p in best.values())
    h = auc(best["HiREPS"][1])
    out.append(row("reaching", "HiREPS converges faster than PI^BB, CMA-ES and NES (10 samples/"
                   "iteration, each at its best initial std of 0.1/0.3/1.0)", ours,
                   all(h > auc(p) for m, (_, p) in best.items() if m != "HiREPS")))
    pts = by_label("reaching_kappa")
    a = {k: auc(p) for k, p in pts.items()}
    ours = "; ".join(f"{k}: AUC {fmt(v)}" for k, v in a.items())
    k09 = a["kappa=0.9"]
    out.append(row("reaching", "κ=0.9 learns fastest; κ ≥ 1 is slower", ours,
                   k09 >= max(a.values()) - 1e-9 and a["kappa=1.0"] < k09 and a["kappa=inf"] < k09))
    pts = by_label("reaching_sigma_mu")
    fin = {k: final(p) for k, p in pts.items()}
    ours = "; ".join(f"{k}: AUC {fmt(auc(p))}, final {fmt(fin[k])}" for k, p in pts.items())
    spread = max(fin.values()) - min(fin.values())
    out.append(row("reaching", "the spread Σ_μ of the initial option means has a negligible "
                   "overall effect (final returns within 0.1)", ours, spread <= 0.1))
    pts = by_label("reaching_assignment")
    s, hd = pts["assignment=soft"], pts["assignment=hard"]
    early = {k: float(np.mean(p["metrics"]["reward_eval"][:, :10])) for k, p in pts.items()}
    ours = "; ".join(f"{k}: mean return it. 1-10 {fmt(early[k])}, final {fmt(final(p))}"
                     for k, p in pts.items())
    out.append(row("reaching", "soft assignments beat hard ones asymptotically (hard ones are "
                   "faster early)", ours, final(s) > final(hd)))
    pts = by_label("reaching_blocking")
    rec = {k: float(np.mean(per_seed_final(p) > -0.5)) for k, p in pts.items()}
    ours = "; ".join(f"{k}: {v:.0%} of seeds recover (final return > -0.5)" for k, v in rec.items())
    out.append(row("reaching", "after blocking at iteration 30, about half the 1-option trials "
                   "fail to recover; more options recover more", ours,
                   0.2 <= 1 - rec["1 option"] <= 0.8 and rec["20 options"] > rec["1 option"]))
    return out


# ---------------------------------------------------------------- §2.9.1, §2.9.3-2.9.5


def seeds_above(point, threshold, metric="reward_eval", last=5):
    return float(np.mean(per_seed_final(point, metric, last) > threshold))


def check_viapoint():
    from hireps_envs.viapoint import VIA_POINTS

    pts = by_label("viapoint_seq")
    seq, epi = pts["time-indexed HiREPS"], pts["episodic HiREPS"]
    # distinct (via point at 0.5 s, via point at 1.0 s) pairs the active options' goals aim at
    mean = seq["metrics"]["option_mean"][:, -1]  # (S, K, O, da); goal = last entry
    active = seq["metrics"]["option_active"][:, -1]  # (S, K, O)
    near = [np.argmin(np.abs(mean[:, k, :, -1, None] - np.asarray(VIA_POINTS[2 * k + 1])), axis=-1)
            for k in range(2)]
    counts = [len({(a, b) for a, ok_a in zip(near[0][i], active[i, 0]) if ok_a
                   for b, ok_b in zip(near[1][i], active[i, 1]) if ok_b}) for i in range(len(mean))]
    ours = (f"time-indexed: AUC {fmt(auc(seq))}, final {fmt(final(seq))}; episodic: AUC "
            f"{fmt(auc(epi))}, final {fmt(final(epi))}; via-point pairs (0.5 s, 1.0 s) aimed at by "
            f"active options: {np.mean(counts):.1f} of 6 on average")
    return [row("viapoint-seq", "time-indexed HiREPS learns faster and to a higher final reward "
                "than episodic HiREPS; several (not all) solutions found", ours,
                auc(seq) > auc(epi) and final(seq) > final(epi) and 1 < np.mean(counts) < 6)]


def check_hockey():
    pts = by_label("hockey")
    seq, epi = pts["time-indexed HiREPS"], pts["episodic HiREPS"]
    zone = float(np.mean(seq["metrics"]["final_reward"][:, -5:]))
    episodes = seq["metrics"]["reward"].shape[1] * 30
    ours = (f"after {episodes} episodes: time-indexed: final mean-policy return {fmt(final(seq))} (zone reward of its "
            f"samples {fmt(zone)}), AUC {fmt(auc(seq))}; episodic 42-D: final {fmt(final(epi))}, "
            f"AUC {fmt(auc(epi))} (returns = zone reward − Σ per-strike miss distance)")
    return [row("hockey", "sequencing reaches ≈2.3 mean reward after 1500 episodes; episodic "
                "(42-D) ≈1.4", ours, final(seq) > final(epi) + 0.5 and final(seq) >= 1.8)]


UPRIGHT = 400.0  # reward_eval_end above this: upright within ~0.2 rad and nearly still


def check_pendulum_options():
    out = []
    pts = by_label("pendulum_options")
    up = {k: seeds_above(p, UPRIGHT, "reward_eval_end") for k, p in pts.items()}
    ours = "; ".join(f"{k}: {up[k]:.0%} of seeds upright at the end, AUC {fmt(auc(p))}, final "
                     f"{fmt(final(p))}" for k, p in pts.items())
    one, five, ten = (pts[f"{n} sub-polic{'y' if n == 1 else 'ies'}"] for n in (1, 5, 10))
    out.append(row("pendulum-inf", "1 linear sub-policy fails; 5 learn the swing-up; 10 no "
                   "better than 5 (upright = mean reward > 400 over the evaluation's last fifth)",
                   ours, up["1 sub-policy"] <= 0.2 and up["5 sub-policies"] >= 0.7
                   and final(ten) <= final(five) + 0.1 * abs(final(five))))
    return out


def check_pendulum_hold():
    out = []
    pts = by_label("pendulum_hold")
    a = {k: auc(p) for k, p in pts.items()}
    ours = "; ".join(f"{k}: AUC {fmt(v)}, upright {seeds_above(pts[k], UPRIGHT, 'reward_eval_end'):.0%}"
                     for k, v in a.items())
    out.append(row("pendulum-inf", "holding each decision for d > 1 control steps learns faster "
                   "up to d = 5; d > 5 is worse", ours,
                   a["d=1"] < a["d=3"] < a["d=5"] and a["d=10"] < a["d=5"]))
    return out


def check_pendulum_kmeans():
    out = []
    pts = by_label("pendulum_kmeans")
    up = {k: seeds_above(p, UPRIGHT, "reward_eval_end") for k, p in pts.items()}
    ours = "; ".join(f"{k}: AUC {fmt(auc(p))}, upright {up[k]:.0%}" for k, p in pts.items())
    learned = pts["learned gating, 5 options"]
    kmeans = {k: p for k, p in pts.items() if k.startswith("K-means")}
    out.append(row("pendulum-inf", "a constant K-means gating fails even with 100 options; "
                   "the learned gating with 5 options is better", ours,
                   all(auc(p) < auc(learned) for p in kmeans.values())
                   and up["K-means gating, 100 options"] < 0.5))
    return out


def check_pendulum_flat():
    out = []
    pts = by_label("pendulum_flat")
    h, f = pts["HiREPS, 5 linear sub-policies"], pts["flat policy on squared features"]
    early = {k: float(np.mean(p["metrics"]["reward_eval"][:, :10])) for k, p in pts.items()}
    ours = "; ".join(f"{k}: mean return it. 1-10 {fmt(early[k])}, final {fmt(final(p))}"
                     for k, p in pts.items())
    out.append(row("pendulum-inf", "a flat non-linear policy learns faster at first but ends "
                   "lower", ours, early["flat policy on squared features"]
                   > early["HiREPS, 5 linear sub-policies"] and final(f) < final(h)))
    return out


BALANCED = -0.045  # per-decision reward: ball within ~3 cm of a goal, nearly still


def check_ball_beam():
    p = by_label("ball_beam")["ball_beam"]
    at30 = p["metrics"]["reward_eval_end"][:, 9]  # after 10 iterations × 3 rollouts
    ours = (f"after 30 rollouts (10 iterations) {np.mean(at30 > BALANCED):.0%} of seeds balance "
            f"the ball at a goal (reward > {BALANCED} per decision over the evaluation's last "
            f"fifth; median {fmt(float(np.median(at30)))}); final {fmt(final(p, 'reward_eval_end'))}")
    return [row("ball-beam", "learns the task within 30 episodes in all trials", ours,
                bool(np.all(at30 > BALANCED)))]


def winding_directions(task, means, active):
    """Per seed: the set of winding directions (+1 right, -1 left) of the active
    options' mean strikes, by simulating each mean (`TetherballArm.outcome`)."""
    import jax

    @jax.jit
    def direction(action):
        out = task.outcome(task.simulate(action)[0])
        return jnp.where(out["wound"], out["direction"], 0.0)

    flat = np.asarray(jax.vmap(direction)(jnp.asarray(means.reshape(-1, means.shape[-1]))))
    flat = flat.reshape(means.shape[:2])
    return [set(flat[i][active[i] & (flat[i] != 0)].astype(int).tolist()) for i in range(len(flat))]


def check_tetherball_arm():
    pts = by_label("tetherball_arm")
    h, r = pts["HiREPS"], pts["REPS"]
    wound = {k: seeds_above(p, 0.0) for k, p in pts.items()}
    m = h["metrics"]
    dirs = winding_directions(registry.make("tetherball-arm"), m["option_mean"][:, -1],
                              m["option_active"][:, -1])
    both = float(np.mean([d == {-1, 1} for d in dirs]))
    ours = (f"after {m['reward'].shape[1]} iterations: HiREPS: wound in {wound['HiREPS']:.0%} of "
            f"seeds (final mean-policy return > 0), "
            f"winding directions of the active options' means per seed "
            f"{[sorted(d) for d in dirs]} (both in {both:.0%}), AUC {fmt(auc(h))}, final "
            f"{fmt(final(h))}; REPS: wound in {wound['REPS']:.0%}, AUC {fmt(auc(r))}, final "
            f"{fmt(final(r))}")
    return [row("tetherball-arm", "after 100 iterations the ball winds around in 5/5 trials; "
                "left and right modes both present; HiREPS learns faster than REPS, same asymptote",
                ours, wound["HiREPS"] == 1.0 and both > 0.5 and auc(h) > auc(r))]


CHECKS = {
    "bimodal": (check_bimodal, ["bimodal"]),
    "puddle": (check_puddle, ["puddle"]),
    "tetherball": (check_tetherball, ["tetherball_planar", "tetherball_planar_nocontext"]),
    "reaching": (check_reaching, ["reaching_baselines", "reaching_kappa", "reaching_sigma_mu",
                                  "reaching_assignment", "reaching_blocking"]),
    "tetherball_arm": (check_tetherball_arm, ["tetherball_arm"]),
    "viapoint": (check_viapoint, ["viapoint_seq"]),
    "hockey": (check_hockey, ["hockey"]),
    "pendulum options": (check_pendulum_options, ["pendulum_options"]),
    "pendulum hold": (check_pendulum_hold, ["pendulum_hold"]),
    "pendulum K-means": (check_pendulum_kmeans, ["pendulum_kmeans"]),
    "pendulum flat": (check_pendulum_flat, ["pendulum_flat"]),
    "ball_beam": (check_ball_beam, ["ball_beam"]),
}


# What each thesis figure shows, as plots.plot_runs keywords; default: the mean
# policy's reward against iterations, mean ± std over seeds.
REWARD = ["reward_eval"]
FIGURES = {
    "bimodal": {"metrics": ["reward_eval", "reward"]},  # Fig 2.2 is a sketch; the claim uses both
    "tetherball_planar": {"metrics": REWARD + ["active_options"]},  # Fig 2.5a, c
    "tetherball_planar_nocontext": {"metrics": REWARD + ["active_options"]},  # Fig 2.5b, c
    "hockey": {"metrics": REWARD + ["final_reward"], "x": "episode"},  # Fig 2.14: vs episodes
    "ball_beam": {"metrics": REWARD + ["reward_eval_end"], "x": "episode"},  # Fig 2.19b
    **{n: {"metrics": REWARD + ["reward_eval_end"]}  # Figs 2.16-2.18 (the claims' upright test)
       for n in ("pendulum_options", "pendulum_hold", "pendulum_kmeans", "pendulum_flat")},
}
FIGURES.update({n: {"metrics": REWARD} for n in EXPERIMENTS if n not in FIGURES})


def _read(path: Path) -> str:
    return path.read_text() if path.exists() else ""


def write_report():
    rows, figures, records = [], [], {}
    for key, (check, names) in CHECKS.items():
        if not all('"complete"' in _read(RESULTS / n / "record.json") for n in names):
            rows.append(row(key, "(not run)", "no saved run in results/", None))
            continue
        rows.extend(check())
        for n in names:
            plots.plot_runs([RESULTS / n], DOCS / "figures" / f"{n}.png", **FIGURES.get(n, {}))
            figures.append(n)
            records[n] = store.load_run_record(RESULTS / n)
    env = next(iter(records.values()), {})
    lines = [
        "# Reproduction of the thesis' HiREPS experiments (chapter 2)",
        "",
        "Generated by `make reproduce` (`.venv/bin/python scripts/reproduce.py`) from the saved",
        "runs in `results/` (`--report` rewrites this page and its figures from them); do not",
        "edit by hand. Each claim is the thesis' own (C. Daniel, *Learning Hierarchical Policies "
        "from Human Ratings*, TU Darmstadt 2016; the list with the setups is `docs/CLAIMS.md`); \"ours\" is",
        "measured on the return of the exploration-free (mean) policy unless stated. AUC is the",
        "mean over all iterations and seeds of that return (higher learns faster).",
        "",
        f"- Machine: {env.get('host', {}).get('cpu', '?')}, {env.get('host', {}).get('cpus', '?')} "
        f"cores, device {env.get('device', {}).get('kind', '?')}",
        "- Seeds per point (0..n-1): " + "; ".join(
            f"{n} for {', '.join(k for k, r in records.items() if r.get('seeds') == n)}"
            for n in sorted({r.get("seeds") for r in records.values()}, key=str)),
        f"- Commit(s): {', '.join(sorted({r.get('commit', '?') for r in records.values()}))}",
        f"- jax {env.get('versions', {}).get('jax', '?')}, total wall time "
        f"{sum(r.get('wall_time_s', 0) for r in records.values()):.0f} s",
        "",
        "| experiment | thesis claim | ours | holds |",
        "|---|---|---|---|",
    ]
    for r in rows:
        verdict = {True: "holds", False: "does not hold", None: "not run"}[r["holds"]]
        lines.append(f"| {r['exp']} | {r['claim']} | {r['ours']} | {verdict} |")
    lines += ["", "## Learning curves (mean ± std over seeds)", ""]
    for n in figures:
        lines += [f"### {n}", "", f"![{n}](figures/{n}.png)", ""]
    store.atomic_write_bytes(DOCS / "RESULTS.md", ("\n".join(lines) + "\n").encode())
    print(f"wrote {DOCS / 'RESULTS.md'}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--report", action="store_true", help="only rewrite the report")
    parser.add_argument("--only", nargs="*", choices=sorted(EXPERIMENTS), help="run only these")
    parser.add_argument("--seeds", type=int, default=None, help="default: each config's")
    args = parser.parse_args()
    if not args.report:
        run_all(args.only or list(EXPERIMENTS), args.seeds)
    write_report()


if __name__ == "__main__":
    main()
