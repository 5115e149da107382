"""Run the thesis' experiments (chapters 2 to 4) and regenerate docs/RESULTS.md.

Each experiment of docs/CLAIMS.md (rows bimodal, puddle, tetherball-planar,
reaching, tetherball-arm, viapoint-seq, hockey, pendulum-inf, ball-beam) runs
from its config in configs/ with the config's seeds into results/<name>/
(resumable; finished groups are reused), then each thesis claim is checked on
the saved metrics. Every check states when and what it counts; proportions of
seeds carry Wilson 95 % intervals, differences of per-seed means Welch 95 %
intervals, and a claim holds / does not hold / is not decided by where those
intervals lie (`verdict`). Sensitivity sweeps over settings the thesis leaves
open are reported beside the claims. Usage:

    .venv/bin/python scripts/reproduce.py            # run what is missing, write the report
    .venv/bin/python scripts/reproduce.py --report   # only rewrite the report from saved runs
    .venv/bin/python scripts/reproduce.py --only puddle bimodal
    .venv/bin/python scripts/reproduce.py --results /tmp/r --docs /tmp/d --seeds 2 --iterations 3
        # a smoke run: shortened runs are named as such in the report's header
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hireps_jax  # noqa: E402,F401  (sets XLA flags)
from hireps_envs.tetherball import count_modes  # noqa: E402
from hireps_jax import compile_cache  # noqa: E402
from hireps_jax import registry  # noqa: E402
from hireps_jax.experiment import config, plots, store, sweep  # noqa: E402
from hireps_jax.experiment.verdicts import (  # noqa: E402
    FAILS, HOLDS, INF, NOT_RUN, UNDECIDED, Est, all_of, mean_diff, share, share_diff, verdict,
)

RESULTS = ROOT / "results"
DOCS = ROOT / "docs"


class Exp(NamedTuple):
    """A config, a sweep over dotted keys, and whether its variants run (False:
    only the base config, swept)."""

    config: str
    grid: dict = {}
    variants: bool = True


EXPERIMENTS = {
    "bimodal": Exp("bimodal.toml"),
    "puddle": Exp("puddle.toml"),
    "tetherball_planar": Exp("tetherball_planar.toml"),
    "tetherball_planar_nocontext": Exp("tetherball_planar_nocontext.toml"),
    "reaching_baselines": Exp("reaching_baselines.toml", {"hyperparameters.init_std": [0.1, 0.3, 1.0]}),
    "reaching_kappa": Exp("reaching.toml", {"hyperparameters.kappa": [0.7, 0.8, 0.9, 1.0, INF]}),
    "reaching_sigma_mu": Exp("reaching.toml", {"hyperparameters.init_mean_std": [0.0, 0.5, 1.5]}),
    "reaching_assignment": Exp("reaching.toml", {"algorithm.assignment": ["soft", "hard"]}),
    "reaching_blocking": Exp("reaching_blocking.toml"),
    "ball_beam": Exp("ball_beam.toml"),
    "viapoint_seq": Exp("viapoint_seq.toml"),
    "pendulum_options": Exp("pendulum_inf.toml"),
    "pendulum_flat": Exp("pendulum_flat.toml"),
    "pendulum_hold": Exp("pendulum_hold.toml", {"task.d": [1, 3, 5, 10]}),
    "pendulum_kmeans": Exp("pendulum_kmeans.toml"),
    "hockey": Exp("hockey.toml"),
    "tetherball_arm": Exp("tetherball_arm.toml"),
    "options_pendulum": Exp("options_pendulum.toml"),  # chapter 3, §3.5.2
    "arl_fivelink": Exp("arl_fivelink.toml"),  # chapter 4, §4.6.1-4.6.2
    "arl_fivelink_pi": Exp("arl_fivelink_pi.toml"),
    "arl_fivelink_epd": Exp("arl_fivelink_epd.toml"),
    "arl_fivelink_constraints": Exp("arl_fivelink_constraints.toml"),  # Fig 4.11
    "arl_viapoint": Exp("arl_viapoint.toml"),  # Table 4.2
    "arl_viapoint_bpg": Exp("arl_viapoint_bpg.toml"),  # Fig 4.9
    "arl_pendulum": Exp("arl_pendulum.toml"),  # Fig 4.14
    # sensitivity sweeps over what the thesis leaves open (base config = bounded HiREPS)
    "bimodal_sensitivity": Exp("bimodal.toml", {
        "samples_per_iteration": [10, 20], "algorithm.min_samples_per_option": [2, 5],
        "algorithm.prune_threshold": [0.0, 1e-4], "hyperparameters.kappa": [0.8, INF]}, False),
    "puddle_sensitivity": Exp("puddle.toml", {
        "hyperparameters.kappa": [0.5, 0.7, 0.9, INF], "algorithm.prune_threshold": [0.0, 1e-4]},
        False),
    "viapoint_solver": Exp("viapoint_seq.toml", {"algorithm.solver": ["optax"]}),
    "options_pendulum_sensitivity": Exp("options_pendulum.toml", {
        "iterations": [150], "hyperparameters.epsilon": [0.5, 1.0], "algorithm.options": [2, 4]}, False),
    "options_pendulum_executed": Exp("options_pendulum.toml", {
        "algorithm.fit_executed": [True], "algorithm.options": [2, 4]}, False),
    "options_pendulum_hireps": Exp("options_pendulum_hireps.toml"),
    "tetherball_sensitivity": Exp("tetherball_planar_nocontext.toml", {
        "hyperparameters.kappa": [0.3, 0.5, 0.7, 0.9, INF], "algorithm.prune_threshold": [0.0, 1e-4]},
        False),
}


# experiments run by a script of their own (its summary.json holds its claims' verdicts)
SCRIPTED = {
    "options_imitation": ["options_imitation.py", "--trials", "10", "--iterations", "30"],
    "options_gridworld": ["options_gridworld.py", "--seeds", "30"],  # 30: proportions and small gaps decide
}


def load_config(name, iterations=None):
    e = EXPERIMENTS[name]
    cfg = config.load(ROOT / "configs" / e.config, {"iterations": iterations} if iterations else None)
    return cfg if e.variants else cfg.model_copy(update={"variants": {}})


def run_all(names, seeds, iterations, block=None):
    for name in names:
        if name in SCRIPTED:
            out = RESULTS / name
            if (out / "summary.json").exists():
                print(f"{name}: saved run found in {out}")
            else:
                script, *args = SCRIPTED[name]
                subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args, "--out", str(out)],
                               check=True)
            continue
        e = EXPERIMENTS[name]
        cfg = load_config(name, iterations)
        out = RESULTS / name
        if complete(name):
            print(f"{name}: saved run found in {out}")
            continue
        t0 = time.time()
        groups = sweep.plan(cfg, e.grid, source=e.config)
        base = {"config": e.config, "sweep": e.grid, "variants": e.variants}
        n = seeds or cfg.seeds
        # one block per point's seeds unless told: vmapped seeds are far cheaper than one
        # call each, and a fixed width keeps every seed's numbers independent of the rest
        sweep.execute(groups, n, out, progress=True, base=base, block=block or n)
        plots.plot_runs([out])
        print(f"{name}: {time.time() - t0:.0f} s")


# ---------------------------------------------------------------- checks

class Part(NamedTuple):
    name: str
    est: Est | None  # None: a verdict taken from a script's own summary (chapter 3)
    verdict: str


def part(name, est, low=-INF, high=INF) -> Part:
    """One interval test of a check: `est` claimed to lie in (low, high)."""
    return Part(name, est, verdict(est, low, high))


class Row(NamedTuple):
    exp: str
    claim: str  # the thesis' sentence, with its section / figure
    check: str  # when and what is counted, and the interval each part needs
    parts: list
    info: str = ""  # further numbers shown, not part of the verdict
    note: str = ""  # what changed in the check or the setting (the report's "why")

    @property
    def verdict(self):
        return all_of(p.verdict for p in self.parts) if self.parts else NOT_RUN

    @property
    def ours(self):
        shown = [f"{p.name}: {p.est} ({p.verdict})" if p.est is not None else f"{p.name} ({p.verdict})"
                 for p in self.parts]
        return "; ".join(shown + ([self.info] if self.info else []))


# ---------------------------------------------------------------- metric helpers

_RUNS: dict = {}


def by_label(name):
    if name not in _RUNS:
        _RUNS[name] = {p["label"]: p for p in store.load_run(RESULTS / name)}
    return _RUNS[name]


def planned_iterations(name):
    """The iterations a run is meant to have: its config's, or those its sweep sets."""
    return max(EXPERIMENTS[name].grid.get("iterations", [load_config(name).iterations]))


def n_seeds(name):
    return next(iter(by_label(name).values()))["metrics"]["reward"].shape[0]


def iterations_of(name):
    return next(iter(by_label(name).values()))["metrics"]["reward"].shape[1]


def at(point, metric, k):
    """metric at iteration k (1-based; the last one when the run is shorter), per seed."""
    x = point["metrics"][metric]
    return x[:, min(k, x.shape[1]) - 1]


def auc(point, metric="reward_eval"):
    """Per seed: mean over iterations (area under the learning curve)."""
    return np.mean(point["metrics"][metric], axis=1)


def final(point, metric="reward_eval", last=5):
    """Per seed: mean over the last `last` iterations."""
    return np.mean(point["metrics"][metric][:, -last:], axis=1)


def early(point, metric="reward_eval", first=10):
    """Per seed: mean over the first `first` iterations."""
    return np.mean(point["metrics"][metric][:, :first], axis=1)


def fmt(x):
    return f"{x:.3g}"


# ---------------------------------------------------------------- §2.4, §2.9.1


BIMODAL_RADIUS = 0.3  # a goal is held by a sub-policy whose mean lies this close (r ≥ -0.09)
QUICKLY = (5, 10)  # "the sub-policies quickly separate": checked at these iterations


def goals_held(point, k):
    """Per seed: bimodal goals with an active sub-policy's mean within
    BIMODAL_RADIUS at iteration k, whatever its gating share (as Fig 2.5d counts)."""
    task = registry.make("bimodal")
    goals = np.array([task.goal1, task.goal2])
    mean, active = at(point, "option_mean", k), at(point, "option_active", k)  # (S,O,2), (S,O)
    near = (np.linalg.norm(mean[:, :, None] - goals[None, None], axis=-1) < BIMODAL_RADIUS)
    return (near & active[:, :, None]).any(axis=1).sum(axis=1)


