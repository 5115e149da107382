"""PPO vs infinite-horizon HiREPS on the pendulum swing-up: env steps to reach eval rewards.

Reads PPO records of scripts/ppo_pendulum.py (--ppo, one or more; one seed
each; default results/ppo_pendulum.json and results/ppo_pendulum_seed*.json)
and a HiREPS run folder (--hireps, e.g. results/pendulum_options from
configs/pendulum_inf.toml), and writes a Markdown table (--out, atomically).

Both use the same evaluation: deterministic rollouts from hanging down for 100
decisions (5 s), `reward_eval` = mean reward per decision, `reward_eval_end` =
its mean over the last fifth; "upright" is reward_eval_end > --upright (400).
Env steps are training decisions (PPO: Brax's env step count; HiREPS: the
cumulative `samples` of the iterations so far) and control steps = decisions ×
d. Evaluation rollouts are not counted for either; the HiREPS rows "+ eval"
add its eval_contexts × max_steps decisions per iteration.

    .venv/bin/python scripts/compare_ppo_hireps.py   # -> docs/PPO_VS_HIREPS.md
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from hireps_jax.experiment import store  # noqa: E402


def first_index(values, threshold, strict=False):
    """Index of the first value >= threshold (> if strict), or None."""
    values = np.asarray(values, float)
    hit = values > threshold if strict else values >= threshold
    return int(np.argmax(hit)) if hit.any() else None


def run_config(run_dir: Path, group: str) -> dict:
    """The point's resolved config: its group's config.toml, else the run's (or the configs/ file it names)."""
    for path in (run_dir / group / "config.toml", run_dir / "config.toml"):
        cfg = tomllib.loads(path.read_text()) if path.exists() else {}
        name = cfg.get("config", cfg.get("sweep", {}).get("config"))
        if "algorithm" not in cfg and name is not None and (ROOT / "configs" / name).exists():
            cfg = tomllib.loads((ROOT / "configs" / name).read_text())
        if "algorithm" in cfg:
            return cfg
    raise SystemExit(f"{run_dir}: cannot find the run's config (eval_contexts, max_steps, d)")


def find_point(points: list[dict], variant: str, status: str) -> dict:
    exact = [p for p in points if p["label"] == variant]
    match = exact or [p for p in points if p["label"].startswith(variant + " ")]
    if len(match) != 1:
        labels = ", ".join(repr(p["label"]) for p in points)
        raise SystemExit(f"variant {variant!r}: {len(match)} matching finished points among "
                         f"[{labels}] (run status: {status})")
    return match[0]


def criteria(thresholds, upright):
    """(name, metric, threshold, strict) per column."""
    cols = [(f"reward_eval ≥ {t:g}", "reward_eval", t, False) for t in thresholds]
    return cols + [(f"reward_eval_end > {upright:g}", "reward_eval_end", upright, True)]


def fmt_steps(decisions, d):
    if decisions is None:
        return "not reached"
    return f"{decisions:,} ({decisions * d:,})"


def ppo_rows(records, cols):
    rows, finals = [], []
    for path, r in records:
        d = r["control_steps_per_decision"]
        seed = r["hyperparameters"]["seed"]
        cells = []
        for _, metric, t, strict in cols:
            i = first_index(r[metric], t, strict)
            cells.append(fmt_steps(None if i is None else r["env_steps"][i], d))
        rows.append([f"PPO seed {seed}", *cells])
        finals.append([
            f"PPO seed {seed}", f"{r['env_steps'][-1]:,} ({r['control_steps'][-1]:,})",
            f"{r['reward_eval'][-1]:.1f}", f"{r['reward_eval_end'][-1]:.1f}",
            f"{max(r['reward_eval']):.1f}",
            "yes" if r["reward_eval_end"][-1] > cols[-1][2] else "no",
        ])
    return rows, finals


def hireps_rows(point, cfg, cols, variant):
    m = point["metrics"]
    d = int(cfg.get("task", {}).get("d", 1))
    per_eval = int(cfg["eval_contexts"]) * int(cfg["algorithm"]["max_steps"])
    decisions = np.cumsum(np.asarray(m["samples"], np.int64), axis=1)  # (S, T) training decisions
    n_seeds, n_iter = decisions.shape
    with_eval = decisions + per_eval * np.arange(1, n_iter + 1)[None]
    rows = []
    for name, counts in (("", decisions), (" + eval", with_eval)):
        cells, mean_cells = [], []
        for _, metric, t, strict in cols:
            hits = [first_index(m[metric][s], t, strict) for s in range(n_seeds)]
            steps = [int(counts[s, i]) for s, i in enumerate(hits) if i is not None]
            if steps:
                med = int(np.median(steps))
                cells.append(f"{med:,} ({med * d:,}) [{min(steps):,}–{max(steps):,}], "
                             f"{len(steps)}/{n_seeds} seeds")
            else:
                cells.append(f"not reached, 0/{n_seeds} seeds")
            i = first_index(np.mean(m[metric], axis=0), t, strict)
            mean_cells.append(fmt_steps(None if i is None else int(np.mean(counts[:, i])), d))
        rows.append([f"HiREPS {variant}{name}: median [range] over seeds", *cells])
        rows.append([f"HiREPS {variant}{name}: seed-mean curve", *mean_cells])
    ev, end = np.asarray(m["reward_eval"]), np.asarray(m["reward_eval_end"])
    total = int(np.mean(decisions[:, -1]))
    upright = np.mean(end[:, -1] > cols[-1][2])
    final = [
        f"HiREPS {variant} (mean ± std over {n_seeds} seeds)", f"{total:,} ({total * d:,})",
        f"{ev[:, -1].mean():.1f} ± {ev[:, -1].std():.1f}", f"{end[:, -1].mean():.1f} ± {end[:, -1].std():.1f}",
        f"{ev.mean(axis=0).max():.1f}", f"{upright:.0%} of seeds",
    ]
    info = {"d": d, "seeds": n_seeds, "iterations": n_iter, "per_eval": per_eval,
            "samples_mean": float(np.mean(m["samples"])), "rollouts": cfg.get("samples_per_iteration")}
    return rows, final, info


