"""The Ray backend of `sweep.execute` (`hireps sweep --backend ray`): every group,
or every part of `seeds_per_task` seeds of a group, is one Ray task.

- The run folder stays the one source of truth. A task writes what the local
  backend writes (the group's config and identity, a checkpoint after every
  chunk, the metrics), atomically, into the run folder, which must therefore lie
  on a file system every node sees: a task that does not find the run's
  record.json fails the run naming its host. A group run as one task is written
  exactly as `local` writes it, so either backend resumes the other's folder;
  the parts of a split group live in group_XXX/seeds_LLLLL-HHHHH/ until the
  driver joins them into group_XXX/metrics.npz.
- The same numbers as `local`: a (point, seed) pair's numbers depend only on its
  seed, hyperparameters and block width (hireps_jax.experiment.runner), so how
  seeds are split and where and in which order tasks run change nothing. Each
  task first checks that its worker has the group's identity (device, XLA
  flags, float settings, package versions) and fails the run with the
  differences (WorkerMismatch) where it does not.
- Failures: a worker process that dies is retried by Ray (`MAX_RETRIES` times),
  the retry resuming from the task's last checkpoint; after that its group fails
  (WorkerLost). A numerical failure (`sweep.GROUP_ERRORS`) fails its group only.
  Any other error stops the run, as it does with `local`.
- Progress: tasks report their status, iterations done, host and pid to a small
  actor; the driver polls it (`POLL` s), keeps every group's status and tasks
  in record.json and shows one bar over tasks × iterations.
- Ctrl-C on the driver cancels the tasks (their worker processes are killed) and
  records what the checkpoints hold; the same command resumes.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import socket
import threading
import warnings
from pathlib import Path

import numpy as np

from hireps_jax.experiment import build, store, sweep

MAX_RETRIES = 3  # Ray's retries of a task whose worker process died
MIN_SEEDS_PER_TASK = 8  # the automatic split's smallest part (each task compiles its group)
POLL = 0.2  # seconds between the driver's looks at the tasks' progress


class WorkerMismatch(RuntimeError):
    """A worker would compute other numbers than the run's identity says, or
    cannot see the run folder."""


class WorkerLost(RuntimeError):
    """A group's worker process died more often than Ray retries a task."""


@dataclasses.dataclass(frozen=True)
class Task:
    group: int
    lo: int  # seeds lo .. hi - 1 of the group
    hi: int
    whole: bool  # the group's only task: written as the local backend writes a group

    @property
    def key(self) -> str:
        return f"{self.group}:{self.lo}"

    def folder(self, gdir: Path | None) -> Path | None:
        if gdir is None or self.whole:
            return gdir
        return gdir / f"seeds_{self.lo:05d}-{self.hi - 1:05d}"

    def identity(self, ident: dict) -> dict:
        return ident if self.whole else {**ident, "task_seeds": [self.lo, self.hi]}