def check_bimodal():
    pts = by_label("bimodal")
    b, u = pts["HiREPS κ=0.8"], pts["HiREPS κ=∞"]
    parts = []
    for k in QUICKLY:
        parts.append(part(f"κ=0.8 − κ=∞, share of seeds with both goals held at it. {k}",
                          share_diff(goals_held(b, k) == 2, goals_held(u, k) == 2), low=0))
    k = QUICKLY[-1]
    parts.append(part(f"κ=0.8, both goals held at it. {k}", share(goals_held(b, k) == 2), low=0.5))
    info = ", ".join(f"{lab}: both held at it. {k} in {share(goals_held(p, k) == 2)}"
                     for lab, p in pts.items() for k in QUICKLY)
    return [Row(
        "bimodal", "§2.4, Fig 2.2: REPS and HiREPS with κ̃=∞ average over both modes; with κ̃=0.8 "
        "\"the sub-policies quickly separate and concentrate on the two individual modes\"",
        f"a goal is held at iteration k when an active sub-policy's mean lies within "
        f"{BIMODAL_RADIUS} of it, whatever its gating share (as Fig 2.5d counts modes); share of "
        f"seeds holding both goals at k = {QUICKLY[0]} and {QUICKLY[1]} ('quickly'). Holds when "
        f"κ=0.8 holds both more often than κ=∞ at both k (Newcombe interval of the difference > 0) "
        f"and in more than half of the seeds at k = {k} (Wilson interval > 50 %)",
        parts, info,
        "check now counts goals held at iterations 5 and 10, not active options at the last "
        "iteration; config now 20 samples/it. (§2.9.2), reuse 3 (§2.8.4), 5 forced samples per "
        "option (§2.8.1), no pruning (the toy of Fig 2.2 does not prune), 100 seeds")]


PUDDLE_FREE = -1.5  # straight path through the puddle ≈ -1.99; detours ≈ -1.09 / -1.14
PUDDLE_AT = (30, 80)  # Fig 2.3a: "samples from both modes ... after 30 iterations"; 80 in total


def puddle_modes(point, k):
    """Per seed: both detours (above and below the puddle) held at iteration k by an
    active sub-policy whose mean path scores above PUDDLE_FREE, whatever its share."""
    task = registry.make("puddle")
    mean, active = at(point, "option_mean", k), at(point, "option_active", k)  # (S,O,5), (S,O)

    @jax.jit
    def score(a):
        return task.reward(jax.random.key(0), (), jnp.zeros(0), task.clip(a), 0)

    r = np.asarray(jax.vmap(score)(jnp.asarray(mean.reshape(-1, mean.shape[-1])))).reshape(active.shape)
    side = np.sign(mean[:, :, 1] + mean[:, :, 2])  # the two detours bend the path up / down
    good = active & (r > PUDDLE_FREE)
    return ((side > 0) & good).any(axis=1) & ((side < 0) & good).any(axis=1)


def check_puddle():
    pts = by_label("puddle")
    r, u, b = pts["REPS"], pts["HiREPS unbounded (κ=∞)"], pts["HiREPS bounded (κ=0.9)"]
    speed = Row(
        "puddle", "§2.9.1, Fig 2.3b: bounded HiREPS > unbounded HiREPS (\"slightly better\") > "
        "REPS in learning speed",
        "per-seed AUC (mean over the 80 iterations of the mean policy's return); holds when the "
        "Welch interval of bounded − unbounded and of unbounded − REPS lie above 0",
        [part("AUC bounded − unbounded", mean_diff(auc(b), auc(u)), low=0),
         part("AUC unbounded − REPS", mean_diff(auc(u), auc(r)), low=0)],
        ", ".join(f"{k}: AUC {mean_diff(auc(p))}" for k, p in pts.items()),
        "AUC differences with Welch intervals instead of a comparison of means; config now "
        "reuse 3 (§2.8.4), no pruning, 100 seeds")
    k0, k1 = PUDDLE_AT
    modes = Row(
        "puddle", "§2.9.1, Fig 2.3a: \"if we limit the entropy, the algorithm is able to reliably "
        "find both modes\"",
        f"both modes held at iteration {k0} (Fig 2.3a) by a sub-policy whose mean path passes the "
        f"puddle on that side and scores > {PUDDLE_FREE}, whatever its gating share; holds when "
        f"bounded holds both in more than half the seeds (Wilson > 50 %) and more often than "
        f"unbounded (Newcombe > 0)",
        [part(f"bounded, both modes at it. {k0}", share(puddle_modes(b, k0)), low=0.5),
         part(f"bounded − unbounded at it. {k0}",
              share_diff(puddle_modes(b, k0), puddle_modes(u, k0)), low=0)],
        ", ".join(f"{lab}: both at it. {k1} in {share(puddle_modes(p, k1))}"
                  for lab, p in (("bounded", b), ("unbounded", u))),
        "check now counts modes held at iteration 30 by sub-policies on a puddle-free path, not "
        "active options' signs at the end; pruning off")
    return [speed, modes]


def tetherball_mode_count(point, task, last=10):
    """Per seed: modes by the count of §2.9.1 at the end (no-context task)."""
    m = point["metrics"]
    low = np.asarray(task.context_low + task.action_low)
    high = np.asarray(task.context_high + task.action_high)
    counts = []
    for s in range(m["option_mean"].shape[0]):
        n = m["option_samples"][s, -last:]
        # option_reward is each iteration's mean over the option's samples: weight by count
        rew = np.where(n > 0, n * m["option_reward"][s, -last:], 0.0).sum(0) / np.maximum(n.sum(0), 1)
        used = (n.sum(0) > 0) & m["option_active"][s, -1]
        means = m["option_mean"][s, -1]
        ctx = np.zeros((means.shape[0], task.context_dim))
        counts.append(int(count_modes(ctx, means, rew, used, low, high)))
    return np.asarray(counts)


SAME_LEVEL = 0.1  # tetherball: |final difference| below a tenth of the -1 "solved" level of Fig 2.5d


def check_tetherball():
    pts = by_label("tetherball_planar")
    r, u, b = pts["REPS"], pts["HiREPS κ=∞"], pts["HiREPS κ=0.9"]
    ctx = Row(
        "tetherball-planar", "§2.9.1, Fig 2.5a: with context, \"HiREPS with the bound on the overlap "
        "outperforms the two other methods\"; HiREPS without the bound is better than REPS",
        "per-seed AUC of the mean policy's return over the 100 iterations; holds when the Welch "
        "intervals of κ=0.9 − κ=∞ and κ=∞ − REPS lie above 0",
        [part("AUC κ=0.9 − κ=∞", mean_diff(auc(b), auc(u)), low=0),
         part("AUC κ=∞ − REPS", mean_diff(auc(u), auc(r)), low=0)],
        ", ".join(f"{k}: final {mean_diff(final(p))}" for k, p in pts.items()),
        "Welch intervals on per-seed AUC; 100 seeds")
    pts = by_label("tetherball_planar_nocontext")
    r, u, b = pts["REPS"], pts["HiREPS κ=∞"], pts["HiREPS κ=0.9"]
    noctx = Row(
        "tetherball-planar", "§2.9.1, Fig 2.5b: without context REPS \"finally learns a solution that "
        "is equally good\", HiREPS \"outperforms REPS in learning speed\"",
        f"per-seed AUC (learning speed) and final return (mean of the last 5 iterations); holds "
        f"when the Welch intervals of AUC κ=0.9 − REPS and κ=∞ − REPS lie above 0 and that of the "
        f"final κ=0.9 − REPS inside ±{SAME_LEVEL}",
        [part("AUC κ=0.9 − REPS", mean_diff(auc(b), auc(r)), low=0),
         part("AUC κ=∞ − REPS", mean_diff(auc(u), auc(r)), low=0),
         part("final κ=0.9 − REPS", mean_diff(final(b), final(r)), -SAME_LEVEL, SAME_LEVEL)],
        note="Welch intervals; 'same level' is a ±0.1 interval test; 100 seeds")
    task = registry.make("tetherball-planar", contextual=False)
    modes = {k: tetherball_mode_count(p, task) for k, p in (("b", b), ("u", u))}
    used = {k: final(p, "active_options", 1) for k, p in (("b", b), ("u", u))}
    count = Row(
        "tetherball-planar", "§2.9.1, Fig 2.5c/d: \"despite that HiREPS with bounding the overlap "
        "uses less sub-policies, it can find more modes\"",
        "at the last iteration: sub-policies left after pruning p(o) < 1e-4, and modes = cells of "
        "a 5-per-dimension grid of the action box holding an active sub-policy whose samples of "
        "the last 10 iterations average > -1 (Fig 2.5d); holds when the Welch intervals of "
        "sub-policies κ=∞ − κ=0.9 and modes κ=0.9 − κ=∞ lie above 0",
        [part("sub-policies κ=∞ − κ=0.9", mean_diff(used["u"], used["b"]), low=0),
         part("modes κ=0.9 − κ=∞", mean_diff(modes["b"], modes["u"]), low=0)],
        f"κ=0.9: {mean_diff(used['b'])} sub-policies, {mean_diff(modes['b'])} modes; κ=∞: "
        f"{mean_diff(used['u'])} sub-policies, {mean_diff(modes['u'])} modes",
        "Welch intervals on per-seed counts; 100 seeds")
    return [ctx, noctx, count]


# ---------------------------------------------------------------- §2.9.2


def best_by_label_prefix(pts, prefix):
    cands = {k: p for k, p in pts.items() if k.startswith(prefix + " ")}
    k = max(cands, key=lambda k: auc(cands[k]).mean())
    return k, cands[k]


SIGMA_MU_SAME = 0.1  # reaching: "negligible" = final returns within ±0.1 of each other
RECOVERED = -0.5  # reaching: final return of a trial that reaches the unblocked via points
ABOUT_HALF = (0.25, 0.75)