def table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def machine(env: dict) -> str:
    host, dev = env.get("host", {}), env.get("device", {})
    return f"{host.get('cpu', '?')} ({host.get('cpus', '?')} CPUs), jax on {dev.get('platform', '?')}"


def differences(records, rel) -> list[str]:
    """Lines naming the hyperparameters in which later PPO records differ from the first."""
    first = records[0][1]["hyperparameters"]
    out = []
    for path, r in records[1:]:
        diff = {k: v for k, v in r["hyperparameters"].items() if k != "seed" and first.get(k) != v}
        if diff:
            out.append(f"`{rel(path)}` differs in: " + ", ".join(f"{k} {v}" for k, v in diff.items()) + ".")
    return ["", *out] if out else []


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ppo", type=Path, nargs="+",
                   default=[ROOT / "results/ppo_pendulum.json",
                            *sorted((ROOT / "results").glob("ppo_pendulum_seed*.json"))],
                   help="PPO records (default: results/ppo_pendulum.json and results/ppo_pendulum_seed*.json)")
    p.add_argument("--hireps", type=Path, default=ROOT / "results/pendulum_options")
    p.add_argument("--variant", default="5 sub-policies", help="HiREPS point label")
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 200.0],
                   help="reward_eval values (per decision) to reach")
    p.add_argument("--upright", type=float, default=400.0, help="reward_eval_end criterion")
    p.add_argument("--out", type=Path, default=ROOT / "docs/PPO_VS_HIREPS.md")
    args = p.parse_args(argv)

    records = [(path, json.loads(path.read_text())) for path in args.ppo]
    hrec = store.load_run_record(args.hireps)
    point = find_point(store.load_run(args.hireps), args.variant, hrec.get("status", "?"))
    cfg = run_config(args.hireps, point["group"])
    cols = criteria(args.thresholds, args.upright)

    p_rows, p_final = ppo_rows(records, cols)
    h_rows, h_final, info = hireps_rows(point, cfg, cols, args.variant)
    d_ppo = {r["control_steps_per_decision"] for _, r in records}
    if d_ppo != {info["d"]}:
        print(f"warning: control steps per decision differ: PPO {sorted(d_ppo)}, HiREPS {info['d']}")

    def rel(path):
        path = Path(path).resolve()
        return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)

    status = hrec.get("status", "?")
    lines = [
        "# PPO vs HiREPS on the pendulum swing-up",
        "",
        (f"Generated by `scripts/compare_ppo_hireps.py` (commit {store.git_commit()}) from "
         + ", ".join(f"`{rel(path)}`" for path, _ in records)
         + f" and `{rel(args.hireps)}` (variant '{args.variant}', run status: {status})."),
        "",
        ("Evaluation (both): deterministic rollouts from hanging down, 100 decisions (5 s) without "
         "resets; `reward_eval` = mean reward per decision, `reward_eval_end` = mean over the last "
         f"fifth. Hanging still scores about -1070 per decision, upright +500. d = {info['d']} "
         f"control steps ({1000 / records[0][1]['control_hz']:g} ms) per decision."),
        "",
        ("Env steps: training decisions, with control steps (= decisions × d) in parentheses. "
         "Evaluation rollouts are not counted, except in the HiREPS '+ eval' rows "
         f"({info['per_eval']:,} decisions per iteration). HiREPS decisions after iteration t are the "
         f"cumulative `samples` ({info['rollouts']} rollouts per iteration, "
         f"{info['samples_mean']:.0f} decisions on average); PPO is evaluated every "
         f"{records[0][1]['env_steps'][1]:,} decisions, so its counts are upper bounds at that "
         "resolution. 'First reach' is the first evaluation at or above the value; it need not last."),
        "",
        "## Env steps to first reach",
        "",
        table(["run", *(c[0] for c in cols)], p_rows + h_rows),
        "",
        "## Final values (last evaluation)",
        "",
        table(["run", "training decisions (control steps)", "reward_eval", "reward_eval_end",
               "best reward_eval (HiREPS: of the seed mean)", f"upright (end > {args.upright:g})"],
              p_final + [h_final]),
        "",
        "## Runs",
        "",
        table(["run", "seeds", "machine", "commit", "wall time"],
              [[f"PPO seed {r['hyperparameters']['seed']} (`{rel(path)}`)", r["hyperparameters"]["seed"],
                machine(r["environment"]), r["environment"].get("commit", "?"),
                f"{r['wall_time_s']:.0f} s" if r.get("wall_time_s") else "incomplete"]
               for path, r in records]
              + [[f"HiREPS (`{rel(args.hireps)}`)", f"{info['seeds']} ({info['iterations']} iterations)",
                  machine(hrec), hrec.get("commit", "?"),
                  f"{hrec['wall_time_s']:.0f} s (all variants)" if hrec.get("wall_time_s") else status]]),
        "",
        "PPO hyperparameters: " + ", ".join(
            f"{k} {v}" for k, v in records[0][1]["hyperparameters"].items() if k != "seed") + ".",
        *differences(records, rel),
        "",
    ]
    text = "\n".join(lines)
    store.atomic_write_bytes(args.out, text.encode())
    print(text)
    return text


if __name__ == "__main__":
    main()
