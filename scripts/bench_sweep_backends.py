"""Sweep wall time of the ray backend (a local Ray cluster of `--workers` worker
processes) against the local backend (the groups one after another in this
process), in the same process, on the same sweep, each into a fresh run folder.

The default sweep is configs/bimodal.toml's three variants × a grid over
`samples_per_iteration` (default 10, 20: four compiled groups, the two HiREPS
variants differing only in κ share one), `--seeds` seeds,
`--iterations` iterations: CPU-bound work, so on the 2-core CPU two workers can at
best halve the time, less the cluster's start-up (timed apart) and the two
processes' contention for the cores and memory bandwidth. The metrics of both
backends are compared bit for bit (`np.array_equal`, every metric, every group).

    .venv/bin/python scripts/bench_sweep_backends.py                 # docs/bench/cpu_ray.json
    .venv/bin/python scripts/bench_sweep_backends.py --seeds 10 --iterations 10 --out /tmp/r.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import ray  # noqa: E402

from hireps_jax.experiment import config, distributed, store, sweep  # noqa: E402


def timed_sweep(path: Path, grid: dict, seeds: int, iterations: int, out: Path, **backend):
    cfg = config.load(path, {"iterations": iterations})
    groups = sweep.plan(cfg, grid, source=str(path))
    t0 = time.perf_counter()
    results, record = sweep.execute(groups, seeds, out, progress=False, base=tomllib.loads(path.read_text()),
                                    say=lambda _: None, **backend)
    return time.perf_counter() - t0, results, record


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "bimodal.toml")
    ap.add_argument("--samples", type=int, nargs="+", default=[10, 20],
                    help="the grid over samples_per_iteration (one compiled group per value and variant)")
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "cpu_ray.json")
    args = ap.parse_args(argv)
    grid = {"samples_per_iteration": args.samples}

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        local_s, local, _ = timed_sweep(args.config, grid, args.seeds, args.iterations, tmp / "local")
        t0 = time.perf_counter()
        distributed.init(num_cpus=args.workers)
        start_s = time.perf_counter() - t0
        try:
            ray_s, remote, record = timed_sweep(args.config, grid, args.seeds, args.iterations, tmp / "ray",
                                                backend="ray")
        finally:
            ray.shutdown()
    same = all(np.array_equal(a[k], b[k]) for a, b in zip(local, remote) for k in a)
    groups = len(record["groups"])
    print(f"{args.config.name}: {groups} groups × {args.seeds} seeds × {args.iterations} iterations, "
          f"host {store.cpu_model()}, {os.cpu_count()} CPUs")
    print(f"local backend            {local_s:8.1f} s")
    print(f"ray, {args.workers} workers           {ray_s:8.1f} s   speed-up {local_s / ray_s:.2f}×")
    print(f"ray cluster start-up     {start_s:8.1f} s   (with it: {local_s / (ray_s + start_s):.2f}×)")
    print(f"metrics bit-identical: {same}")
    result = {
        **store.environment_record(),
        "config": str(args.config.relative_to(ROOT)) if args.config.is_relative_to(ROOT) else str(args.config),
        "grid": grid, "groups": groups, "seeds": args.seeds, "iterations": args.iterations,
        "workers": args.workers, "local_s": local_s, "ray_s": ray_s, "ray_start_s": start_s,
        "speedup": local_s / ray_s, "speedup_with_start": local_s / (ray_s + start_s),
        "bit_identical": same,
    }
    store.write_json(args.out, result)
    print(f"wrote {args.out}")
    if not same:
        raise SystemExit("the backends' metrics differ")


if __name__ == "__main__":
    main()