def tasks_of(n_groups: int, seeds: int, seeds_per_task: int | None, cpus: int = 1,
             gdirs: list[Path | None] | None = None) -> list[Task]:
    """Every group cut into parts of `seeds_per_task` seeds. None: one task a group, or,
    with fewer groups than `cpus`, parts of at least `MIN_SEEDS_PER_TASK` seeds that give
    every CPU a task. A group folder that holds parts of an earlier invocation keeps
    that split (so its parts resume), whatever the arguments say now."""
    if seeds_per_task is not None and seeds_per_task < 1:
        raise ValueError(f"seeds_per_task must be at least 1 (got {seeds_per_task})")
    if seeds_per_task is None and n_groups < cpus:
        seeds_per_task = max(MIN_SEEDS_PER_TASK, -(-seeds // -(-cpus // n_groups)))
    width = seeds if seeds_per_task is None else min(seeds_per_task, seeds)
    regular = [(lo, min(lo + width, seeds)) for lo in range(0, seeds, width)]
    tasks = []
    for g in range(n_groups):
        bounds = stored_split(gdirs[g], seeds) if gdirs is not None and gdirs[g] is not None else None
        bounds = bounds or regular
        tasks += [Task(g, lo, hi, len(bounds) == 1) for lo, hi in bounds]
    return tasks


def stored_split(gdir: Path, seeds: int) -> list[tuple[int, int]] | None:
    """The (lo, hi) seed parts of group_XXX/seeds_LLLLL-HHHHH/ folders, if they tile 0..seeds-1."""
    bounds = []
    for p in gdir.glob("seeds_*"):
        lo, sep, hi = p.name[len("seeds_"):].partition("-")
        if not (sep and lo.isdigit() and hi.isdigit()):
            return None
        bounds.append((int(lo), int(hi) + 1))
    bounds.sort()
    tiles = bool(bounds) and bounds[0][0] == 0 and bounds[-1][1] == seeds and all(
        a[1] == b[0] for a, b in zip(bounds, bounds[1:]))
    return bounds if tiles else None


def _tracker(ray):
    """A started Ray actor keeping the last status each task reported. Its class is
    made here, so that Ray ships it by value and its process imports neither jax nor
    hireps_jax (a second or more of start-up before the first report)."""

    class Tracker:
        def __init__(self):
            self.status = {}

        def update(self, key, status):
            self.status[key] = status

        def get(self):
            return dict(self.status)

    tracker = ray.remote(num_cpus=0)(Tracker).remote()
    ray.get(tracker.get.remote())  # up before any task reports
    return tracker


def _task(cfg, points, ident, seeds, task: Task, block, gdir, run_dir, where, tracker):
    """One task on a worker: rebuild the group, check the identity, run its seeds."""
    host = socket.gethostname()
    if run_dir is not None and not (Path(run_dir) / "record.json").exists():
        raise WorkerMismatch(f"{where}: the worker on {host} does not see the run folder {run_dir} "
                             "(--backend ray needs it on a file system shared by every node)")
    group = sweep.Group(cfg, points, build.experiment(cfg))
    diff = store.differences(ident, sweep.identity(group, seeds, block))
    if diff:
        raise WorkerMismatch(f"{where}: the worker on {host} would compute other numbers than this "
                             f"run's identity (run → worker): {'; '.join(diff[:8])}")
    status = {"status": "running", "iterations_done": 0}
    worker = {"host": host, "pid": os.getpid()}

    def report():  # not waited for: a task blocked in ray.get lends its CPU to another task
        tracker.update.remote(task.key, {**status, **worker})

    report()
    try:
        metrics = sweep._run_group(group, task.identity(ident), np.arange(task.lo, task.hi), block,
                                   task.folder(gdir), False, where, lambda _: None, status, report)
    except sweep.GROUP_ERRORS as err:
        return {"error": type(err).__name__, "message": str(err), **worker}
    return {"metrics": metrics, **worker}


def init(address: str | None = None, **kwargs):
    """ray.init for a sweep: join the cluster at `address`, or start a local one
    (kwargs such as num_cpus go to ray.init)."""
    ray = _ray()
    main = threading.current_thread() is threading.main_thread()
    term = signal.getsignal(signal.SIGTERM) if main else None
    with warnings.catch_warnings():  # Ray forks to exec its processes, which JAX warns of
        warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
        context = ray.init(address=address, include_dashboard=False, logging_level="ERROR",
                           log_to_driver=False, **kwargs)
    if term is not None:  # Ray's own SIGTERM handler ends the driver at once: keep ours
        signal.signal(signal.SIGTERM, term)  # (hireps: SIGTERM stops like Ctrl-C)
    return context


def _ray():
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'hireps-jax[ray]'") from None
    return ray


ERRORS = {cls.__name__: cls for cls in (*sweep.GROUP_ERRORS, WorkerLost)}


def run_groups(groups, ids, seeds, block, out, progress, say, record, save, address=None,
               seeds_per_task=None):
    """`sweep.execute`'s loop on a Ray cluster: (results, [(group index, error)])."""
    ray = _ray()
    iterations = {i: g.cfg.iterations for i, g in enumerate(groups)}
    gdirs = [out / f"group_{i:03d}" if out is not None else None for i in range(len(groups))]
    parts: dict[int, dict[int, dict]] = {i: {} for i in range(len(groups))}
    results, failures = [None] * len(groups), []
    for i, gdir in enumerate(gdirs):  # groups finished before: read, as `local` does
        results[i] = sweep.reuse_stored(gdir, record["groups"][i], iterations[i], say,
                                        [p.label for p in groups[i].points])
    if all(r is not None for r in results):
        return results, failures

    started = not ray.is_initialized()
    if started:
        init(address)
    try:
        _Drive(groups, ids, seeds, block, out, say, record, save, gdirs, iterations, parts, results,
               failures).run(ray, seeds_per_task, progress)
    finally:
        if started:
            ray.shutdown()
    failures.sort(key=lambda f: f[0])
    return results, failures


@dataclasses.dataclass
class _Drive:
    """The driver's side of one invocation: submit the tasks not stored yet, collect
    them until none is left; `results` and `failures` fill in as they end."""

    groups: list
    ids: list
    seeds: int
    block: int
    out: Path | None
    say: object
    record: dict
    save: object
    gdirs: list
    iterations: dict
    parts: dict  # group -> {first seed of a task: its metrics}
    results: list
    failures: list

    def run(self, ray, seeds_per_task, progress):
        from tqdm.auto import tqdm

        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.tasks = tasks_of(len(self.groups), self.seeds, seeds_per_task, cpus, self.gdirs)
        todo = self._not_stored()
        self.say(f"ray: {len(todo)} task(s) of {len(self.tasks)} ({len(self.tasks) - len(todo)} "
                 f"stored) on {cpus} CPU(s) of {len(ray.nodes())} node(s)")
        tracker = _tracker(ray)
        refs = self._submit(ray, todo, tracker)
        bar = tqdm(total=sum(self.iterations[t.group] for t in self.tasks), desc="sweep",
                   unit="it", disable=not progress, dynamic_ncols=True)
        bar.update(sum(self.iterations[t.group] for t in self.tasks if t not in todo))
        shown = {}  # task key -> iterations counted on the bar
        ended = {}  # task key -> its final status (a worker's last report may be older)
        reports, probe, written = {}, tracker.get.remote(), None
        pending = list(refs)
        try:
            while True:
                ready, pending = (ray.wait(pending, num_returns=len(pending), timeout=POLL)
                                  if pending else ([], []))
                if ray.wait([probe], timeout=0)[0]:  # reports as they come, never waited for
                    reports, probe = ray.get(probe), tracker.get.remote()
                reports = dict(reports)
                for ref in ready:
                    ended[refs[ref].key] = self._collect(refs[ref], _outcome(ray, ref),
                                                         reports.get(refs[ref].key, {}))
                reports.update(ended)
                for t in todo:
                    count = min(reports.get(t.key, {}).get("iterations_done", 0), self.iterations[t.group])
                    bar.update(max(0, count - shown.get(t.key, 0)))
                    shown[t.key] = max(count, shown.get(t.key, 0))
                self._join_finished()
                _update_record(self.record, self.tasks, reports, self.results, self.failures,
                               self.iterations)
                now = store.canonical(self.record["groups"])
                if now != written:  # record.json only when something changed (it is fsynced)
                    self.save("running")
                    written = now
                if not pending:
                    break
        except BaseException:  # Ctrl-C or an error: stop the others (execute records the rest)
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            bar.close()
            ray.kill(tracker)

    def _not_stored(self) -> list[Task]:
        """The tasks to run: not of a finished group, not a part with its metrics stored."""
        todo = []
        for t in self.tasks:
            folder = t.folder(self.gdirs[t.group])
            if self.results[t.group] is not None:
                continue
            if not t.whole and folder is not None and (folder / "metrics.npz").exists():
                self.parts[t.group][t.lo] = store.read_npz(folder / "metrics.npz")
            else:
                todo.append(t)
        return todo

    def _submit(self, ray, todo, tracker) -> dict:
        remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_task)
        refs = {}
        for t in todo:
            g, gdir = self.groups[t.group], self.gdirs[t.group]
            where = f"{self.record['groups'][t.group]['dir']} seeds {t.lo}-{t.hi - 1}"
            refs[remote.remote(g.cfg, g.points, self.ids[t.group], self.seeds, t, self.block, gdir,
                               self.out, where, tracker)] = t
            self.record["groups"][t.group]["status"] = "queued"
        return refs

    def _collect(self, t: Task, outcome: dict, report: dict) -> dict:
        """Keep a finished task's metrics or its group's failure; its final status."""
        if "metrics" in outcome:
            self.parts[t.group][t.lo] = outcome["metrics"]
        else:
            sweep.record_failure(self.record, self.failures, t.group,
                                 ERRORS[outcome["error"]](outcome["message"]), self.say,
                                 f"{self.record['groups'][t.group]['dir']} seeds {t.lo}-{t.hi - 1}")
        return {**report, "status": "complete" if "metrics" in outcome else "failed",
                "iterations_done": self.iterations[t.group],
                **{k: outcome[k] for k in ("host", "pid") if k in outcome}}

    def _join_finished(self):
        """Groups whose every task has its metrics: joined (and written) once."""
        failed = {i for i, _ in self.failures}
        for i, group in enumerate(self.groups):
            n_tasks = sum(t.group == i for t in self.tasks)
            if self.results[i] is None and i not in failed and len(self.parts[i]) == n_tasks:
                self.results[i] = _join(self.parts[i], self.gdirs[i], group, self.ids[i])
                self.say(f"{self.record['groups'][i]['dir']} complete")


def _outcome(ray, ref) -> dict:
    """A finished task's result; a worker's own error is raised as itself."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:
        if isinstance(err.cause, Exception):
            raise err.cause from None
        raise
    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as err:
        return {"error": "WorkerLost", "message": f"its worker died {MAX_RETRIES + 1} times "
                                                  f"(Ray retries {MAX_RETRIES}): {err}"}


def _join(parts: dict[int, dict], gdir: Path | None, group, ident) -> dict:
    """The metrics of a group's tasks, in seed order, written as one group."""
    if len(parts) == 1:
        return next(iter(parts.values()))  # the task wrote the group folder itself
    ordered = [parts[lo] for lo in sorted(parts)]
    metrics = {k: np.concatenate([p[k] for p in ordered], axis=1) for k in ordered[0]}
    if gdir is not None:
        sweep.write_group_files(gdir, group.cfg, ident)
        store.write_npz(gdir / "metrics.npz", metrics)
        for p in gdir.glob("seeds_*"):
            shutil.rmtree(p)
    return metrics


def _update_record(record, tasks, reports, results, failures, iterations):
    """Every group's status, iterations done (the least over its tasks) and tasks."""
    failed = {i for i, _ in failures}
    for i, g in enumerate(record["groups"]):
        waiting = "complete" if results[i] is not None else "queued"
        rows = [{"seeds": [t.lo, t.hi - 1], **reports.get(t.key, {"status": waiting})}
                for t in tasks if t.group == i]
        if results[i] is not None:
            g.update(status="complete", iterations_done=iterations[i])
        elif i in failed:
            g["status"] = "failed"
        else:
            g.update(status="running" if any(r["status"] != "queued" for r in rows) else "queued",
                     iterations_done=min(r.get("iterations_done", 0) for r in rows))
        g["tasks"] = rows


__all__ = ["MAX_RETRIES", "MIN_SEEDS_PER_TASK", "Task", "WorkerLost", "WorkerMismatch", "init",
           "run_groups", "stored_split", "tasks_of"]