def check_reaching():
    out = []
    pts = by_label("reaching_baselines")
    best = {m: best_by_label_prefix(pts, m) for m in ("HiREPS", "PI^BB", "CMA-ES", "NES")}
    h = auc(best["HiREPS"][1])
    out.append(Row(
        "reaching", "§2.9.2, Fig 2.9a: \"HiREPS converges faster than the alternative algorithms\" "
        "(PI^BB, CMA-ES, NES; 10 samples/iteration, each at its best initial variance)",
        "per-seed AUC of the mean policy's return, each method at the initial std (0.1/0.3/1.0) of "
        "its highest mean AUC; holds when the Welch interval of HiREPS − each lies above 0",
        [part(f"AUC HiREPS − {lab}", mean_diff(h, auc(p)), low=0)
         for m, (lab, p) in best.items() if m != "HiREPS"],
        ", ".join(f"{lab}: final {mean_diff(final(p))}" for lab, p in best.values()),
        "Welch intervals on per-seed AUC; pruning off; 100 seeds"))
    pts = by_label("reaching_kappa")
    k09 = auc(pts["kappa=0.9"])
    out.append(Row(
        "reaching", "§2.9.2, Fig 2.11a: \"values for κ̃ ≥ 1 yield slower convergence\"; 0.9 \"seems "
        "to yield the best learning speeds\" while \"even lower values ... do not noticeably "
        "decrease the learning speed\"",
        "per-seed AUC; holds when the Welch intervals of κ=0.9 − κ=1 and κ=0.9 − κ=∞ lie above 0 "
        "(lower κ is not required to be slower: the thesis says it is not noticeably)",
        [part(f"AUC κ=0.9 − κ={k}", mean_diff(k09, auc(pts[f"kappa={k}"])), low=0)
         for k in ("1.0", "inf")],
        ", ".join(f"{k}: AUC {mean_diff(auc(p))}" for k, p in pts.items()),
        "κ=0.9 no longer has to beat κ = 0.7 and 0.8 (the thesis says they are as fast); Welch "
        "intervals; 100 seeds"))
    pts = by_label("reaching_sigma_mu")
    labels = list(pts)
    out.append(Row(
        "reaching", "§2.9.2, Fig 2.10a: \"the overall effect of changing [Σ_μ] is negligible\"",
        f"per-seed final return (last 5 iterations); holds when the Welch interval of the "
        f"difference of every pair of Σ_μ settings lies inside ±{SIGMA_MU_SAME}",
        [part(f"final {a} − {c}", mean_diff(final(pts[a]), final(pts[c])), -SIGMA_MU_SAME,
              SIGMA_MU_SAME) for i, a in enumerate(labels) for c in labels[i + 1:]],
        ", ".join(f"{k}: AUC {mean_diff(auc(p))}" for k, p in pts.items()),
        "pairwise ±0.1 interval tests instead of the spread of means; 100 seeds"))
    pts = by_label("reaching_assignment")
    s, hd = pts["assignment=soft"], pts["assignment=hard"]
    out.append(Row(
        "reaching", "§2.9.2, Fig 2.10b: soft assignments \"did indeed improve asymptotic learning "
        "performance but [were] slower in the early stages\"",
        "per-seed final return (last 5 iterations) and early return (mean of iterations 1-10); "
        "holds when the Welch intervals of final soft − hard and early hard − soft lie above 0",
        [part("final soft − hard", mean_diff(final(s), final(hd)), low=0),
         part("early hard − soft", mean_diff(early(hd), early(s)), low=0)],
        note="the early part is now tested too; Welch intervals; 100 seeds"))
    pts = by_label("reaching_blocking")
    rec = {k: final(p) > RECOVERED for k, p in pts.items()}
    out.append(Row(
        "reaching", "§2.9.2, Fig 2.11b: after blocking at iteration 30 \"with only one option, the "
        "agent cannot recover in about half the trials. Using more options increases the "
        "likelihood\" of recovering",
        f"a trial recovers when its final return (last 5 iterations) exceeds {RECOVERED}; holds "
        f"when the Wilson interval of the 1-option failure share lies inside "
        f"{ABOUT_HALF[0]:.0%}-{ABOUT_HALF[1]:.0%} ('about half') and the Newcombe intervals of "
        f"recovery 5 − 1 and 20 − 1 options lie above 0",
        [part("1 option fails", share(~rec["1 option"]), *ABOUT_HALF),
         part("recovery 5 − 1 options", share_diff(rec["5 options"], rec["1 option"]), low=0),
         part("recovery 20 − 1 options", share_diff(rec["20 options"], rec["1 option"]), low=0)],
        note="Wilson/Newcombe intervals; 100 seeds; pruning off"))
    return out


# ---------------------------------------------------------------- §2.9.1 arm, §2.9.3-2.9.5

ALL = 0.8  # "in all trials": a success rate above 80 % (Wilson interval above it)


def winding_directions(task, means, active):
    """Per seed: the set of winding directions (+1 right, -1 left) of the active
    options' mean strikes, by simulating each mean (`TetherballArm.outcome`)."""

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
    k = 100
    m = h["metrics"]
    dirs = winding_directions(registry.make("tetherball-arm"), at(h, "option_mean", k),
                              at(h, "option_active", k))
    both = np.array([d == {-1, 1} for d in dirs])
    tol = 0.1 * abs(final(h).mean())
    return [Row(
        "tetherball-arm", "§2.9.1, Fig 2.6: \"after 100 iterations the robot has learned to wind the "
        "ball around the pole in 5/5 trials\"; sub-policies for the left and the right mode in all "
        "trials; HiREPS faster than REPS, same asymptotic reward",
        f"at iteration {k}: wound = the mean policy's return > 0, both modes = the active options' "
        f"mean strikes wind both ways; 'all trials' = Wilson interval above {ALL:.0%}; faster = "
        f"Welch interval of AUC HiREPS − REPS above 0; same asymptote = Welch interval of the "
        f"final (last 5 iterations) difference inside ±10 % of HiREPS' final return",
        [part(f"HiREPS wound at it. {k}", share(at(h, "reward_eval", k) > 0), low=ALL),
         part(f"both directions at it. {k}", share(both), low=ALL),
         part("AUC HiREPS − REPS", mean_diff(auc(h), auc(r)), low=0),
         part("final HiREPS − REPS", mean_diff(final(h), final(r)), -tol, tol)],
        f"{m['reward'].shape[1]} iterations; REPS wound at it. {k} in "
        f"{share(at(r, 'reward_eval', k) > 0)}",
        "config back to 100 iterations (thesis), 30 seeds; the same-asymptote part is now tested")]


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
    return [Row(
        "viapoint-seq", "§2.9.3, Fig 2.12: time-indexed HiREPS learns faster and reaches "
        "\"higher quality final policies\" than episodic HiREPS; \"several but not all possible "
        "solutions\" found",
        "per-seed AUC and final return (last 5 iterations) of the mean policy; solutions = distinct "
        "(via point at 0.5 s, via point at 1.0 s) pairs the active options' goals aim at, at the "
        "end; holds when the Welch intervals of AUC and final time-indexed − episodic lie above 0 "
        "and the t interval of the mean solution count inside (1, 6)",
        [part("AUC time-indexed − episodic", mean_diff(auc(seq), auc(epi)), low=0),
         part("final time-indexed − episodic", mean_diff(final(seq), final(epi)), low=0),
         part("solutions of 6", mean_diff(counts), 1, 6)],
        note="Welch/t intervals; pruning off; 30 seeds")]


HOCKEY_LEVEL = (1.8, 2.8)  # "reached an average reward of 2.3": within ±0.5


def check_hockey():
    pts = by_label("hockey")
    seq, epi = pts["time-indexed HiREPS"], pts["episodic HiREPS"]
    episodes = seq["metrics"]["reward"].shape[1] * 30
    return [Row(
        "hockey", "§2.9.3, Fig 2.14: \"our method reached an average reward of 2.3 after learning for "
        "1500 episodes ... a clear improvement in comparison to the episodic setup, which reached "
        "1.4\"",
        f"final return (last 5 iterations) of the mean policy (zone reward − Σ per-strike miss "
        f"distance); holds when the Welch interval of time-indexed − episodic lies above 0 and the "
        f"t interval of the time-indexed level inside {HOCKEY_LEVEL}",
        [part("final time-indexed − episodic", mean_diff(final(seq), final(epi)), low=0),
         part("time-indexed level", mean_diff(final(seq)), *HOCKEY_LEVEL)],
        f"after {episodes} episodes; episodic level {mean_diff(final(epi))}; zone reward of the "
        f"time-indexed samples {mean_diff(final(seq, 'final_reward'))}",
        "config back to 1500 episodes (50 iterations × 30, thesis), 30 seeds, pruning off; "
        "interval tests")]


UPRIGHT = 400.0  # reward_eval_end above this: upright within ~0.2 rad and nearly still
NO_BETTER = 50.0  # pendulum: "does not improve": 10 options at most 50 (a tenth of the 500 scale) above 5


def upright(point):
    return final(point, "reward_eval_end") > UPRIGHT


