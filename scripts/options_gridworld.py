"""Option discovery by probabilistic RL on the gridworlds of §3.5.2 (Figs 3.4-3.6), on
the chapter-3 code (`hireps_jax.options.tabular_rl`, `hireps_envs.gridworld`).

Methods, each --seeds seeds (10 in the thesis) and --episodes episodes per seed:
- ours + Q-learning, ours + LSPI: the hierarchical policy of §3.5.2 (tabular activation
  and terminations, state-independent multinomial sub-policies over the 4 actions),
  RL weights exp(Q − V) with η = 1, weighted EM, policy learning rate α = 0.1
  (`tabular_rl`; one iteration per --episodes-per-iteration episodes);
- flat Q-learning, Q-Cut, L-Cut: `hireps_jax.baselines.subgoals.learning_curves`
  (ε-greedy Q-learning; subgoals and options after the first 30 episodes).

In the obstacle world with LSPI: sweeps over the number of options, the EM iterations
per policy update, the termination prior (initial β) and terminations disabled (β ≡ 1).

Per seed we use steps to the goal per episode (T = 500 when it is not reached) and two
summaries: the area under the curve (AUC, mean steps over all episodes: how fast it
learns) and the mean over the last --last episodes (where it ends up). Claims are checked
with Welch 95 % intervals of differences of per-seed summaries
(`hireps_jax.experiment.verdicts`): "A beats B" holds when the interval of AUC(B) − AUC(A)
lies above 0 and does not hold when it lies below 0 (or contains only ≤ 0); "matters
little" is an equivalence check, the interval within ±--margin of the reference AUC;
"reaches the optimum" asks the t interval of last-episodes mean − optimum (value
iteration, expected steps from the start) to lie below --margin × optimum.

Outputs under --out: summary.json (atomic, `store.write_json`), fig3_4.png (learning
curves of the five methods per world, and a sampled episode of the LSPI learner coloured
by active option), fig3_5.png (number of options, EM iterations; average return),
fig3_6.png (termination prior, terminations disabled; average return), README.md (the
command, the setup and the claim table; text below a line `<!-- notes -->` in an existing
README.md is kept).

    PYTHONPATH=$PWD:$PWD/.pp .venv/bin/python scripts/options_gridworld.py --out results/options_gridworld
    # variants (the three worlds only):
    ... --main-only --episodes-per-iteration 5 --out results/options_gridworld/variants/episodes5
    ... --main-only --prior-mean uniform       --out results/options_gridworld/variants/prior_mean_uniform
    ... --main-only --q-init -100              --out results/options_gridworld/variants/q_init_never
    ... --main-only --seed 1                   --out results/options_gridworld/variants/seed1
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import shlex
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / ".pp"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hireps_envs import gridworld  # noqa: E402
from hireps_jax import compile_cache  # noqa: E402
from hireps_jax.baselines import subgoals as sg  # noqa: E402
from hireps_jax.experiment import store  # noqa: E402
from hireps_jax.experiment.verdicts import all_of, mean_diff, print_claims, verdict  # noqa: E402
from hireps_jax.options import tabular_rl as R  # noqa: E402

WORLDS = ("two-rooms", "corridors", "obstacles")
SWEEP_WORLD = "obstacles"
OURS = {"ours+Q-learning": "q-learning", "ours+LSPI": "lspi"}
BASELINES = {"Q-Cut": "q-cut", "L-Cut": "l-cut", "flat Q-learning": "q-learning"}
COLORS = {"ours+LSPI": "#0072B2", "ours+Q-learning": "#009E73", "Q-Cut": "#D55E00", "L-Cut": "#CC79A7",
          "flat Q-learning": "#999999"}
ZOOM = 50  # episodes in the zoomed row of the sweep figures
OPTION_COLORS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#7F3C8D",
                 "#8C564B", "#999999")


# --- running ------------------------------------------------------------------------------

def run_ours(world, config: R.Config, hyper: R.Hyper, keys, n_iterations: int):
    """-> (final LearnerState, steps [B, episodes], returns [B, episodes], switches [B, L], seconds)."""
    t0 = time.time()
    state, info = R.train_batch(keys, world, config, hyper, n_iterations)
    steps = np.asarray(info.steps).reshape(keys.shape[0], -1)
    returns = np.asarray(info.returns).reshape(keys.shape[0], -1)
    return state, steps, returns, np.asarray(info.switches), time.time() - t0


def returns_of(steps, horizon):
    """The episode return of §3.5.2 from steps to the goal: T + 1 − 2 t if reached, −T if not."""
    steps = np.asarray(steps)
    return np.where(steps < horizon, horizon + 1 - 2 * steps, -horizon)


def summarise(steps, last: int, horizon: int, switches=None) -> dict:
    steps = np.asarray(steps, float)
    out = {
        "steps_mean": steps.mean(0), "steps_std": steps.std(0),
        "auc_per_seed": steps.mean(1), "last_per_seed": steps[:, -last:].mean(1),
        "reached_last_share": float((steps[:, -last:] < horizon).mean()),
        "steps_per_seed": steps.astype(int),
    }
    out["auc"] = float(out["auc_per_seed"].mean())
    out["last"] = float(out["last_per_seed"].mean())
    if switches is not None:
        out["option_switch_share_last"] = float(np.asarray(switches)[:, -max(1, switches.shape[1] // 4):].mean())
    return out


# --- claims ---------------------------------------------------------------------------------

def est_dict(e):
    return {"value": e.value, "lo": e.lo, "hi": e.hi}


def fmt(e, digits=1):
    return f"{e.value:+.{digits}f} [{e.lo:+.{digits}f}, {e.hi:+.{digits}f}]"


def better(res, a, b, key="auc_per_seed"):
    """Interval of summary(b) − summary(a): > 0 means a needs fewer steps."""
    return mean_diff(res[b][key], res[a][key])


def claims_of(main, sweeps, optimum, margin: float, last: int):
    """The claims of §3.5.2 as rows {claim, check, number, verdict, parts}; each part is
    (short label, verdict, interval)."""
    claims = []

    def add(claim, check, parts, extra=""):
        number = "; ".join(f"{label} {fmt(e)}" for label, _, e in parts) + extra
        claims.append({"claim": claim, "check": check, "number": number, "verdict": all_of(v for _, v, _ in parts),
                       "parts": [{"what": label, "verdict": v, "interval": est_dict(e)} for label, v, e in parts]})

    for ours in OURS:
        parts = []
        for w in WORLDS:
            for cut in ("Q-Cut", "L-Cut"):
                e = better(main[w], ours, cut)
                parts.append((f"{w} vs {cut}", verdict(e, low=0.0), e))
        add(f"{ours} learns faster than Q-Cut and L-Cut in all three worlds",
            "per seed mean steps to goal over all episodes (AUC); Welch 95 % of AUC(cut) − AUC(ours) > 0 "
            "for both cuts in every world", parts)

    parts = []
    for w in WORLDS:
        e = better(main[w], "ours+LSPI", "ours+Q-learning")
        parts.append((w, verdict(e, low=0.0), e))
    add("LSPI learns faster than Q-learning (inside ours)",
        "Welch 95 % of AUC(ours+Q-learning) − AUC(ours+LSPI) > 0 in every world", parts)

    if not sweeps:
        return claims
    opts = sweeps["options"]
    keys = sorted(opts, key=int)
    parts = []
    for a, b in zip(keys[:-1], keys[1:]):
        e = mean_diff(opts[a]["auc_per_seed"], opts[b]["auc_per_seed"])
        parts.append((f"{a}→{b}", verdict(e, low=0.0), e))
    add(f"more options learn faster, up to {keys[-1]} ({SWEEP_WORLD}, LSPI)",
        "Welch 95 % of AUC(k options) − AUC(next k) > 0 for each step " + " → ".join(keys), parts)

    opt = optimum[SWEEP_WORLD]
    gaps = {k: mean_diff(opts[k]["last_per_seed"] - opt) for k in keys}
    claims.append({
        "claim": "8 options reach the optimal asymptotic performance",
        "check": f"per seed mean steps over the last {last} episodes minus the optimum ({opt:.1f} expected steps, "
                 f"value iteration); t 95 % interval below {margin:.0%} of the optimum ({margin * opt:.1f} steps)",
        "number": f"8 options {fmt(gaps['8'])} steps above the optimum (others: "
                  + ", ".join(f"{k}: {gaps[k].value:+.1f}" for k in keys if k != "8") + ")",
        "verdict": verdict(gaps["8"], high=margin * opt),
        "parts": [{"what": f"{k} options: last − optimum", "verdict": verdict(gaps[k], high=margin * opt),
                   "interval": est_dict(gaps[k])} for k in keys],
    })

    em = sweeps["em_iterations"]
    ref = em["3"]["auc"]
    parts = []
    for k in sorted(em, key=int):
        if k != "3":
            e = mean_diff(em[k]["auc_per_seed"], em["3"]["auc_per_seed"])
            parts.append((f"{k} vs 3", verdict(e, low=-margin * ref, high=margin * ref), e))
    add("the number of EM iterations matters little",
        f"equivalence: Welch 95 % of AUC(k EM iterations) − AUC(3) inside ±{margin:.0%} of AUC(3) "
        f"(±{margin * ref:.1f} steps), k = " + ", ".join(k for k in sorted(em, key=int) if k != "3"), parts)

    tp = sweeps["termination_prior"]
    ref = tp["0.5"]["auc"]
    parts = []
    for k in ("0.3", "0.7"):
        e = mean_diff(tp[k]["auc_per_seed"], tp["0.5"]["auc_per_seed"])
        parts.append((f"{k} vs 0.5", verdict(e, low=-margin * ref, high=margin * ref), e))
    add("the termination prior is robust in a range around 0.5",
        f"equivalence: Welch 95 % of AUC(prior p) − AUC(0.5) inside ±{margin:.0%} of AUC(0.5) "
        f"(±{margin * ref:.1f} steps), p = 0.3, 0.7", parts,
        "; (outside the range: 0.1 vs 0.5 " + fmt(mean_diff(tp["0.1"]["auc_per_seed"], tp["0.5"]["auc_per_seed"]))
        + ", 0.9 vs 0.5 " + fmt(mean_diff(tp["0.9"]["auc_per_seed"], tp["0.5"]["auc_per_seed"])) + ")")
    e = mean_diff(tp["0.1"]["auc_per_seed"], tp["0.5"]["auc_per_seed"])
    add("a very low termination prior (0.1) learns slower",
        "Welch 95 % of AUC(prior 0.1) − AUC(prior 0.5) > 0", [("0.1 vs 0.5", verdict(e, low=0.0), e)])

    nt = sweeps["terminations"]
    e = mean_diff(nt["disabled"]["auc_per_seed"], nt["learned"]["auc_per_seed"])
    add("disabling terminations (β ≡ 1) slows learning",
        "Welch 95 % of AUC(β ≡ 1) − AUC(learned terminations) > 0 (8 options, prior 0.5)",
        [("disabled vs learned", verdict(e, low=0.0), e)],
        f"; option switches per step in the last quarter: learned "
        f"{nt['learned'].get('option_switch_share_last', float('nan')):.2f}, disabled "
        f"{nt['disabled'].get('option_switch_share_last', float('nan')):.2f}")
    return claims


# --- figures -------------------------------------------------------------------------------

def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    store.atomic_write_bytes(path, buf.getvalue())


def _smooth(y, k):
    if k <= 1:
        return y
    pad = np.concatenate([np.full(k - 1, y[0]), y])
    return np.convolve(pad, np.ones(k) / k, mode="valid")


def _band(ax, mean, std, color, label, k, ls="-"):
    x = np.arange(1, len(mean) + 1)
    m, s = _smooth(mean, k), _smooth(std, k)
    ax.plot(x, m, color=color, label=label, lw=1.4, ls=ls)
    ax.fill_between(x, m - s, m + s, color=color, alpha=0.12, lw=0)


def draw_episode(ax, world, batch_index, batch_actions, batch_options, valid, title):
    grid = np.asarray(world.layout, float)
    ax.imshow(grid, cmap="Greys", vmin=0, vmax=1.6, origin="upper")
    marker = {0: "^", 1: "v", 2: "<", 3: ">"}
    for s, a, o in zip(batch_index[valid], batch_actions[valid], batch_options[valid]):
        r, c = world.cell_of(int(s))
        ax.plot(c, r, marker=marker[int(a)], mfc="none", mec=OPTION_COLORS[int(o) % len(OPTION_COLORS)],
                ms=7, mew=1.2)
    for ch, s in (("S", world.start), ("G", world.goal)):
        r, c = world.cell_of(s)
        ax.text(c, r, ch, ha="center", va="center", fontsize=9, fontweight="bold")
    ax.set_xticks([]), ax.set_yticks([])
    ax.set_title(title, fontsize=9)


def plot_fig34(path, main, episodes_drawn, k):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(16, 9), gridspec_kw={"height_ratios": [1.1, 1]})
    for j, w in enumerate(WORLDS):
        a = ax[0, j]
        for name in ("ours+LSPI", "ours+Q-learning", "Q-Cut", "L-Cut", "flat Q-learning"):
            r = main[w][name]
            _band(a, r["steps_mean"], r["steps_std"], COLORS[name], name, k)
        a.set(xlabel="episode", ylabel="steps to goal", title=f"{'ace'[j]}) {w}", ylim=(0, 520))
        a.grid(alpha=0.3)
        if j == 0:
            a.legend(fontsize=8)
        world, idx, act, opt, valid, seed = episodes_drawn[w]
        draw_episode(ax[1, j], world, idx, act, opt, valid,
                     f"{'bdf'[j]}) {w}: a sampled episode of ours+LSPI after training (seed {seed}, "
                     f"{int(valid.sum())} steps);\ntriangles: chosen action, colour: active option")
    fig.suptitle(f"Steps to goal, mean ± std over seeds (moving average of {k} episodes)", fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_sweep_pair(path, left, right, titles, horizon, k, suptitle):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(13, 8.4))
    for col, (sweep, title) in enumerate(zip((left, right), titles)):
        for row, zoom in enumerate((None, ZOOM)):
            a = ax[row, col]
            for i, (label, r) in enumerate(sweep.items()):
                ret = returns_of(r["steps_per_seed"], horizon)[:, :zoom]
                color = OPTION_COLORS[i % len(OPTION_COLORS)]
                _band(a, ret.mean(0), ret.std(0), color, label, 1 if zoom else k)
            a.set(xlabel="episode", ylabel="average return",
                  title=title if zoom is None else f"{title}: first {zoom} episodes, unsmoothed")
            a.grid(alpha=0.3)
            a.legend(fontsize=8, loc="lower right")
    fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_sweeps(args, sweeps, base, optimum, h):
    plot_sweep_pair(args.out / "fig3_5.png",
                    {f"{k} option{'s' if k != '1' else ''}": v for k, v in sweeps["options"].items()},
                    {f"{k} EM iteration{'s' if k != '1' else ''}": v for k, v in sweeps["em_iterations"].items()},
                    ("a) number of options", "b) EM iterations per policy update"), h, args.smooth,
                    f"{SWEEP_WORLD} world, ours+LSPI: average return, mean ± std over {args.seeds} seeds "
                    f"(optimum ≈ {h + 1 - 2 * optimum[SWEEP_WORLD]:.0f})")
    plot_sweep_pair(args.out / "fig3_6.png",
                    {f"termination prior {k}": v for k, v in sweeps["termination_prior"].items()},
                    {"learned terminations": sweeps["terminations"]["learned"],
                     "terminations disabled (β ≡ 1)": sweeps["terminations"]["disabled"]},
                    (f"a) termination prior ({base.n_options} options)", "b) terminations"), h, args.smooth,
                    f"{SWEEP_WORLD} world, ours+LSPI: average return, mean ± std over {args.seeds} seeds")


# --- README ------------------------------------------------------------------------------

def readme(args, argv, summary) -> str:
    s = summary["setting"]
    cmd = "PYTHONPATH=$PWD:$PWD/.pp .venv/bin/python scripts/options_gridworld.py " + " ".join(
        shlex.quote(a) for a in argv)
    lines = [
        "# Option discovery by probabilistic RL on the gridworlds (thesis §3.5.2, Figs 3.4-3.6)",
        "",
        "    " + cmd.strip(),
        "",
        f"Setup: {s['seeds']} seeds, {s['episodes']} episodes per seed and method, T = {s['horizon']}, "
        f"success probability 0.8 (slip to one of the other 3 actions). Ours: {s['ours']['n_options']} options, "
        f"{s['ours']['em_iterations']} EM iterations per policy update, {s['ours']['episodes_per_iteration']} "
        f"episode(s) per iteration, α = {s['hyper']['alpha']}, η = {s['hyper']['eta']}, γ = {s['hyper']['gamma']}, "
        f"termination prior {s['hyper']['termination_prior']}, LSPI {s['ours']['lstdq_iterations']} LSTDQ "
        f"iterations with ridge {s['hyper']['ridge']}, Q-learning step {s['hyper']['q_step']}, "
        f"V(s) = log Σ_a exp Q(s, a), initial Q {s['hyper']['q_init']:g}, M-step pseudo-counts κ = "
        f"{s['hyper']['pseudo_count']:g} around the {s['ours']['prior_mean']} tables. "
        f"Baselines: `subgoals.learning_curves` defaults (ε = 0.1, "
        f"step 0.1, γ = 0.99, {s['baselines']['n_explore']} exploration episodes before subgoal discovery, "
        f"up to {s['baselines']['max_options']} options). "
        + (f"Sweeps in the {SWEEP_WORLD} world with LSPI. " if summary["sweeps"] else "No sweeps (--main-only). ")
        + f"Wall time {summary['seconds']['total']:.0f} s on {summary['environment']['host']['cpus']} CPU cores.",
        "",
        f"AUC = per seed mean steps to goal over all {s['episodes']} episodes; last = over the last "
        f"{s['last']}. Intervals: Welch 95 % over seeds.",
        "",
        "| world | optimum | " + " | ".join(f"{m} AUC / last" for m in ("ours+LSPI", "ours+Q-learning", "Q-Cut",
                                                                          "L-Cut", "flat Q-learning")) + " |",
        "|---|---|" + "---|" * 5,
    ]
    for w in WORLDS:
        row = summary["main"][w]
        lines.append(f"| {w} | {summary['optimum'][w]:.1f} | " + " | ".join(
            f"{row[m]['auc']:.1f} / {row[m]['last']:.1f}" for m in ("ours+LSPI", "ours+Q-learning", "Q-Cut", "L-Cut",
                                                                      "flat Q-learning")) + " |")
    lines += ["", f"Sweeps ({SWEEP_WORLD}, ours+LSPI): AUC / last", "", "| sweep | value | AUC | last | option switches per step (last quarter) |", "|---|---|---|---|---|"]
    for name, sweep in summary["sweeps"].items():
        for k, r in sweep.items():
            lines.append(f"| {name} | {k} | {r['auc']:.1f} | {r['last']:.1f} | {r.get('option_switch_share_last', float('nan')):.2f} |")
    lines += ["", "| claim | check | number | verdict |", "|---|---|---|---|"]
    for c in summary["claims"]:
        lines.append(f"| {c['claim']} | {c['check']} | {c['number']} | {c['verdict']} |")
    lines += ["", "Files: `summary.json` (settings, per method and sweep point the mean and std curves, the per-seed "
              "steps, AUC and last values, claims with their intervals), `fig3_4.png`"
              + (", `fig3_5.png`, `fig3_6.png`." if summary["sweeps"] else "."), ""]
    return "\n".join(lines)


def run_sweeps(args, world, base, hyper, keys, L, ref, seconds):
    """The obstacle-world sweeps with LSPI -> (sweeps, whether prior 0.5 reproduced the main run)."""
    sweeps = {"options": {}, "em_iterations": {}, "termination_prior": {}, "terminations": {}}
    for key, field, tag, values in (("options", "n_options", "options", args.sweep_options),
                                    ("em_iterations", "em_iterations", "em", args.sweep_em)):
        for v in values:
            if v == getattr(base, field):
                sweeps[key][str(v)] = ref
                continue
            _, steps, _, sw, sec = run_ours(world, dataclasses.replace(base, **{field: v}), hyper, keys, L)
            seconds[f"{tag}/{v}"] = sec
            point = sweeps[key][str(v)] = summarise(steps, args.last, world.horizon, sw)
            print(f"  {tag} {v:3d}: AUC {point['auc']:.1f}, last {point['last']:.1f}", flush=True)
    # all priors in one vmapped batch: run b = (prior index) * seeds + seed, the seeds' keys as in the main run
    priors = list(args.sweep_prior)
    pk = jnp.concatenate([keys] * len(priors))
    ph = hyper._replace(termination_prior=jnp.repeat(jnp.asarray(priors, jnp.float32), args.seeds))
    _, steps, _, sw, sec = run_ours(world, base, ph, pk, L)
    seconds["termination_prior"] = sec
    for i, p in enumerate(priors):
        sl = slice(i * args.seeds, (i + 1) * args.seeds)
        sweeps["termination_prior"][f"{p:g}"] = summarise(steps[sl], args.last, world.horizon, sw[sl])
    print("  prior " + ", ".join(f"{k}: {v['auc']:.1f}/{v['last']:.1f}" for k, v in sweeps["termination_prior"].items()), flush=True)
    _, steps, _, sw, sec = run_ours(world, dataclasses.replace(base, learn_terminations=False), hyper, keys, L)
    seconds["terminations/disabled"] = sec
    sweeps["terminations"] = {"learned": ref, "disabled": summarise(steps, args.last, world.horizon, sw)}
    print(f"  β ≡ 1: AUC {sweeps['terminations']['disabled']['auc']:.1f}, last {sweeps['terminations']['disabled']['last']:.1f}", flush=True)
    same = np.array_equal(sweeps["termination_prior"]["0.5"]["steps_per_seed"], ref["steps_per_seed"])

    return sweeps, bool(same)


# --- main ------------------------------------------------------------------------------------

def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--episodes-per-iteration", type=int, default=1)
    ap.add_argument("--options", type=int, default=8)
    ap.add_argument("--em-iterations", type=int, default=3)
    ap.add_argument("--lstdq-iterations", type=int, default=5)
    ap.add_argument("--sweep-options", type=int, nargs="+", default=[1, 2, 4, 8, 20])
    ap.add_argument("--sweep-em", type=int, nargs="+", default=[1, 3, 10])
    ap.add_argument("--sweep-prior", type=float, nargs="+", default=[0.1, 0.3, 0.5, 0.7, 0.9])
    ap.add_argument("--n-explore", type=int, default=30, help="baselines: flat episodes before subgoal discovery")
    ap.add_argument("--last", type=int, default=50, help="episodes of the 'last' summary")
    ap.add_argument("--margin", type=float, default=0.1, help="relative margin of the equivalence / optimum checks")
    ap.add_argument("--smooth", type=int, default=5, help="moving average of the plotted curves (episodes)")
    ap.add_argument("--prior-mean", choices=R.PRIOR_MEANS, default="previous",
                    help="centre of the tabular M-step's pseudo-counts (Config.prior_mean)")
    ap.add_argument("--q-init", type=float, default=R.Hyper().q_init, help="initial Q and LSTDQ ridge target")
    ap.add_argument("--main-only", action="store_true", help="the five methods in the three worlds, no sweeps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "options_gridworld",
                    help="output folder (results/ is written only when named here)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    compile_cache.enable()  # reruns with the same shapes load their executables
    if args.episodes % args.episodes_per_iteration:
        ap.error("--episodes must be a multiple of --episodes-per-iteration")
    for need, name in ((8, "--sweep-options"), (3, "--sweep-em")):
        if need not in getattr(args, name[2:].replace("-", "_")):
            ap.error(f"{name} must include {need} (the reference of the claims)")
    for p in (0.1, 0.3, 0.5, 0.7, 0.9):
        if p not in args.sweep_prior:
            ap.error("--sweep-prior must include 0.1, 0.3, 0.5, 0.7 and 0.9 (the claims use them)")

    t_start = time.time()
    L = args.episodes // args.episodes_per_iteration
    hyper = R.Hyper(q_init=args.q_init)
    base = R.Config(n_options=args.options, em_iterations=args.em_iterations,
                    episodes=args.episodes_per_iteration, lstdq_iterations=args.lstdq_iterations,
                    prior_mean=args.prior_mean)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    seconds, main, optimum, drawn = {}, {}, {}, {}
    worlds = {w: gridworld.make(w) for w in WORLDS}

    for w, world in worlds.items():
        optimum[w] = float(gridworld.value_iteration(world.transition_matrix(), world.goal)[0][world.start])
        main[w] = {}
        t0 = time.time()
        curves = sg.learning_curves(world, methods=tuple(BASELINES.values()), n_seeds=args.seeds,
                                    n_episodes=args.episodes, n_explore=args.n_explore, seed=args.seed)
        seconds[f"{w}/baselines"] = time.time() - t0
        for name, m in BASELINES.items():
            main[w][name] = summarise(curves[m].steps, args.last, world.horizon)
            main[w][name]["subgoals"] = curves[m].subgoals
        for name, est in OURS.items():
            state, steps, _, sw, sec = run_ours(world, dataclasses.replace(base, estimator=est), hyper, keys, L)
            seconds[f"{w}/{name}"] = sec
            main[w][name] = summarise(steps, args.last, world.horizon, sw)
            if est == "lspi":
                model = R.model_for(world.n_states, base.n_options)
                p0 = jax.tree.map(lambda x: x[0], state.params)
                b = R.sample_episodes(jax.random.PRNGKey(args.seed + 1), world, model, p0, 8)
                i = int(np.argmin(np.asarray(b.steps)))  # the shortest of 8 sampled episodes
                drawn[w] = (world, np.asarray(b.index[i]), np.asarray(b.actions[i]), np.asarray(b.options[i]),
                            np.asarray(b.valid[i]), 0)
        print(f"{w:10s} optimum {optimum[w]:5.1f} | " + " | ".join(
            f"{n} {main[w][n]['auc']:.1f}/{main[w][n]['last']:.1f}" for n in main[w]), flush=True)

    world = worlds[SWEEP_WORLD]
    sweeps, same = {}, None
    if not args.main_only:
        sweeps, same = run_sweeps(args, world, base, hyper, keys, L, main[SWEEP_WORLD]["ours+LSPI"], seconds)

    claims = claims_of(main, sweeps, optimum, args.margin, args.last)
    seconds["total"] = time.time() - t_start
    summary = {
        "setting": {
            "worlds": WORLDS, "sweep_world": SWEEP_WORLD, "seeds": args.seeds, "episodes": args.episodes,
            "horizon": worlds[WORLDS[0]].horizon, "last": args.last, "margin": args.margin, "seed": args.seed,
            "ours": {"n_options": base.n_options, "em_iterations": base.em_iterations,
                     "episodes_per_iteration": base.episodes, "iterations": L,
                     "lstdq_iterations": base.lstdq_iterations, "q_sweeps": base.q_sweeps, "mstep": base.mstep,
                     "prior_mean": base.prior_mean, "value": "V(s) = η log Σ_a exp(Q(s,a)/η)"},
            "hyper": {k: float(v) for k, v in hyper._asdict().items()},
            "baselines": {"n_explore": args.n_explore, "max_options": 8, "qparams": "QParams() defaults",
                          "exploration": "epsilon"},
            "auc": "per seed mean steps to goal over all episodes",
            "prior_sweep_0.5_equals_main_run": same,
        },
        "optimum": optimum,
        "main": main,
        "sweeps": sweeps,
        "claims": claims,
        "seconds": seconds,
        "environment": store.environment_record(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    plot_fig34(args.out / "fig3_4.png", main, drawn, args.smooth)
    h = world.horizon
    if sweeps:
        plot_sweeps(args, sweeps, base, optimum, h)
    store.write_json(args.out / "summary.json", summary)
    text = readme(args, argv, summary)
    old = args.out / "README.md"
    if old.exists() and "<!-- notes -->" in old.read_text():
        text += "\n<!-- notes -->" + old.read_text().split("<!-- notes -->", 1)[1]
    store.atomic_write_bytes(old, text.encode())

    print()
    print_claims(claims, 66)
    print(f"{seconds['total']:.0f} s -> {args.out}")
    return summary


if __name__ == "__main__":
    main()
