"""Scaling over the GPUs of one host: learning iterations × seeds per second of the
puddle world (HiREPS with 2 options, and REPS) at 1,000, 10,000 and 100,000 seeds and
of the infinite-horizon pendulum (5 sub-policies) at 100 and 1,000 seeds, 100
iterations, on 1, 2, 4 and 8 devices, against one device in the same call.

Each device count runs in its own worker process that sees only the first d devices
(`CUDA_VISIBLE_DEVICES`; on a CPU, d forced host devices, a smoke test of the
machinery, not a speed figure). The runner deals its blocks of (sweep point, seed)
pairs out to those devices in turn, one executable per device
(`hireps_jax.experiment.runner`), so compilation grows with d. Per row: the first run
(compilation + run) and a second, timed run; compile ≈ first − second. Efficiency =
rate(d) / (d · rate(1)). Blocks: `--block share` (default) gives each device its
share of the seeds in one call (⌈seeds / d⌉ pairs), the fastest layout for large
sweeps; an integer fixes the width (then every device count gives bit-identical
numbers, and the worker checks the metrics' checksum against one device's).

    python scripts/bench_scaling.py --out docs/bench/gpu_scaling_h100x8.json   # all rows, 1-8 GPUs
    python scripts/bench_scaling.py --cpu --devices 1 2 --quick                 # smoke test on the CPU
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ROWS = {  # name -> (config, variant, seed counts)
    "puddle-hireps": ("puddle.toml", "HiREPS bounded (κ=0.9)", (1000, 10000, 100000)),
    "puddle-reps": ("puddle.toml", "REPS", (1000, 10000, 100000)),
    "pendulum-inf": ("pendulum_inf.toml", "5 sub-policies", (100, 1000)),
}
QUICK = {"puddle-hireps": (20,), "puddle-reps": (20,), "pendulum-inf": (4,)}


def worker(args):
    """Run every row on the devices this process sees; one JSON line per row."""
    import hireps_jax  # noqa: F401  (sets the XLA flags before jax starts)
    import jax
    import numpy as np

    from hireps_jax.experiment import build, config, runner

    d = jax.local_device_count()
    for name in args.rows:
        cfg_file, variant, counts = ROWS[name]
        cfg = config.variants(config.load(ROOT / "configs" / cfg_file))[variant]
        exp = build.experiment(cfg)
        hp = build.hyperparameters(cfg, exp.learner)
        iterations = args.iterations if not args.quick else min(args.iterations, 3)
        for seeds in (QUICK[name] if args.quick else counts):
            block = -(-seeds // d) if args.block == "share" else int(args.block)

            def once():
                t0 = time.perf_counter()
                m, _ = runner.run(exp, np.arange(seeds), hp, iterations, chunk=iterations, block=block)
                return time.perf_counter() - t0, m

            first, _ = once()
            sec, m = once()
            checksum = float(np.sum(np.asarray(m["reward_eval"], np.float64)))
            print(json.dumps({"row": name, "seeds": seeds, "devices": d, "block": block,
                              "iterations": iterations, "first_s": first, "seconds": sec,
                              "compile_s": max(first - sec, 0.0),
                              "iteration_seeds_per_s": iterations * seeds / sec,
                              "reward_eval_sum": checksum}), flush=True)


def spawn(args, d: int) -> list[dict]:
    env = dict(os.environ)
    if args.cpu:
        env["JAX_PLATFORMS"] = "cpu"
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={d}"
    else:
        env["CUDA_VISIBLE_DEVICES"] = ",".join(str(i) for i in range(d))
    cmd = [sys.executable, __file__, "--worker", "--rows", *args.rows, "--iterations", str(args.iterations),
           "--block", args.block] + (["--quick"] if args.quick else [])
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"the worker on {d} device(s) failed:\n{proc.stderr[-4000:]}")
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    ap.add_argument("--devices", type=int, nargs="+", default=None,
                    help="device counts (default 1, 2, 4, 8 up to the GPUs present)")
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--block", default="share", help="'share' (⌈seeds / devices⌉) or a width")
    ap.add_argument("--quick", action="store_true", help="tiny rows, 3 iterations (a smoke test)")
    ap.add_argument("--cpu", action="store_true", help="forced host devices instead of GPUs")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_scaling.json")
    args = ap.parse_args(argv)
    if args.block != "share" and not args.block.isdigit():
        ap.error(f"--block must be 'share' or a positive integer, got {args.block!r}")
    if args.worker:
        return worker(args)

    import jax

    from hireps_jax.experiment import store

    if args.cpu:
        card, present = "cpu (forced host devices)", max(args.devices or [2])
    else:
        gpus = [dv for dv in jax.devices() if dv.platform == "gpu"]
        if not gpus:
            sys.exit("no GPU is present: run with --cpu for a smoke test on forced host devices")
        card, present = gpus[0].device_kind, len(gpus)
    counts = args.devices or [d for d in (1, 2, 4, 8) if d <= present]
    if 1 not in counts:
        counts = [1] + counts  # the reference
    rows, ref = [], {}
    print(f"{card} × {present}; device counts {counts}, {args.iterations} iterations, block {args.block}")
    for d in counts:
        for r in spawn(args, d):
            key = (r["row"], r["seeds"])
            if d == 1:
                ref[key] = r
            base = ref[key]
            r["efficiency"] = r["iteration_seeds_per_s"] / (d * base["iteration_seeds_per_s"])
            r["speedup"] = r["iteration_seeds_per_s"] / base["iteration_seeds_per_s"]
            if args.block != "share":
                r["same_numbers_as_one_device"] = r["reward_eval_sum"] == base["reward_eval_sum"]
            rows.append(r)
            print(f"{r['row']:14s} {r['seeds']:7d} seeds  {d} device(s): {r['iteration_seeds_per_s']:11.4g} "
                  f"it·seeds/s ({r['seconds']:7.2f} s, compile {r['compile_s']:5.1f} s)  speed-up "
                  f"{r['speedup']:5.2f}×  efficiency {r['efficiency']:5.1%}", flush=True)
    record = {**store.environment_record(), "card": card, "devices_present": present,
              "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "rows": rows}
    store.write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