def check_pendulum():
    out = []
    pts = by_label("pendulum_options")
    one, five, ten = (pts[f"{n} sub-polic{'y' if n == 1 else 'ies'}"] for n in (1, 5, 10))
    out.append(Row(
        "pendulum-inf", "§2.9.4, Fig 2.16a: \"one linear sub-policy is insufficient to learn this "
        "task. With five sub-policies the robot is able to learn the task, with ten sub-policies "
        "the asymptotic performance does not improve anymore\"",
        f"upright = mean reward > {UPRIGHT:.0f} over the last fifth of the evaluation rollouts, "
        f"averaged over the last 5 iterations; holds when the Wilson interval of the upright share "
        f"lies below 50 % for 1 and above 50 % for 5 sub-policies, and the Welch interval of the "
        f"final return 10 − 5 below {NO_BETTER:.0f}",
        [part("1 sub-policy upright", share(upright(one)), high=0.5),
         part("5 sub-policies upright", share(upright(five)), low=0.5),
         part("final 10 − 5", mean_diff(final(ten), final(five)), high=NO_BETTER)],
        ", ".join(f"{k}: AUC {mean_diff(auc(p))}" for k, p in pts.items()),
        "Wilson/Welch intervals; pruning off; 30 seeds"))
    pts = by_label("pendulum_hold")
    a = {d: auc(pts[f"d={d}"]) for d in (1, 3, 5, 10)}
    out.append(Row(
        "pendulum-inf", "§2.9.4, Fig 2.16b: \"activating a sub-policy for multiple time steps "
        "increases the speed of learning. If a sub-policy stays active for more than five time "
        "steps, the performance decreases\"",
        "per-seed AUC for d = 1, 3, 5, 10 control steps per decision; holds when the Welch "
        "intervals of d=3 − d=1, d=5 − d=3 and d=5 − d=10 lie above 0",
        [part("AUC d=3 − d=1", mean_diff(a[3], a[1]), low=0),
         part("AUC d=5 − d=3", mean_diff(a[5], a[3]), low=0),
         part("AUC d=5 − d=10", mean_diff(a[5], a[10]), low=0)],
        ", ".join(f"d={d}: upright {share(upright(pts[f'd={d}']))}" for d in a),
        "Welch intervals; pruning off; 30 seeds"))
    pts = by_label("pendulum_kmeans")
    learned = pts["learned gating, 5 options"]
    kmeans = {k: p for k, p in pts.items() if k.startswith("K-means")}
    out.append(Row(
        "pendulum-inf", "§2.9.4, Fig 2.17: \"even with 100 options the constant gating did not allow "
        "to learn this task successfully\" and is \"outperformed by the learned approach which uses "
        "only five options\"",
        "per-seed AUC; upright as above; holds when the Welch interval of AUC learned − each "
        "K-means gating lies above 0 and the Wilson interval of the upright share with 100 K-means "
        "options below 50 %",
        [*(part(f"AUC learned − {k}", mean_diff(auc(learned), auc(p)), low=0)
           for k, p in kmeans.items()),
         part("K-means 100 upright", share(upright(pts["K-means gating, 100 options"])), high=0.5)],
        ", ".join(f"{k}: upright {share(upright(p))}" for k, p in pts.items()),
        "Welch/Wilson intervals; pruning off; 30 seeds (was 5)"))
    pts = by_label("pendulum_flat")
    h, f = pts["HiREPS, 5 linear sub-policies"], pts["flat policy on squared features"]
    out.append(Row(
        "pendulum-inf", "§2.9.4, Fig 2.18: \"while the non-linear flat policy initially learned faster "
        "than the HiREPS, the average asymptotic performance of the HiREPS was higher\"",
        "per-seed early return (mean of iterations 1-10) and final return (last 5 iterations); "
        "holds when the Welch intervals of early flat − HiREPS and final HiREPS − flat lie above 0",
        [part("early flat − HiREPS", mean_diff(early(f), early(h)), low=0),
         part("final HiREPS − flat", mean_diff(final(h), final(f)), low=0)],
        note="Welch intervals; pruning off; 30 seeds"))
    return out


BALANCED = -0.045  # per-decision reward: ball within ~3 cm of a goal, nearly still


def check_ball_beam():
    p = by_label("ball_beam")["ball_beam"]
    k = 10  # 30 rollouts at 3 per iteration
    return [Row(
        "ball-beam", "§2.9.5, Fig 2.19: \"the robot was able to learn this task within 30 episodes "
        "in all three trials\"",
        f"after 30 rollouts (iteration {k}) a trial balances when the mean policy's reward per "
        f"decision over the evaluation's last fifth exceeds {BALANCED}; holds when the Wilson "
        f"interval of the balancing share lies above {ALL:.0%} ('all trials')",
        [part(f"balanced at it. {k}", share(at(p, "reward_eval_end", k) > BALANCED), low=ALL)],
        f"median at it. {k} {fmt(float(np.median(at(p, 'reward_eval_end', k))))}; final "
        f"{mean_diff(final(p, 'reward_eval_end'))}",
        "Wilson interval; pruning off; 30 seeds")]


# ---------------------------------------------------------------- diagnoses


def binding_by_iteration(point, ks=(1, 2, 3, 5, 10, 30)):
    """Share of seeds whose entropy bound binds (ξ > 0, no fallback) at iterations ks."""
    m = point["metrics"]
    on = (m["xi"] > 1e-8) & ~m["entropy_fallback"].astype(bool)
    return ", ".join(f"it. {k} {share(on[:, min(k, on.shape[1]) - 1])}" for k in ks)


def diagnose_puddle():
    pts = by_label("puddle")
    b = pts["HiREPS bounded (κ=0.9)"]
    lines = [f"- The entropy bound of κ = 0.9 binds (ξ > 0) in: {binding_by_iteration(b)} of "
             "the seeds: once the two sub-policies' responsibilities have separated as far as "
             "κ asks, the bound no longer acts, and both sub-policies are free to drift to the "
             "detour that the first samples favour."]
    if complete("puddle_sensitivity"):
        sweep = by_label("puddle_sensitivity")
        lines.append("- κ sweep (pruning off; `puddle_sensitivity`), both modes held at iteration "
                     f"{PUDDLE_AT[0]}: " + "; ".join(
                         f"{lab}: {share(puddle_modes(p, PUDDLE_AT[0]))}" for lab, p in sweep.items()
                         if "prune_threshold=0.0" in lab))
    return lines


def cell_spread(point):
    """Per seed: max distance between the active sub-policies' means at the end."""
    mean, active = point["metrics"]["option_mean"][:, -1], point["metrics"]["option_active"][:, -1]
    d = np.linalg.norm(mean[:, :, None] - mean[:, None], axis=-1)
    both = active[:, :, None] & active[:, None]
    return np.max(np.where(both, d, 0.0), axis=(1, 2))


def reward_landscape_cells(task, per_dim=81):
    """Cells of the Fig 2.5d grid (5 per action dimension) in which some action of a
    per_dim² grid over the action box scores > -1: how many modes the task offers."""
    import jax

    low, high = np.asarray(task.action_low), np.asarray(task.action_high)
    axes = [np.linspace(lo, hi, per_dim) for lo, hi in zip(low, high)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(low))
    ctx = jnp.zeros((task.context_dim,))
    r = np.asarray(jax.jit(jax.vmap(lambda a: task.reward(None, None, ctx, a, 0)))(jnp.asarray(grid)))
    cell = np.clip(np.floor((grid - low) / (high - low) * 5), 0, 4).astype(int)
    return sorted({tuple(int(i) for i in c) for c in cell[r > -1.0]})


def diagnose_tetherball():
    pts = by_label("tetherball_planar_nocontext")
    task = registry.make("tetherball-planar", contextual=False)
    cells = reward_landscape_cells(task)
    lines = [f"- The task offers {len(cells)} cells of the Fig 2.5d grid with some strike "
             f"scoring > -1 (brute force over an 81 × 81 grid of the action box): {cells}."]
    for lab in ("HiREPS κ=∞", "HiREPS κ=0.9"):
        p = pts[lab]
        spread = cell_spread(p)
        binding = f"; entropy bound binding: {binding_by_iteration(p)}" if "∞" not in lab else ""
        lines.append(f"- {lab}: {mean_diff(p['metrics']['active_options'][:, -1])} sub-policies "
                     f"left; the largest distance between two of them at the end is below 0.1 in "
                     f"{share(spread < 0.1)} of the seeds{binding}.")
    if complete("tetherball_sensitivity"):
        lines.append("- κ and pruning sweep (`tetherball_sensitivity`), modes (Fig 2.5d): " + "; ".join(
            f"{lab}: {mean_diff(tetherball_mode_count(p, task))}"
            for lab, p in by_label("tetherball_sensitivity").items()))
    return lines


def per_seed_quantiles(x, qs=(10, 50, 90)):
    return ", ".join(f"{q}th {fmt(v)}" for q, v in zip(qs, np.percentile(x, qs)))


def diagnose_pendulum():
    lines = []
    for lab, p in by_label("pendulum_options").items():
        end = final(p, "reward_eval_end")
        lines.append(f"- {lab}: per-seed reward over the evaluation's last fifth (last 5 "
                     f"iterations): {per_seed_quantiles(end)}; upright (> {UPRIGHT:.0f}) in "
                     f"{share(end > UPRIGHT)}: the outcome splits by seed into swung up and "
                     "not, for one linear sub-policy too.")
    return lines


def diagnose_ball_beam():
    p = by_label("ball_beam")["ball_beam"]
    x = p["metrics"]["reward_eval_end"]
    ks = [k for k in (5, 10, 20, x.shape[1]) if k <= x.shape[1]]
    return ["- Share of seeds balancing (reward per decision over the evaluation's last fifth > "
            f"{BALANCED}) at iteration " + ", ".join(f"{k}: {share(at(p, 'reward_eval_end', k) > BALANCED)}"
                                                     for k in ks)
            + f"; per-seed reward at iteration 10: {per_seed_quantiles(at(p, 'reward_eval_end', 10))}."]


def diagnose_options_pendulum():
    lines = []
    for lab, p in by_label("options_pendulum").items():
        m = p["metrics"]
        lines.append(
            f"- {lab}: end reward per seed {per_seed_quantiles(final(p, 'reward_eval_end'))}; at the "
            f"last iteration {mean_diff(m['clipped'][:, -1])} of the sampled torques lie beyond "
            f"the motor's ±30 N m, terminations fire on {mean_diff(m['termination_rate'][:, -1])} "
            f"of the steps, the most used option takes {mean_diff(m['option_share'][:, -1].max(-1))} "
            "of them.")
    lines.append(
        "- Most seeds end with an end reward near -505: the pendulum is pushed to one side and "
        "never swung over, while most sampled torques lie beyond the motor limit (the learner "
        "fits the sampled, not the executed torque, as in every setting). Two runs test what "
        "that suggests (tables below):")
    for name, what in (("options_pendulum_executed", "EM fitting the executed (clipped) torques"),
                       ("options_pendulum_hireps", "the chapter-2 infinite-horizon HiREPS, same "
                        "task, budget, dual and features")):
        if not complete(name):
            lines.append(f"  - {what}: not run (`scripts/reproduce.py --only {name}`)")
            continue
        found = "; ".join(f"{lab}: upright {share(upright(q))}, clipped at the end "
                          f"{mean_diff(q['metrics']['clipped'][:, -1])}" for lab, q in by_label(name).items())
        lines.append(f"  - {what} ({n_seeds(name)} seeds): {found}.")
    lines.append(
        "- Fitting the executed torques keeps the sub-policies inside the limit but no seed "
        "swings up, so the saturation does not explain the row; the per-decision gating of "
        "chapter 2 clips as many torques and still swings up some seeds on the same task and "
        "budget, so the task and the REPS weights are not what fails: what the EM-learned "
        "options lose (their persistence "
        "through the terminations, no entropy bound on the option posteriors) is where the "
        "mechanism lies, not yet isolated.")
    return lines


