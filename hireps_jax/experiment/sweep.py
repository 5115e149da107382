"""Plan and execute runs: variants × sweep grid, grouped into compiled programs,
each group bound to the run folder that holds its results.

Points whose configs differ only in `hyperparameters.*` share one compiled
program (the numbers are vmapped); any other difference (options, samples per
iteration, algorithm, task) makes a new group, compiled once.

A group's *identity* is everything that determines its numbers: the resolved
config (all static values, the iterations), every point's label and
hyperparameter values, the seeds, the block width, the device kind (on a CPU
the processor model), float and matmul precision, XLA_FLAGS and the versions of
the numerical packages. A run folder is reused or
resumed only when every group's identity equals the stored one; otherwise
`execute` refuses with the differing keys (choose another folder, or
overwrite). The chunk size is not part of it: it never changes the numbers, and
neither does the backend: `local` runs the groups one after another in this
process, `ray` (hireps_jax.experiment.distributed) as tasks on a Ray cluster.

A group that fails for a numerical reason (`GROUP_ERRORS`: a diverging solver,
non-finite physics, rewards or reward model) is recorded as failed with its
error and the other groups still run; `execute` then raises the first one's
error class with every failed group's labels and message.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import shutil
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from hireps_jax.experiment import build, config, store
from hireps_jax.experiment.runner import (
    PhysicsError, RewardModelError, SolverError, TaskError, clipping_warnings, default_block, run,
)

# a group's own numerical failure: recorded, and the other groups go on
GROUP_ERRORS = (SolverError, PhysicsError, TaskError, RewardModelError)
BACKENDS = ("local", "ray")


@dataclasses.dataclass
class Point:
    label: str
    cfg: config.ExperimentConfig
    hp: dict[str, float]


@dataclasses.dataclass
class Group:
    cfg: config.ExperimentConfig
    points: list[Point]
    experiment: Any  # built once for the group: its points differ only in traced values


def plan(cfg: config.ExperimentConfig, sweep: dict[str, list[Any]] | None = None, source="config"):
    """Groups of points for every variant × every combination of the sweep values. A point
    is labelled by its variant's name (with each value the name states corrected to the
    point's own, `config.relabel`: "κ=0.9" becomes "κ=1.5" under an override or a sweep of
    κ) and its sweep values."""
    sweep = sweep or {}
    groups: dict[str, Group] = {}
    for vlabel, vcfg in config.variants(cfg, source).items():
        base = vcfg.model_dump(exclude={"variants"})
        for combo in itertools.product(*sweep.values()):
            overrides = dict(zip(sweep, combo))
            pcfg = config.validate(base, overrides, source=source)
            pcfg._kept = {k: v for k, v in vcfg._kept.items() if k not in overrides}  # a sweep wins
            suffix = " ".join(f"{k.split('.')[-1]}={v}" for k, v in overrides.items())
            name = config.relabel(vlabel, pcfg)
            label = f"{name} {suffix}".strip() if cfg.variants or not suffix else suffix
            key = pcfg.static_key()
            if key not in groups:
                groups[key] = Group(pcfg, [], build.experiment(pcfg))
            group = groups[key]
            group.points.append(Point(label, pcfg, build.hyperparameters(pcfg, group.experiment.learner)))
    return list(groups.values())


def identity(group: Group, seeds: int, block: int) -> dict:
    """What determines a group's numbers (compared before reuse or resume)."""
    device = jax.devices()[0]
    kind = store.cpu_model() if device.platform == "cpu" else device.device_kind
    static = group.cfg.model_dump(exclude={"variants", "hyperparameters", "name", "description",
                                           "chunk", "seeds"})
    return store.jsonable({
        "config": static,
        "points": [{"label": p.label, "hp": p.hp} for p in group.points],
        "seeds": list(range(seeds)),
        "block": block,
        "device": f"{device.platform} {kind}",
        "x64": bool(jax.config.jax_enable_x64),
        "matmul_precision": str(jax.config.jax_default_matmul_precision),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "versions": store.package_versions(),
    })


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run; `message` says where it stopped and how to resume."""

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


def execute(
    groups: list[Group],
    seeds: int,
    out: Path | None,
    progress: bool = True,
    base: dict | None = None,
    overwrite: bool = False,
    block: int | None = None,
    say: Callable[[str], None] = print,
    backend: str = "local",
    address: str | None = None,
    seeds_per_task: int | None = None,
):
    """Run every group for `seeds` seeds (0..seeds-1); write and return the results.

    With `out`, each group checkpoints after every chunk and a rerun of the same
    run into the same `out` reuses finished groups and resumes the others; a
    folder that holds another run is refused (RunFolderError) unless
    `overwrite`. The record says running / complete / interrupted / failed, per
    group too; its wall time sums over invocations. `backend = "ray"` runs the
    groups (split into tasks of `seeds_per_task` seeds) on the Ray cluster at
    `address` (None: a local one on this machine's cores), with the same numbers.
    `base` (the config as given, with its overrides) is written to `out/config.toml` with
    `seeds` = the seeds run, so that running that file into `out` again reuses the run.
    A point whose actions were mostly clipped to the default box of a task that sets none is
    said (`say`) as a warning (`runner.clipping_warnings`).
    """
    if seeds < 1:
        raise ValueError(f"seeds must be at least 1 (got {seeds})")
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r} is not one of {', '.join(BACKENDS)}")
    if backend == "local" and (address is not None or seeds_per_task is not None):
        raise ValueError("--address and --seeds-per-task need --backend ray")
    block = block or default_block()
    ids = [identity(g, seeds, block) for g in groups]
    record = {**store.environment_record(), "seeds": seeds, "block": block, "status": "running",
              "groups": [], "invocations": []}
    for i, (group, ident) in enumerate(zip(groups, ids)):
        record["groups"].append({"dir": f"group_{i:03d}", "status": "pending",
                                 "points": [{"label": p.label, "hp": p.hp} for p in group.points],
                                 "identity": ident})
    if out is not None:
        out = Path(out)
        previous = _claim(out, ids, overwrite)
        if previous is not None:
            record["invocations"] = previous.get("invocations", [])
    t0 = time.time()
    record["invocations"].append({"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                  "commit": record["commit"]})

    def save(status, **extra):
        record.update(status=status, **extra)
        record["invocations"][-1].update(status=status, wall_time_s=time.time() - t0)
        record["wall_time_s"] = sum(x.get("wall_time_s", 0.0) for x in record["invocations"])
        if out is not None:
            store.write_json(out / "record.json", store.jsonable(record))

    save("running")  # the record first: a folder with it is recognisably a run folder
    if out is not None and base is not None:  # with the seed count that runs (e.g. --seeds)
        store.write_toml(out / "config.toml", {**base, "seeds": seeds})
    try:
        if backend == "local":
            results, failures = _run_local(groups, ids, seeds, block, out, progress, say, record, save)
        else:
            from hireps_jax.experiment import distributed

            results, failures = distributed.run_groups(
                groups, ids, seeds, block, out, progress, say, record, save,
                address=address, seeds_per_task=seeds_per_task)
    except KeyboardInterrupt:
        for g, group in zip(record["groups"], groups):  # what is on disk, whenever Ctrl-C came
            if g["status"] in ("running", "queued") and out is not None:
                g["iterations_done"] = stored_iterations(out / g["dir"], group.cfg.iterations)
                if g["iterations_done"] == group.cfg.iterations:
                    g["status"] = "complete"
        running = [g for g in record["groups"] if g["status"] == "running"]
        at = ", ".join(f"iteration {g['iterations_done']} of {g['dir']}" for g in running) or "start-up"
        save("interrupted", interrupted_at=at)
        raise Interrupted(f"interrupted at {at}; rerun the same command to resume") from None
    except Exception as err:
        save("failed", error=f"{type(err).__name__}: {err}")
        raise
    for group, metrics in zip(groups, results):
        if metrics is not None:
            for message in clipping_warnings(metrics, getattr(group.experiment, "task", None),
                                             [p.label for p in group.points], group.cfg.task.name):
                say(f"warning: {message}")
    if failures:
        message = failure_report(record, failures)
        save("failed", error=message, failed=[record["groups"][i]["dir"] for i, _ in failures])
        first = failures[0][1]
        raise type(first)(message) from first
    save("complete")
    return results, record


def stored_iterations(gdir: Path, iterations: int) -> int:
    """Iterations a group's folder holds: its checkpoint's, or the least over its seed
    parts (the ray backend; a finished part counts `iterations`)."""
    if (gdir / "metrics.npz").exists():
        return iterations
    parts = sorted(gdir.glob("seeds_*"))
    if not parts:
        return store.checkpoint_start(gdir / "checkpoint.npz")
    return min(iterations if (p / "metrics.npz").exists() else store.checkpoint_start(p / "checkpoint.npz")
               for p in parts)


def failure_report(record: dict, failures: list) -> str:
    """One line naming every failed group, its labels and its error."""
    parts = []
    for i, err in failures:
        g = record["groups"][i]
        labels = ", ".join(p["label"] for p in g["points"])
        parts.append(f"{g['dir']} [{labels}]: {type(err).__name__}: {err}")
    rest = " (the others are complete)" if len(failures) < len(record["groups"]) else ""
    return f"{len(failures)} of {len(record['groups'])} group(s) failed{rest}: " + "; ".join(parts)


def _run_local(groups, ids, seeds, block, out, progress, say, record, save):
    """The groups one after another in this process: (results, [(index, error)])."""
    results, failures = [], []
    for i, group in enumerate(groups):
        gdir = out / f"group_{i:03d}" if out is not None else None
        where = f"group {i + 1}/{len(groups)}"
        try:
            results.append(_run_group(group, ids[i], np.arange(seeds), block, gdir, progress, where,
                                      say, record["groups"][i], lambda: save("running")))
        except GROUP_ERRORS as err:
            record_failure(record, failures, i, err, say, gdir.name if gdir is not None else where)
            save("running")
            results.append(None)
    return results, failures


def _claim(out: Path, ids: list[dict], overwrite: bool) -> dict | None:
    """Check that `out` is free or holds this very run; returns its old record."""
    if out.exists() and not out.is_dir():
        raise store.RunFolderError(f"{out} is a file; choose a folder with --out")
    if not out.exists() or not any(out.iterdir()):
        return None
    record_path = out / "record.json"
    only_run_files = all(_is_run_file(x) for x in out.iterdir())
    if not record_path.exists() and not (only_run_files and not _has_results(out)):
        raise store.RunFolderError(
            f"{out} is not empty and not a run folder (no record.json); choose another --out"
            + (" (--overwrite only replaces run folders)" if overwrite else "")
        )
    if overwrite or not _has_results(out):  # nothing computed there yet: nothing to lose
        _clear(out)
        return None
    try:
        old = store.load_run_record(out)
    except ValueError as err:
        raise store.RunFolderError(f"{record_path}: unreadable ({err}); use --overwrite") from None
    stored = [g.get("identity") for g in old.get("groups", [])]
    diff = _run_differences(stored, ids)
    if diff:
        shown = "\n  ".join(diff[:12] + ([f"... and {len(diff) - 12} more"] if len(diff) > 12 else []))
        raise store.RunFolderError(
            f"{out} holds results of a different run (stored → this run):\n  {shown}\n"
            f"Use --out to write elsewhere, or --overwrite to replace {out}."
        )
    return old


def _run_differences(stored: list, now: list[dict]) -> list[str]:
    if len(stored) != len(now):
        labels = lambda ids: [p["label"] for i in ids if i for p in i["points"]]  # noqa: E731
        return [f"groups: {len(stored)} → {len(now)} (points {labels(stored)} → {labels(now)})"]
    out = []
    for i, (a, b) in enumerate(zip(stored, now)):
        if a is None:
            out.append(f"group_{i:03d}: written without an identity (older version)")
        else:
            out += [f"group_{i:03d}: {d}" for d in store.differences(a, b)]
    return out


RUN_FILES = ("record.json", "config.toml", "learning_curves.png")
KEPT_FILES = ("ratings.sqlite",)  # a person's ratings (hireps rate): belong to the folder, never cleared


def _has_results(out: Path) -> bool:
    """Metrics or checkpoints of a group, or of a seed part of one (the ray backend)."""
    return any(any(out.glob(f"group_*/{part}{name}.npz")) for part in ("", "seeds_*/")
               for name in ("metrics", "checkpoint"))


def _is_run_file(path: Path, names=RUN_FILES + KEPT_FILES) -> bool:
    name = path.name.lstrip(".")  # temporary files of an interrupted write start with "."
    return (path.is_dir() and path.name.startswith("group_")) or any(
        name == f or name.startswith((f + ".", f + "-")) for f in names)


def _clear(out: Path) -> None:
    """Remove what a run writes into `out` (nothing else)."""
    for path in out.iterdir():
        if path.is_dir() and path.name.startswith("group_"):
            shutil.rmtree(path)
        elif _is_run_file(path, RUN_FILES):
            path.unlink()


def _run_group(group: Group, ident: dict, seed_ids, block: int, gdir: Path | None,
               progress: bool, where: str, say, status: dict, save_record: Callable[[], None]):
    """Run (or reuse, or resume) one group for `seed_ids` in `gdir`: its metrics (P, S, T)."""
    cfg = group.cfg
    seeds = len(seed_ids)
    hp = {k: np.asarray([p.hp[k] for p in group.points], np.float32) for k in group.points[0].hp}
    labels = [p.label for p in group.points]
    exp = group.experiment
    name = gdir.name if gdir is not None else where
    stored = reuse_stored(gdir, status, cfg.iterations, say if progress else lambda _: None, labels)
    if stored is not None:
        return stored
    carry, start, done = None, 0, {}
    ckpt = gdir / "checkpoint.npz" if gdir is not None else None
    if ckpt is not None and ckpt.exists():
        one = jax.eval_shape(lambda: exp.init(0, group.points[0].hp))
        start, carry, done = store.load_checkpoint(ckpt, jax.tree.structure(one), ident)
    if gdir is not None:
        write_group_files(gdir, cfg, ident)
    status.update(status="running", iterations_done=start)
    if progress:
        head = f"resumes at iteration {start}" if start else "starts"
        say(f"{name} [{', '.join(labels)}] {head}: {cfg.task.name} / {cfg.algorithm.name}, "
            f"{len(labels)} point(s) × {seeds} seeds × {cfg.iterations} iterations")

    def checkpoint(t, carry_, metrics):
        if ckpt is not None:
            store.save_checkpoint(ckpt, t, carry_, _join(done, metrics), ident)
        status["iterations_done"] = t  # only once the checkpoint holds it
        save_record()

    metrics, _ = run(
        exp, seed_ids, hp, cfg.iterations, cfg.chunk, labels=labels, carry=carry,
        start=start, on_chunk=checkpoint, progress=progress, block=block, desc=where,
        warn_clipping=False,  # execute warns of the whole group (the ray backend's parts too)
    )
    metrics = _join(done, metrics)
    if gdir is not None:
        store.write_npz(gdir / "metrics.npz", metrics)
        ckpt.unlink(missing_ok=True)
    status.update(status="complete", iterations_done=cfg.iterations)
    return metrics


def reuse_stored(gdir: Path | None, status: dict, iterations: int, say, labels) -> dict | None:
    """The metrics of a group (or seed part) finished before, marked complete, with what
    a kill after its last write left behind removed; None if it has none."""
    if gdir is None or not (gdir / "metrics.npz").exists():
        return None
    say(f"{gdir.name} [{', '.join(labels)}] complete, reused")
    status.update(status="complete", iterations_done=iterations)
    (gdir / "checkpoint.npz").unlink(missing_ok=True)
    for part in gdir.glob("seeds_*"):  # the ray backend's parts, already joined
        shutil.rmtree(part)
    return store.read_npz(gdir / "metrics.npz")


def write_group_files(gdir: Path, cfg: config.ExperimentConfig, ident: dict) -> None:
    """A group folder's resolved config and identity."""
    store.write_toml(gdir / "config.toml", cfg.model_dump(exclude={"variants"}))
    store.write_json(gdir / "identity.json", ident)


def record_failure(record: dict, failures: list, i: int, err: Exception, say, where: str) -> None:
    """Group i failed for a numerical reason: in the record (the first error of a group
    counts) and said; the other groups go on."""
    if all(j != i for j, _ in failures):
        failures.append((i, err))
        record["groups"][i].update(status="failed", error=f"{type(err).__name__}: {err}")
    say(f"{where} failed: {type(err).__name__}: {err}")


def _join(done: dict, new: dict) -> dict:
    if not done:
        return new
    if not new:
        return done
    return {k: np.concatenate([done[k], new[k]], axis=2) for k in new}


__all__ = ["BACKENDS", "GROUP_ERRORS", "Group", "Interrupted", "Point", "execute", "identity", "plan"]
