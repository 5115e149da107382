"""Table of an active-reward-learning run folder (default results/arl_fivelink): per
variant, the true reward of the mean policy and the ratings asked so far: the mean over
seeds and its 95 % interval (Student t), at given iterations. A run without a reward
model (setting episodic, e.g. configs/fivelink_reps.toml: every sample rated) counts
samples_per_iteration ratings per iteration.

    .venv/bin/python scripts/summarise_arl.py
    .venv/bin/python scripts/summarise_arl.py runs/arl --at 10 50 100
    .venv/bin/python scripts/summarise_arl.py runs/fivelink_reps_sweep
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hireps_jax.experiment import store  # noqa: E402
from hireps_jax.experiment.verdicts import mean_diff  # noqa: E402


def ci(x: np.ndarray) -> str:
    e = mean_diff(x)
    return f"{e.value:7.1f} [{e.lo:6.1f}, {e.hi:6.1f}]"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", type=Path, default=ROOT / "results" / "arl_fivelink")
    ap.add_argument("--at", type=int, nargs="+", default=[20, 50, 100], help="iterations (1-based)")
    args = ap.parse_args(argv)
    rec = store.load_run_record(args.run)
    dev = rec["device"]
    print(f"{args.run}: {rec['seeds']} seeds, {dev['platform']} {dev['kind']}, host {rec['host']['cpu']}, "
          f"recorded commit {rec['commit']}, jax {rec['versions']['jax']}, {rec['wall_time_s']:.0f} s")
    width = max([10] + [len(p["label"]) for g in rec["groups"] for p in g["points"]])
    print(f"{'variant':{width}s} {'iteration':>9s} {'reward of the mean policy':>31s} {'ratings so far':>30s}")
    for g in rec["groups"]:
        if not (args.run / g["dir"] / "metrics.npz").exists():
            print(f"{g['dir']} [{', '.join(p['label'] for p in g['points'])}]: {g['status']}"
                  + (f": {g['error']}" if g.get("error") else ""))
            continue
        m = store.read_npz(args.run / g["dir"] / "metrics.npz")
        per_iteration = g["identity"]["config"]["samples_per_iteration"]
        for p, point in enumerate(g["points"]):
            r = np.asarray(m["reward_eval"][p])
            q = (np.asarray(m["queries"][p]) if "queries" in m
                 else np.cumsum(np.full(r.shape, float(per_iteration)), axis=1))
            for t in args.at:
                if t <= r.shape[1]:
                    print(f"{point['label']:{width}s} {t:9d} {ci(r[:, t - 1]):>31s} {ci(q[:, t - 1]):>30s}")


if __name__ == "__main__":
    main()