def diagnose_options_imitation():
    two = json.loads(_read(RESULTS / "options_imitation" / "variants" / "options2" / "summary.json") or "{}")
    lines = ["- The demonstrator's outer bands command ±300 N m most of the time (bang-bang in the "
             "sign of θ̇); a sub-policy linear in the state cannot produce that, so EM gives each "
             "pumping direction its own option next to the stabiliser: all 3 options are used "
             "(`results/options_imitation/README.md`, per-trial option roles in `summary.json`)."]
    swing = next((c for c in two.get("claims", []) if "swings up" in c["claim"]), None)
    if swing:
        lines.append(f"- With 2 options (`variants/options2`), the swing-up: {swing['number']} "
                     f"({swing['verdict']}): the third option is needed by the task, not only by the "
                     "likelihood. The thesis gives neither the band edges nor the gains of its "
                     "demonstrator, so a demonstrator with a linear pumping law may give its 2 options.")
    return lines


def _eta_trace(m) -> str:
    """REPS' temperature η and KL at iterations 1, 5, 10, 20 (mean over seeds), if it has one."""
    if "eta" not in m:
        return ""
    ks = [k for k in (1, 5, 10, 20) if k <= m["eta"].shape[1]]
    eta = ", ".join(fmt(m["eta"][:, k - 1].mean()) for k in ks)
    kl = ", ".join(fmt(m["kl"][:, k - 1].mean()) for k in ks)
    return f"; η at iterations {', '.join(map(str, ks))}: {eta} (KL {kl})"


def diagnose_arl_fivelink():
    """When the learning stops, and the reward model of the PI variants that fail."""
    lines = []
    for name in ("arl_fivelink", "arl_fivelink_pi"):
        for lab, p in by_label(name).items():
            r = p["metrics"]["reward_eval"]
            reach = np.argmax(r >= r[:, -1:] - 0.05 * np.abs(r[:, -1:]), axis=1) + 1
            lines.append(f"- {name} / {lab}: the mean policy's true reward at iterations 1, 10, 20 and the "
                         f"last: {fmt(r[:, 0].mean())}, {fmt(r[:, min(9, r.shape[1] - 1)].mean())}, "
                         f"{fmt(r[:, min(19, r.shape[1] - 1)].mean())}, {fmt(r[:, -1].mean())}; within 5 % "
                         f"of its last value from iteration {per_seed_quantiles(reach)} (per-seed "
                         "quantiles)" + _eta_trace(p["metrics"]) + ".")
    pts = by_label("arl_fivelink_pi")
    min_ratings = load_config("arl_fivelink_pi").arl.min_ratings
    for lab in ("λ=1.1", "λ=1.1, not sparse", "unconstrained"):
        m = pts[lab]["metrics"]
        lines.append(f"- arl_fivelink_pi / {lab}: ratings per seed {per_seed_quantiles(queries(pts[lab]))}, "
                     f"exactly arl.min_ratings = {min_ratings} (the first hyperparameter fit) in "
                     f"{share(queries(pts[lab]) == min_ratings)}; the GP's length scale at the end "
                     f"{per_seed_quantiles(m['gp_length'][:, -1])} (≤ 0.05: {share(m['gp_length'][:, -1] <= 0.05)}); "
                     f"RMS error of its mean on the samples {per_seed_quantiles(m['model_error'][:, -1])}.")
    lines.append("- The KL bound binds at ε = 1 from the second iteration on while η falls "
                 "about a hundredfold by iteration 20: the sample rewards the learned model tells "
                 "apart become ever closer (the search distribution shrinks around one solution), "
                 "so the learning ends where the first few updates put it.")
    lines.append("- Without sparse sampling the loop may rate the outcome it has just rated again (its "
                 "acquisition stays the largest): a fit to a few ratings of one outcome has no length "
                 "scale to find, it collapses, σ/√β falls below λ everywhere and no further rating "
                 "is asked; the policy then follows a flat reward model.")
    summary = json.loads(_read(RESULTS / "arl_rated_outcomes.json") or "{}")
    for lab, v in summary.get("variants", {}).items():  # scripts/arl_rated_outcomes.py
        lines.append(f"  - `scripts/arl_rated_outcomes.py` ({summary['seeds']} seeds × "
                     f"{summary['iterations']} iterations, {summary['config']}) / {lab}: ratings per "
                     f"seed {v['ratings']}, distinct rated outcomes {v['distinct']}.")
    return lines


DIAGNOSES = {"puddle": diagnose_puddle, "tetherball-planar": diagnose_tetherball,
             "options-imitation": diagnose_options_imitation,
             "options-pendulum": diagnose_options_pendulum, "pendulum-inf": diagnose_pendulum,
             "ball-beam": diagnose_ball_beam, "arl-fivelink": diagnose_arl_fivelink}


def check_options_pendulum():
    pts = by_label("options_pendulum")
    n = {k: pts[f"{k} option{'s' if k > 1 else ''}"] for k in (1, 2, 3, 4, 5)}
    few = np.concatenate([final(n[2], "reward_eval_end"), final(n[3], "reward_eval_end")])
    many = np.concatenate([final(n[4], "reward_eval_end"), final(n[5], "reward_eval_end")])
    return [Row(
        "options-pendulum", "§3.5.2, Fig 3.7a: \"while a single linear policy was insufficient to "
        "solve this task, it could be solved using two options. Adding more options further "
        "improved the resulting hierarchical policy\"",
        f"upright = mean reward > {UPRIGHT:.0f} over the last fifth of the greedy evaluation "
        "rollouts, averaged over the last 5 iterations; holds when the Wilson interval of the "
        "upright share lies below 50 % for 1 option and above 50 % for 2 options, and the Welch "
        "interval of that reward, 4-5 options − 2-3 options (seeds pooled), above 0",
        [part("1 option upright", share(upright(n[1])), high=0.5),
         part("2 options upright", share(upright(n[2])), low=0.5),
         part("end reward 4-5 − 2-3 options", mean_diff(many, few), low=0)],
        ", ".join(f"{k}: upright {share(upright(p))}" for k, p in n.items()),
        "new: options learned by REPS-weighted EM (setting = \"options\")")]


# ---------------------------------------------------------------- chapter 4

SIMILAR = 50.0  # arl: "similar reward" = final true rewards within ±50 (5 % of the 1000 scale)
SETTLED = 20  # arl: "stops querying after convergence" = no rating asked in the last 20 iterations


def queries(point):
    """Per seed: ratings asked by the end of the run."""
    return point["metrics"]["queries"][:, -1]


def check_arl_fivelink():
    pts = by_label("arl_fivelink")
    afs = {k: pts[k] for k in ("PI", "EI", "GP-UCB", "GP-Hedge")}
    rew = {k: final(p) for k, p in afs.items()}
    asked = {k: queries(p) for k, p in afs.items()}
    best, worst = max(rew, key=lambda k: rew[k].mean()), min(rew, key=lambda k: rew[k].mean())
    most_other = max((k for k in asked if k != "GP-UCB"), key=lambda k: asked[k].mean())
    fewest_other = min((k for k in asked if k != "PI"), key=lambda k: asked[k].mean())
    table = ", ".join(f"{k}: reward {mean_diff(rew[k])}, ratings {mean_diff(asked[k])}" for k in afs)
    epd, pi, ei, bo = pts["EPD"], pts["PI"], pts["EI"], pts["BO-direct"]
    late = epd["metrics"]["queries_iteration"][:, -SETTLED:].sum(axis=1)
    return [
        Row("arl-fivelink", "§4.6.1, Fig 4.4: \"all acquisition functions reach similar reward but "
            "differ in queries: GP-UCB asks most, PI fewest\"",
            f"per seed, the mean policy's true reward over the last 5 of 100 iterations and the "
            f"ratings asked by iteration 100 (λ = 1.1, sparse sampling); similar = Welch interval of "
            f"the best − worst AF's final reward inside ±{SIMILAR:.0f}; most / fewest = Welch "
            f"interval of GP-UCB − the next AF's ratings above 0, of the next − PI's above 0",
            [part(f"final reward {best} − {worst}", mean_diff(rew[best], rew[worst]), -SIMILAR, SIMILAR),
             part(f"ratings GP-UCB − {most_other}", mean_diff(asked["GP-UCB"], asked[most_other]), low=0),
             part(f"ratings {fewest_other} − PI", mean_diff(asked[fewest_other], asked["PI"]), low=0)],
            table, "new: chapter 4, setting = \"arl\""),
        Row("arl-fivelink", "§4.6.1: \"BO directly on ω fails within 50 queries\" (BO on the 100 "
            "DMP parameters, one rating an iteration)",
            "per seed, final true reward (last 5 iterations) of BO-direct after 50 ratings against "
            "ARL with EI (the same acquisition; ratings asked by iteration 100 in the info); holds "
            "when the Welch interval of ARL (EI) − BO-direct lies above 0",
            [part("final reward ARL (EI) − BO-direct", mean_diff(final(ei), final(bo)), low=0)],
            f"BO-direct {mean_diff(final(bo))} after {mean_diff(queries(bo))} ratings; ARL (EI) "
            f"{mean_diff(final(ei))} after {mean_diff(queries(ei))}", "new"),
        Row("arl-fivelink", "§4.6.2, Fig 4.10: \"EPD (κ = 0.02) matches PI (λ = 1.1) in reward with "
            "fewer queries and stops querying after convergence\"",
            f"per seed as above; matches = Welch interval of EPD − PI final reward above "
            f"−{SIMILAR:.0f}; fewer = Welch interval of PI − EPD ratings above 0; stops = Wilson "
            f"interval of the share of seeds asking no rating in the last {SETTLED} iterations "
            "above 50 %",
            [part("final reward EPD − PI", mean_diff(final(epd), final(pi)), low=-SIMILAR),
             part("ratings PI − EPD", mean_diff(queries(pi), queries(epd)), low=0),
             part(f"EPD silent in the last {SETTLED} iterations", share(late == 0), low=0.5)],
            f"EPD {mean_diff(final(epd))} after {mean_diff(queries(epd))} ratings "
            f"({mean_diff(late)} of them in the last {SETTLED} iterations); PI {mean_diff(final(pi))} "
            f"after {mean_diff(queries(pi))}", "new"),
    ]


