"""Plan and execute runs: variants × sweep grid, grouped into compiled programs.

Points whose configs differ only in `hyperparameters.*` share one compiled
program (the numbers are vmapped); any other difference (options, samples per
iteration, algorithm, task) makes a new group, compiled once.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np

from hireps_jax.experiment import build, config, store
from hireps_jax.experiment.runner import compiled, run


@dataclasses.dataclass
class Point:
    label: str
    cfg: config.ExperimentConfig
    hp: dict[str, float]


@dataclasses.dataclass
class Group:
    cfg: config.ExperimentConfig
    points: list[Point]


def plan(cfg: config.ExperimentConfig, sweep: dict[str, list[Any]] | None = None, source="config"):
    """Groups of points for every variant × every combination of the sweep values."""
    sweep = sweep or {}
    groups: dict[str, Group] = {}
    for vlabel, vcfg in config.variants(cfg, source).items():
        base = vcfg.model_dump(exclude={"variants"})
        for combo in itertools.product(*sweep.values()):
            overrides = dict(zip(sweep, combo))
            pcfg = config.validate(base, overrides, source=source)
            suffix = " ".join(f"{k.split('.')[-1]}={v}" for k, v in overrides.items())
            label = f"{vlabel} {suffix}".strip() if cfg.variants or not suffix else suffix
            exp = build.experiment(pcfg)
            point = Point(label, pcfg, build.hyperparameters(pcfg, exp.learner))
            key = pcfg.static_key()
            groups.setdefault(key, Group(pcfg, [])).points.append(point)
    return list(groups.values())


def execute(
    groups: list[Group],
    seeds: int,
    out: Path | None,
    progress: bool = True,
    base: dict | None = None,
):
    """Run every group for `seeds` seeds (0..seeds-1); write and return the results.

    With `out`, each group checkpoints after every chunk and a rerun with the same
    `out` resumes where it stopped; finished groups are not run again.
    """
    t0 = time.time()
    record = {**store.environment_record(), "seeds": seeds, "status": "running", "groups": []}
    for i, group in enumerate(groups):
        record["groups"].append(
            {"dir": f"group_{i:03d}", "points": [{"label": p.label, "hp": p.hp} for p in group.points]}
        )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if base is not None:
            store.write_toml(out / "config.toml", base)
        store.write_json(out / "record.json", record)
    results = []
    for i, group in enumerate(groups):
        gdir = out / f"group_{i:03d}" if out is not None else None
        results.append(_run_group(group, seeds, gdir, progress))
    record["status"] = "complete"
    record["wall_time_s"] = time.time() - t0
    if out is not None:
        store.write_json(out / "record.json", record)
    return results, record


def _run_group(group: Group, seeds: int, gdir: Path | None, progress: bool):
    cfg = group.cfg
    seed_ids = np.arange(seeds)
    hp = {k: np.asarray([p.hp[k] for p in group.points], np.float32) for k in group.points[0].hp}
    labels = [p.label for p in group.points]
    exp = build.experiment(cfg)
    if gdir is not None and (gdir / "metrics.npz").exists():
        return store.read_npz(gdir / "metrics.npz")
    carry, start, done = None, 0, {}
    ckpt = gdir / "checkpoint.npz" if gdir is not None else None
    if ckpt is not None and ckpt.exists():
        template = compiled(exp).init(seed_ids, hp)
        start, carry, done = store.load_checkpoint(ckpt, template, seed_ids, hp)
    if gdir is not None:
        store.write_toml(gdir / "config.toml", cfg.model_dump(exclude={"variants"}))

    def checkpoint(t, carry_, metrics):
        if ckpt is not None:
            store.save_checkpoint(ckpt, t, carry_, _join(done, metrics), seed_ids, hp)

    if progress:
        print(f"[{', '.join(labels)}] {cfg.task.name} / {cfg.algorithm.name}: "
              f"{len(labels)} point(s) × {seeds} seeds × {cfg.iterations} iterations")
    metrics, _ = run(
        exp, seed_ids, hp, cfg.iterations, cfg.chunk, labels=labels, carry=carry,
        start=start, on_chunk=checkpoint, progress=progress,
    )
    metrics = _join(done, metrics)
    if gdir is not None:
        store.write_npz(gdir / "metrics.npz", metrics)
        ckpt.unlink(missing_ok=True)
    return metrics


def _join(done: dict, new: dict) -> dict:
    if not done:
        return new
    if not new:
        return done
    return {k: np.concatenate([done[k], new[k]], axis=2) for k in new}
