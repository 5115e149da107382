"""How many distinct outcomes an active-reward-learning run has rated: runs the named
variants of an `arl` config for a few iterations (programmatic API, CPU is enough) and
counts, per seed, the ratings the reward model holds and the distinct outcomes among
them (rounded to 1e-6). Written for the diagnosis of PI without sparse sampling in
docs/RESULTS.md (arl-fivelink): its run for the diagnosis is results/arl_rated_outcomes.json,
which scripts/reproduce.py reads (default output: runs/arl_rated_outcomes.json).

    .venv/bin/python scripts/arl_rated_outcomes.py --out results/arl_rated_outcomes.json
    .venv/bin/python scripts/arl_rated_outcomes.py --config configs/arl_fivelink_pi.toml \\
        --variants "λ=1.1" "unconstrained" --seeds 4 --iterations 4 --out /tmp/rated.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from hireps_jax import compile_cache  # noqa: E402
from hireps_jax.experiment import config, runner, store, sweep  # noqa: E402


def rated(carry, seed: int) -> np.ndarray:
    """The rated outcomes [n, d] the reward model of one seed holds."""
    data = carry.reward.data
    return np.asarray(data.x)[0, seed][np.asarray(data.mask)[0, seed].astype(bool)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "arl_fivelink_pi.toml")
    ap.add_argument("--variants", nargs="+", default=["λ=1.1", "λ=1.1, not sparse"])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "arl_rated_outcomes.json",
                    help="output file (results/ is written only when named here)")
    args = ap.parse_args(argv)
    compile_cache.enable()  # reruns with the same shapes load their executables
    cfg = config.load(args.config, {"iterations": args.iterations})
    points = {p.label: (g, p) for g in sweep.plan(cfg, source=str(args.config)) for p in g.points}
    unknown = [v for v in args.variants if v not in points]
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}; {args.config} has {sorted(points)}")
    out = {"config": str(args.config.relative_to(ROOT)) if args.config.is_relative_to(ROOT) else str(args.config),
           "seeds": args.seeds, "iterations": args.iterations, **store.environment_record(), "variants": {}}
    for name in args.variants:
        group, point = points[name]
        _, carry = runner.run(group.experiment, np.arange(args.seeds), point.hp, args.iterations,
                              chunk=args.iterations)
        counts = [(len(x), len(np.unique(np.round(x, 6), axis=0))) for x in
                  (rated(carry, s) for s in range(args.seeds))]
        out["variants"][name] = {"ratings": [c[0] for c in counts], "distinct": [c[1] for c in counts]}
        print(f"{name}: ratings per seed {[c[0] for c in counts]}, distinct outcomes {[c[1] for c in counts]}")
    store.write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