def check_arl_fivelink_epd():
    pts = by_label("arl_fivelink_epd")
    modes = {k: pts[k] for k in ("sigma points", "UCB", "LCB", "10 draws") if k in pts}
    asked = {k: queries(p) for k, p in modes.items()}
    claimed = max(("sigma points", "LCB"), key=lambda k: asked[k].mean())
    other = min(("UCB", "10 draws"), key=lambda k: asked[k].mean())
    failed = [f"{g['dir']} [{', '.join(q['label'] for q in g['points'])}] failed: {g.get('error', '?')}"
              for g in store.load_run_record(RESULTS / "arl_fivelink_epd")["groups"]
              if g["status"] == "failed"]
    table = ", ".join(f"{k}: reward {mean_diff(final(p))}, ratings {mean_diff(asked[k])}"
                      for k, p in modes.items())
    return [Row(
        "arl-fivelink", "§4.6.2, Fig 4.12: \"EPD sigma points and LCB need the fewest queries\" (the "
        "expectation over the unknown rating: sigma points without the mean, μ + σ, μ − σ, 10 draws)",
        "per seed as above, κ = 0.02; holds when the Welch interval of the ratings of the fewer-asking "
        "of UCB and 10 draws minus those of the more-asking of sigma points and LCB lies above 0",
        [part(f"ratings {other} − {claimed}", mean_diff(asked[other], asked[claimed]), low=0)],
        "; ".join([table, *failed]), "new")]


def check_arl_fivelink_pi():
    pts = by_label("arl_fivelink_pi")
    lam = {x: pts[f"λ={x}"] for x in ("1.1", "1.3", "1.5", "2.0")}
    dense, free = pts["λ=1.1, not sparse"], pts["unconstrained"]
    cap = load_config("arl_fivelink_pi").arl.capacity
    table = ", ".join(f"λ={k}: reward {mean_diff(final(p))}, ratings {mean_diff(queries(p))}"
                      for k, p in {**lam, "1.1 not sparse": dense, "0, not sparse": free}.items())
    return [
        Row("arl-fivelink", "§4.6.1, Fig 4.5: \"λ is stable up to 1.3 and degrades at 2; λ = 1.5 "
            "halves the queries of 1.3\" (PI)",
            f"per seed as above; stable = Welch interval of λ=1.3 − λ=1.1 final reward above "
            f"−{SIMILAR:.0f}; degrades = of λ=1.1 − λ=2.0 above 0; halves = ratings of λ=1.5 over "
            "λ=1.3 (ratio of means, Welch interval of 2·(1.5) − (1.3) ratings inside ±20 % of λ=1.3's)",
            [part("final reward λ=1.3 − λ=1.1", mean_diff(final(lam["1.3"]), final(lam["1.1"])), low=-SIMILAR),
             part("final reward λ=1.1 − λ=2.0", mean_diff(final(lam["1.1"]), final(lam["2.0"])), low=0),
             part("ratings 2·(λ=1.5) − (λ=1.3)", mean_diff(2 * queries(lam["1.5"]), queries(lam["1.3"])),
                  -0.2 * queries(lam["1.3"]).mean(), 0.2 * queries(lam["1.3"]).mean())],
            table, "new"),
        Row("arl-fivelink", "§4.6.1, Fig 4.6: \"sparse sampling keeps the reward with fewer queries\" (PI)",
            f"per seed as above; keeps = Welch interval of sparse − not sparse final reward above "
            f"−{SIMILAR:.0f}; fewer = of not sparse − sparse ratings above 0",
            [part("final reward sparse − not sparse", mean_diff(final(lam["1.1"]), final(dense)), low=-SIMILAR),
             part("ratings not sparse − sparse", mean_diff(queries(dense), queries(lam["1.1"])), low=0)],
            "", "new"),
        check_fig_4_11(free, lam["1.1"], cap),
    ]


def check_fig_4_11(free, lam11, cap):
    """Fig 4.11 in the thesis' setting (`configs/arl_fivelink_constraints.toml`); PI at λ = 0
    against λ = 1.1 (`arl_fivelink_pi`) as a diagnosis in the info."""
    pts = by_label("arl_fivelink_constraints")
    pi, pi_free = queries(pts["PI, constrained"]), queries(pts["PI, unconstrained"])
    epd, epd_free = queries(pts["EPD, constrained"]), queries(pts["EPD, unconstrained"])
    table = ", ".join(f"{k}: reward {mean_diff(final(p))}, ratings {mean_diff(queries(p))}" for k, p in pts.items())
    return Row(
        "arl-fivelink", "§4.6.2, Fig 4.11: \"PI requires almost twice as many samples as before while the "
        "querying strategy of EPD remains mostly unaffected\" (after lifting the constraints: sparse sampling "
        "and rollouts queryable from the last iteration only)",
        "per seed as above, in the thesis' setting: PI λ = 1.5 and EPD κ = 0.02, constrained = the last "
        "iteration's 20 outcomes as candidates (and sparse sampling for PI), unconstrained = all 2,000 "
        "outcomes (and no sparse sampling); about twice = Welch interval of PI unconstrained − 2·constrained "
        "ratings inside ±25 % of 2·constrained's; mostly unaffected = Welch interval of EPD unconstrained − "
        "constrained ratings inside ±25 % of constrained's",
        [part("PI ratings unconstrained − 2·constrained", mean_diff(pi_free, 2 * pi),
              -0.5 * pi.mean(), 0.5 * pi.mean()),
         part("EPD ratings unconstrained − constrained", mean_diff(epd_free, epd),
              -0.25 * epd.mean(), 0.25 * epd.mean())],
        f"{table}; diagnosis, PI at λ = 0 without sparse sampling against λ = 1.1 with it (arl_fivelink_pi): "
        f"{mean_diff(queries(free))} against {mean_diff(queries(lam11))} ratings, the reward model's capacity "
        f"(arl.capacity = {cap}) reached by iteration "
        f"{int(np.max(np.argmax(free['metrics']['queries'] >= cap, axis=1))) + 1} in {share(queries(free) >= cap)} "
        "of the seeds",
        "the thesis' setting (configs/arl_fivelink_constraints.toml) with both halves of the sentence; it "
        "replaces PI at λ = 0 against λ = 1.1 (now the diagnosis in the info)")


# Table 4.2 as printed: mean ± std of the best policy after 5 / 10 / 20 user interactions
TABLE_4_2 = {("ARL", 1): ("995 ± 2.48", "999 ± 0.25", "999 ± 0.25"),
             ("IRL", 1): ("983 ± 3.31", "977 ± 6.33", "984 ± 3.04"),
             ("ARL", 2): ("970 ± 13.1", "998 ± 1.13", "999 ± 0.17"),
             ("IRL", 2): ("994 ± 1.88", "996 ± 0.476", "996 ± 0.56")}
UIS = (5, 10, 20)
COMPETITIVE = 25.0  # Table 4.2: ARL "competitive" with IRL = at most 25 below (the table's own worst gap is 24)


def best(point):
    """Per seed: the best true reward of the mean policy over the run."""
    return np.max(point["metrics"]["reward_eval"], axis=1)


def check_arl_viapoint():
    pts = by_label("arl_viapoint")
    rows = []
    for vp in (1, 2):
        cells = {(m, k): best(pts[f"{m} {vp}VP {k}"]) for m in ("ARL", "IRL") for k in UIS}
        table = "; ".join(
            f"{m} {vp}VP: " + ", ".join(f"{k} UIs {cells[m, k].mean():.1f} ± {cells[m, k].std(ddof=1):.2g} "
                                        f"(thesis {TABLE_4_2[m, vp][i]})" for i, k in enumerate(UIS))
            for m in ("ARL", "IRL"))
        rated = ", ".join(f"{k}: {mean_diff(queries(pts[f'ARL {vp}VP {k}']))}" for k in UIS)
        stalled = queries(pts[f"ARL {vp}VP 20"]) <= 2
        rated += (f"; seeds whose queries stop after ≤ 2 ratings (sparse sampling: the rated best stays "
                  f"the maximiser) with a budget of 20: {stalled.sum()} of {stalled.size}")
        quiet = pts.get(f"ARL {vp}VP 20, sd 2")
        if quiet is not None:
            rated += (f"; diagnosis, 20 ratings of an expert with sd 2: best {mean_diff(best(quiet))}, "
                      f"{int((queries(quiet) <= 2).sum())} seeds stalled")
        rows.append(Row(
            "arl-irl", f"§4.6.1, Table 4.2 ({vp} via point{'s' if vp > 1 else ''}): \"our approach yields "
            "competitive results while not requiring access to demonstrations\" (ARL from ratings against "
            "MaxEnt IRL from imperfect demonstrations)",
            "per seed, the best true reward of the mean policy over 100 iterations given a budget of 5, 10 "
            "or 20 user interactions (ARL: the GP holds at most that many ratings of the noisy expert, "
            "sd 20, PI λ = 1.1; IRL: that many demonstrations ≤ 0.1 from each via point); competitive = "
            f"Welch interval of ARL − IRL above −{COMPETITIVE:.0f} at each budget",
            [part(f"best ARL − IRL, {k} UIs", mean_diff(cells["ARL", k], cells["IRL", k]), low=-COMPETITIVE)
             for k in UIS],
            f"{table}; ratings asked per budget {rated}", "new: `configs/arl_viapoint.toml`"))
    return rows


def check_arl_bpg():
    pts = by_label("arl_viapoint_bpg")
    learners = {k: pts[k] for k in ("REPS", "BPG")}
    table = ", ".join(f"{k}: reward {mean_diff(at(p, 'reward_eval', 1))} → {mean_diff(final(p))} after "
                      f"{mean_diff(queries(p))} ratings" for k, p in learners.items())
    return [Row(
        "arl-bpg", "§4.6.1, Fig 4.9: \"both methods were able to learn the task in combination with our "
        "approach\" (REPS and Bayesian Policy Gradient as ARL's policy learner, one via point)",
        "per seed, the mean policy's true reward over the last 5 of 100 iterations (GP on the noisy "
        f"expert's ratings, sd 20, PI λ = 1.1); learns = Welch interval above {1000 - SIMILAR:.0f} "
        f"(within {SIMILAR:.0f} of the optimum 1000; the straight line scores 889) for each learner",
        [part(f"final reward {k}", mean_diff(final(p)), low=1000 - SIMILAR) for k, p in learners.items()],
        f"{table}; REPS − BPG {mean_diff(final(learners['REPS']), final(learners['BPG']))}",
        "new: `configs/arl_viapoint_bpg.toml`")]


