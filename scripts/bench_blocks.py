"""What running seeds in fixed-width blocks costs: learning iterations × seeds per
second of real configs at several block widths, against one vmapped block of all
seeds (the reference, in the same process).

The runner cuts the (sweep point, seed) pairs into blocks of a fixed width W and
runs every block through one compiled program, so a seed's numbers never depend
on the other seeds (`hireps_jax.experiment.runner`). W = 1 is the CPU default;
"all" is one block of every seed, the fastest layout for tiny problems but one
whose numbers change with the batch. Each row is timed after compilation, on a
second run of the same iterations (best of `--repeats`).

    .venv/bin/python scripts/bench_blocks.py                      # puddle, reaching, pendulum-inf
    .venv/bin/python scripts/bench_blocks.py --configs puddle --seeds 10 100 --blocks 1 8 all
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hireps_jax  # noqa: E402,F401  (sets the XLA flags before jax starts)
import jax  # noqa: E402
import numpy as np  # noqa: E402

from hireps_jax.experiment import build, config, runner, store  # noqa: E402

CONFIGS = {  # name -> (config file, variant, iterations timed)
    "puddle": ("puddle.toml", "HiREPS bounded (κ=0.9)", 20),
    "reaching": ("reaching.toml", None, 10),
    "pendulum-inf": ("pendulum_inf.toml", "5 sub-policies", 2),
}


def experiment(name, solver=None):
    cfg_file, variant, iterations = CONFIGS[name]
    cfg = config.load(ROOT / "configs" / cfg_file, {"algorithm.solver": solver} if solver else None)
    variants = config.variants(cfg)
    cfg = variants[variant] if variant else next(iter(variants.values()))
    exp = build.experiment(cfg)
    return exp, build.hyperparameters(cfg, exp.learner), iterations


def timed(exp, hp, seeds, iterations, block, repeats):
    def once():
        t0 = time.perf_counter()
        runner.run(exp, np.arange(seeds), hp, iterations, chunk=iterations, block=block)
        return time.perf_counter() - t0

    first = once()  # compiles
    return first, min(once() for _ in range(repeats))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument("--blocks", nargs="+", default=["1", "4", "all"], help="widths, or 'all'")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=None, help="default: per config")
    ap.add_argument("--solver", default=None, help="algorithm.solver (default: the config's)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_blocks.json")
    args = ap.parse_args(argv)
    device = jax.devices()[0]
    record = {**store.environment_record(), "rows": []}
    print(f"device: {device.platform} {device.device_kind} × {jax.local_device_count()}, "
          f"default block {runner.default_block()}")
    for name in args.configs:
        exp, hp, iterations = experiment(name, args.solver)
        iterations = args.iterations or iterations
        for seeds in args.seeds:
            if name == "pendulum-inf" and seeds > 10 and jax.default_backend() == "cpu":
                continue  # minutes per row on two cores
            ref_first, ref = timed(exp, hp, seeds, iterations, seeds, args.repeats)
            for b in args.blocks:
                width = seeds if b == "all" else int(b)
                first, sec = (ref_first, ref) if width == seeds else timed(
                    exp, hp, seeds, iterations, width, args.repeats)
                row = {"config": name, "solver": args.solver or "config", "seeds": seeds,
                       "block": b, "width": width,
                       "iterations": iterations, "seconds": sec, "first_s": first,
                       "iteration_seeds_per_s": iterations * seeds / sec,
                       "vs_one_block": ref / sec}
                record["rows"].append(row)
                print(f"{name:13s} {seeds:4d} seeds  block {b:>4s}: "
                      f"{row['iteration_seeds_per_s']:9.1f} it·seeds/s  ({sec:7.3f} s, compile+first "
                      f"{first:5.1f} s)  × {row['vs_one_block']:.2f} of one vmapped block", flush=True)
                store.write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