def swing_directions(point, task, k=None):
    """Per seed: the swing-up directions (+1 / -1) held by the active options' means at
    iteration k (default the last), an option counting when its mean policy ends
    within π/2 of upright."""
    k = k or point["metrics"]["option_mean"].shape[1]
    means, active = at(point, "option_mean", k), at(point, "option_active", k)  # (S, O, D), (S, O)
    ends = np.asarray(jax.jit(jax.vmap(jax.vmap(lambda a: task.angles(task.clip(a))[-1])))(means))
    up = active & (np.cos(ends + np.pi) > 0)
    return [set(np.sign(ends[s][up[s]]).astype(int)) for s in range(len(ends))]


def check_arl_pendulum():
    pts = by_label("arl_pendulum")
    epd, pi = pts["EPD"], pts["PI"]
    task = registry.make("pendulum-dmp")
    dirs = {k: swing_directions(p, task) for k, p in (("EPD", epd), ("PI", pi))}
    both = np.array([d == {-1, 1} for k in dirs for d in dirs[k]])
    runs = {sign: sum(sign in d for k in dirs for d in dirs[k]) for sign in (1, -1)}
    return [Row(
        "arl-pendulum", "§4.6.2, Fig 4.14: \"EPD has slightly better performance and requires less than "
        "half the number of user inputs that PI requires\"; \"HiREPS allowed the agent to learn both "
        "swing-ups, clockwise and counter-clockwise\" (EPD κ = 0.001, PI λ = 1.1, HiREPS from 100 options)",
        "per seed, the mean policy's true reward φ1 over the last 5 of 100 iterations and the ratings asked "
        "by iteration 100; better = Welch interval of EPD − PI reward above 0; less than half = Welch "
        "interval of 2·EPD − PI ratings below 0; both swing-ups = Wilson interval of the share of runs "
        "(EPD and PI together) whose active options at the end swing up both ways above 50 %",
        [part("final φ1 EPD − PI", mean_diff(final(epd), final(pi)), low=0),
         part("ratings 2·EPD − PI", mean_diff(2 * queries(epd), queries(pi)), high=0),
         part("runs holding both swing-ups", share(both), low=0.5)],
        f"EPD φ1 {mean_diff(final(epd))} after {mean_diff(queries(epd))} ratings, PI {mean_diff(final(pi))} "
        f"after {mean_diff(queries(pi))}; runs ending with a swing-up to +π / to −π among their "
        f"options: {runs[1]} / {runs[-1]} of {len(both)}",
        "new: `configs/arl_pendulum.toml`")]


def check_arl_human():
    summary = json.loads(_read(RESULTS / "arl_human" / "summary.json") or "{}")
    if not summary:
        return [Row("arl-human", "(not run)", "", [], "no arl_human/summary.json in the results folder")]
    page, expert = summary["page"], summary["programmed"]
    return [Row(
        "arl-human", "§4.6.1, Fig 4.7: \"both experts yielded similar learning behavior\" (a person rating "
        "through the interface against the noisy programmed expert)",
        "needs a person's ratings through the page; none was available, so the claim is not run. What ran: "
        "`scripts/arl_browser_session.py` rated every query of `configs/arl_fivelink_person.toml` in headless "
        "chromium through the page's slider, judging the drawn hand-goal distance with noise sd "
        f"{summary['stand_in_sd']:g} (a stand-in, not a person)",
        [],
        f"page: {page['ratings']} ratings stored in `{summary['ratings_file']}`, final true reward "
        f"{page['final_reward']:.0f} (1 seed); programmed expert: {expert['final_reward_mean']:.0f} ± "
        f"{expert['final_reward_sd']:.0f} after {expert['ratings_mean']:.1f} ratings ({expert['seeds']} seeds); "
        "screenshots `docs/figures/arl_human_query1.png`, `…query5.png`, `…last_query.png`, curve "
        "`docs/figures/arl_human_curve.png`",
        "new: the page's end-to-end session, scripted")]


def scripted_rows(name, exp, where, rows):
    """The claims of a scripted experiment (`SCRIPTED`) as its script checked them, from
    its summary.json; `rows` "not run" rows when there is none."""
    summary = json.loads(_read(RESULTS / name / "summary.json") or "{}")
    claims = summary.get("claims", [])
    if not claims:
        return [Row(exp, "(not run)", "", [], f"no {name}/summary.json in the results folder")] * rows
    setting = summary.get("setting", {})
    n = setting.get("trials", setting.get("seeds", "?"))
    return [Row(exp, f"{where}: {c['claim']}", c["check"], [Part(c["number"], None, c["verdict"])],
                "", f"new: `scripts/{SCRIPTED[name][0]}`, {n} trials")
            for c in claims]


CHECKS = {
    "bimodal": (check_bimodal, ["bimodal"]),
    "puddle": (check_puddle, ["puddle"]),
    "tetherball-planar": (check_tetherball, ["tetherball_planar", "tetherball_planar_nocontext"]),
    "reaching": (check_reaching, ["reaching_baselines", "reaching_kappa", "reaching_sigma_mu",
                                  "reaching_assignment", "reaching_blocking"]),
    "tetherball-arm": (check_tetherball_arm, ["tetherball_arm"]),
    "viapoint-seq": (check_viapoint, ["viapoint_seq"]),
    "hockey": (check_hockey, ["hockey"]),
    "pendulum-inf": (check_pendulum, ["pendulum_options", "pendulum_hold", "pendulum_kmeans",
                                      "pendulum_flat"]),
    "ball-beam": (check_ball_beam, ["ball_beam"]),
    "options-imitation": (lambda: scripted_rows("options_imitation", "options-imitation",
                                                 "§3.5.1, Figs 3.2-3.3", 4), []),
    "gridworlds": (lambda: scripted_rows("options_gridworld", "gridworlds", "§3.5.2, Figs 3.4-3.6", 9), []),
    "options-pendulum": (check_options_pendulum, ["options_pendulum"]),
    "arl-fivelink": (lambda: check_arl_fivelink() + check_arl_fivelink_pi(),
                     ["arl_fivelink", "arl_fivelink_pi", "arl_fivelink_constraints"]),
    "arl-fivelink-epd": (check_arl_fivelink_epd, ["arl_fivelink_epd"]),
    "arl-irl": (check_arl_viapoint, ["arl_viapoint"]),
    "arl-bpg": (check_arl_bpg, ["arl_viapoint_bpg"]),
    "arl-pendulum": (check_arl_pendulum, ["arl_pendulum"]),
    "arl-human": (check_arl_human, []),
}
ROWS_PER_CHECK = {"puddle": 2, "tetherball-planar": 3, "reaching": 5, "pendulum-inf": 4, "arl-fivelink": 6,
                  "arl-irl": 2}


# ---------------------------------------------------------------- sensitivity sweeps


def bimodal_measures(point):
    last = point["metrics"]["reward"].shape[1]
    return [f"both goals at it. {k}: {share(goals_held(point, k) == 2)}" for k in (*QUICKLY, last)]


def puddle_measures(point):
    return ([f"both modes at it. {k}: {share(puddle_modes(point, k))}" for k in PUDDLE_AT]
            + [f"AUC {mean_diff(auc(point))}"])


def tetherball_measures(point):
    task = registry.make("tetherball-planar", contextual=False)
    active = point["metrics"]["active_options"][:, -1]
    return [f"sub-policies {mean_diff(active)}",
            f"modes (Fig 2.5d) {mean_diff(tetherball_mode_count(point, task))}",
            f"AUC {mean_diff(auc(point))}"]


def fallback_share(point) -> float:
    """Share of the (seed, iteration) updates whose dual (any stage) fell back to the
    KL-only weights."""
    m = point["metrics"]
    fb = np.asarray(m["entropy_fallback"], bool).reshape(m["reward"].shape[:2] + (-1,))
    return float(fb.any(axis=2).mean())


def viapoint_measures(point):
    return [f"AUC {mean_diff(auc(point))}", f"final {mean_diff(final(point))}",
            f"dual fell back in {fallback_share(point):.1%} of the updates"]


def options_pendulum_measures(point):
    end = final(point, "reward_eval_end")
    return [f"upright {share(end > UPRIGHT)}", f"end reward {mean_diff(end)}",
            f"per seed {per_seed_quantiles(end)}",
            f"torques clipped at the end {mean_diff(point['metrics']['clipped'][:, -1])}"]


SENSITIVITY = {
    "bimodal_sensitivity": ("bimodal, bounded HiREPS: samples per iteration, forced samples per "
                            "option (§2.8.1), pruning and κ", bimodal_measures),
    "puddle_sensitivity": ("puddle, bounded HiREPS: κ and pruning", puddle_measures),
    "viapoint_solver": ("via-point sequencing, both variants with the optax L-BFGS dual "
                        "instead of Newton: does the A.26 solver decide the row?", viapoint_measures),
    "tetherball_sensitivity": ("tetherball-planar without context, bounded HiREPS: κ and "
                               "pruning", tetherball_measures),
    "options_pendulum_sensitivity": ("options on the underpowered pendulum: 3× the iterations, "
                                     "KL bound ε, 2 vs 4 options", options_pendulum_measures),
    "options_pendulum_executed": ("options on the underpowered pendulum, EM fitting the executed "
                                  "(clipped) torques (algorithm.fit_executed)", options_pendulum_measures),
    "options_pendulum_hireps": ("the same pendulum, budget, dual and features with the chapter-2 "
                                "infinite-horizon HiREPS instead of EM-learned options",
                                options_pendulum_measures),
}


# ---------------------------------------------------------------- report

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
    **{n: {"metrics": REWARD + ["queries"]}  # Figs 4.4-4.6, 4.10-4.11: reward and cumulative queries
       for n in ("arl_fivelink", "arl_fivelink_pi", "arl_fivelink_epd", "arl_fivelink_constraints")},
}

MECHANISM = """\
### Pruning and the random walk of the gating shares

Once two sub-policies sit on two equally good modes, nothing in the data prefers
one of them, yet every update still spends the whole KL budget ε: the weights
re-rank samples by noise, and the gating shares p(o) refitted to them move at
random from iteration to iteration. Without pruning this walk is harmless (an
option with a tiny share still gets its forced samples, §2.8.1, and stays on its
mode); with the deletion rule p(o) < 1e-4 of §2.8.1 the threshold is absorbing:
the first time a share touches it, the option is deleted although it sits on its
own mode. `tests/test_pruning_walk.py` shows it on the bimodal bandit with both
options started on their goals: the same seeds lose an option exactly when the
unpruned walk first touches 1e-4. The thesis prunes only in the experiments where
it reports sub-policy counts (the tetherball rows, §2.8.1, Fig 2.5c); every
other config here sets `algorithm.prune_threshold = 0` (no pruning), and the
sensitivity sweeps below show the effect of pruning on the bimodal and puddle
tasks."""

VERDICTS = """\
Verdicts: each part of a check is an interval test of a 95 % interval (proportions of
seeds: Wilson score interval; differences of proportions: Newcombe's hybrid score
interval; means and differences of per-seed means: Student / Welch t interval). A part
holds when its whole interval lies on the claimed side of the bound, does not hold when
none of it does, and is not decided otherwise; a row holds when all parts hold and does
not hold when any part does not. The numbers in "ours" are estimate [95 % interval]."""


def previous_verdicts(path: Path) -> dict:
    """(experiment, n-th row of it) → verdict, from the table of an earlier report."""
    out, counter = {}, {}
    lines = _read(path).splitlines()
    if not any(line.startswith("| experiment |") for line in lines):
        return out
    start = next(i for i, line in enumerate(lines) if line.startswith("| experiment |")) + 2
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split(" | ")]
        exp = cells[0]
        counter[exp] = counter.get(exp, 0) + 1
        out[(exp, counter[exp])] = cells[-1]
    return out


def changes(rows, previous) -> list[str]:
    if not previous:
        return ["No earlier report to compare with."]
    counter, lines, same = {}, [], 0
    for r in rows:
        counter[r.exp] = counter.get(r.exp, 0) + 1
        old = previous.get((r.exp, counter[r.exp]))
        if old == r.verdict:
            same += 1
        else:
            why = f" ({r.note})" if r.note else ""
            lines.append(f"- {r.exp} #{counter[r.exp]}: {old or 'new row'} → {r.verdict}{why}")
    return lines + [f"- {same} row(s) keep their verdict."]


def cell(text: str) -> str:
    """A Markdown table cell: a literal | (as in |θ|) must not end the cell."""
    return text.replace("|", "\\|")


def _read(path: Path) -> str:
    return path.read_text() if path.exists() else ""


# runs whose checks use the groups that completed; a failed group is named in its row
KEEPS_FAILED_GROUPS = {"arl_fivelink_epd"}


def complete(name):
    """The run's record says the whole run (every group) is complete, or, for
    `KEEPS_FAILED_GROUPS`, that it ended with some groups failed."""
    text = _read(RESULTS / name / "record.json")
    status = json.loads(text).get("status") if text else None
    return status == "complete" or (name in KEEPS_FAILED_GROUPS and status == "failed")


def solver_traces(names) -> list[str]:
    """Per point of the runs `names`: the share of (seed, iteration) updates whose dual
    fell back to the KL-only weights, and the active sub-policies at the end."""
    out = []
    for n in names:
        for lab, p in by_label(n).items():
            m = p["metrics"]
            if "entropy_fallback" not in m:
                continue
            active = m["active_options"][:, -1].reshape(len(m["reward"]), -1).mean(axis=1)
            out.append(f"- {n} / {lab}: dual fell back to KL-only weights in "
                       f"{fallback_share(p):.1%} of the seed × iteration updates; "
                       f"{mean_diff(active)} active sub-policies at the end.")
    return out


def diagnoses(rows) -> list[str]:
    """Per check with a row that does not hold (or is not decided): the traces of
    the dual solves (every check) and the claim-specific traces and sweeps of
    `DIAGNOSES`."""
    out = []
    for key, (_, names) in CHECKS.items():
        own = [r for r in rows if r.exp == key]
        if own and all(r.verdict != NOT_RUN for r in own) and any(r.verdict != HOLDS for r in own):
            specific = DIAGNOSES[key]() if key in DIAGNOSES else []
            out += [f"### {key}", "", *specific, *solver_traces(names), ""]
    return out or ["(none)", ""]


def jax_versions(records) -> str:
    """The jax version of the runs, the others named where they differ."""
    by = {}
    for n, r in records.items():
        by.setdefault(r.get("versions", {}).get("jax", "?"), []).append(n)
    most = max(by, key=lambda v: len(by[v]))
    return most + "".join(f" ({v} for {', '.join(ns)})" for v, ns in by.items() if v != most)


def write_report():
    previous = previous_verdicts(DOCS / "RESULTS.md")
    rows, records = [], {}
    for key, (check, names) in CHECKS.items():
        if not all(complete(n) for n in names):
            rows += [Row(key, "(not run)", "", [], "no saved run in the results folder")
                     ] * ROWS_PER_CHECK.get(key, 1)
            continue
        rows.extend(check())
        records.update({n: store.load_run_record(RESULTS / n) for n in names})
    sensitivity = [n for n in SENSITIVITY if complete(n)]
    records.update({n: store.load_run_record(RESULTS / n) for n in sensitivity})
    figures = list(records)
    for n in figures:
        plots.plot_runs([RESULTS / n], DOCS / "figures" / f"{n}.png",
                        **FIGURES.get(n, {"metrics": REWARD}))
    shortened = [f"{n} ({iterations_of(n)} of {planned_iterations(n)} iterations)"
                 for n in records if iterations_of(n) != planned_iterations(n)]
    fewer = [f"{n} ({r.get('seeds')} of {load_config(n).seeds} seeds)"
             for n, r in records.items() if r.get("seeds") != load_config(n).seeds]
    env = next(iter(records.values()), {})
    counts = {v: sum(r.verdict == v for r in rows) for v in (HOLDS, FAILS, UNDECIDED, NOT_RUN)}
    lines = [
        "# Reproduction of the thesis' experiments (chapters 2 to 4)",
        "",
        "Generated by `make reproduce` (`.venv/bin/python scripts/reproduce.py`) from the saved",
        "runs in `results/` (`--report` rewrites this page and its figures from them); do not",
        "edit by hand. Each claim is the thesis' own (C. Daniel, *Learning Hierarchical Policies "
        "from Human Ratings*, TU Darmstadt 2016; the list with the setups is `docs/CLAIMS.md`), "
        "quoted with its section and figure; \"check\" says when and what is counted. Returns are "
        "those of the exploration-free (mean) policy unless stated; AUC is the per-seed mean over "
        "all iterations of that return (higher learns faster).",
        "",
    ]
    if shortened:
        lines += ["**Shortened runs — these numbers do not test the thesis' settings:** "
                  + "; ".join(shortened) + ". A check at a later iteration uses the last one.", ""]
    if fewer:
        lines += ["**Runs with fewer seeds than their config asks** (their intervals are wider, "
                  "more verdicts stay undecided): " + "; ".join(fewer) + ".", ""]
    machines: dict = {}
    for n, r in records.items():
        host, dev = r.get("host", {}), r.get("device", {})
        machines.setdefault(f"{dev.get('kind', '?')} (host {host.get('cpu', '?')}, "
                            f"{host.get('cpus', '?')} cores)", []).append(n)
    lines += [
        "- Machines: " + "; ".join(f"{m} for {', '.join(ns)}" for m, ns in machines.items()),
        "- Seeds per point (0..n-1): " + "; ".join(
            f"{n} for {', '.join(k for k, r in records.items() if r.get('seeds') == n)}"
            for n in sorted({r.get("seeds") for r in records.values()}, key=str)),
        f"- Commit(s): {', '.join(sorted({r.get('commit', '?') for r in records.values()}))}",
        f"- jax {jax_versions(records)}, total wall time "
        f"{sum(r.get('wall_time_s', 0) for r in records.values()):.0f} s",
        "- " + ", ".join(f"{n} {v}" for v, n in counts.items()) + f" of {len(rows)} claims",
        "",
        "## Changes since the previous report",
        "",
        *changes(rows, previous),
        "",
        VERDICTS,
        "",
        "| experiment | thesis claim | check | ours | verdict |",
        "|---|---|---|---|---|",
        *("| " + " | ".join(cell(x) for x in (r.exp, r.claim, r.check, r.ours, r.verdict)) + " |"
          for r in rows),
        "",
        MECHANISM,
        "",
        "## Diagnosis of the rows that do not hold",
        "",
        *diagnoses(rows),
        "## Sensitivity sweeps (settings the thesis leaves open)",
        "",
    ]
    for n in SENSITIVITY:
        what, measures = SENSITIVITY[n]
        lines += [f"### {n}: {what}", ""]
        if n not in sensitivity:
            lines += ["not run", ""]
            continue
        lines += ["| point | measured |", "|---|---|"]
        lines += [f"| {lab} | {'; '.join(measures(p))} |" for lab, p in by_label(n).items()]
        lines.append("")
    lines += ["## Learning curves (mean ± std over seeds)", ""]
    for n in figures:
        lines += [f"### {n}", "", f"![{n}](figures/{n}.png)", ""]
    store.atomic_write_bytes(DOCS / "RESULTS.md", ("\n".join(lines) + "\n").encode())
    print(f"wrote {DOCS / 'RESULTS.md'}")


def main():
    global RESULTS, DOCS
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--report", action="store_true", help="only rewrite the report")
    parser.add_argument("--only", nargs="*", choices=sorted([*EXPERIMENTS, *SCRIPTED]),
                        help="run only these")
    parser.add_argument("--seeds", type=int, default=None, help="default: each config's")
    parser.add_argument("--block", type=int, default=None,
                        help="seeds per compiled block (default: the experiment's seeds; part of "
                        "a run's identity)")
    parser.add_argument("--iterations", type=int, default=None,
                        help="shorten every run (smoke checks; the report says so)")
    parser.add_argument("--results", type=Path, default=RESULTS, help="folder of the saved runs")
    parser.add_argument("--docs", type=Path, default=DOCS,
                        help="folder of RESULTS.md (its earlier table gives the verdict changes)")
    args = parser.parse_args()
    compile_cache.enable()  # reruns with the same shapes load their executables
    RESULTS, DOCS = args.results.resolve(), args.docs.resolve()
    if not args.report:
        run_all(args.only or [*EXPERIMENTS, *SCRIPTED], args.seeds, args.iterations, args.block)
    write_report()


if __name__ == "__main__":
    main()
