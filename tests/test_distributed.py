"""The Ray backend (hireps_jax.experiment.distributed) on a local 2-CPU Ray cluster:
the numbers of the local backend bit for bit, a killed worker retried, an
interrupted sweep resumed, a failing group reported while the others complete."""

import json
import os
import signal
import threading
import time
import tomllib

import numpy as np
import pytest
import ray  # in the test extra

from hireps_jax.experiment import config, distributed, runner, sweep

pytestmark = pytest.mark.slow  # each test starts a local Ray cluster

BASE = """
name = "t"
seeds = 3
iterations = 6
samples_per_iteration = 10
chunk = 2
[task]
name = "bimodal"
[algorithm]
name = "reps"
options = 1
[hyperparameters]
epsilon = 1.0
"""
GRID = {"samples_per_iteration": [8, 10, 12, 14]}  # four compiled groups


@pytest.fixture(scope="module")
def cluster():
    distributed.init(num_cpus=2)
    yield
    ray.shutdown()


def execute(tmp_path, out, text=BASE, grid=GRID, **kw):
    path = tmp_path / "c.toml"
    path.write_text(text)
    cfg = config.load(path)
    return sweep.execute(sweep.plan(cfg, grid), 3, tmp_path / out, progress=False,
                         base=tomllib.loads(text), say=lambda _: None, **kw)


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    results, record = execute(tmp_path_factory.mktemp("local"), "run")
    assert record["status"] == "complete"
    return results


def assert_same(results, reference):
    assert len(results) == len(reference)
    for got, want in zip(results, reference):
        assert set(got) == set(want)
        for k in want:
            assert np.array_equal(got[k], want[k]), k


def stored(out):
    return [dict(np.load(out / f"group_{i:03d}" / "metrics.npz")) for i in range(len(GRID["samples_per_iteration"]))]


def test_ray_sweep_gives_the_local_numbers_bit_for_bit(cluster, local, tmp_path):
    results, record = execute(tmp_path, "whole", backend="ray")
    assert_same(results, local)
    assert_same(stored(tmp_path / "whole"), local)
    assert record["status"] == "complete"
    assert all(g["status"] == "complete" and g["tasks"][0]["pid"] > 0 for g in record["groups"])
    # seeds split over tasks: the same numbers, joined into the local backend's layout
    results, record = execute(tmp_path, "split", backend="ray", seeds_per_task=2)
    assert_same(results, local)
    assert_same(stored(tmp_path / "split"), local)
    assert [t["seeds"] for t in record["groups"][0]["tasks"]] == [[0, 1], [2, 2]]
    assert not list((tmp_path / "split").glob("group_*/seeds_*"))


def test_killed_worker_is_retried_and_the_sweep_completes(cluster, tmp_path):
    # programs the workers have not compiled yet (other sample counts), and longer: a task
    # is seen running while it compiles or runs
    text, grid = BASE.replace("iterations = 6", "iterations = 100"), {"samples_per_iteration": [9, 11]}
    local, _ = execute(tmp_path, "local", text=text, grid=grid)
    out = tmp_path / "run"
    done = {}

    def sweep_in_background():
        try:
            done["r"] = execute(tmp_path, "run", text=text, grid=grid, backend="ray")
        except BaseException as err:  # shown by the assertions below
            done["error"] = err

    thread = threading.Thread(target=sweep_in_background)
    thread.start()
    killed = None
    deadline = time.time() + 120
    while killed is None and thread.is_alive() and time.time() < deadline:
        try:
            groups = json.loads((out / "record.json").read_text())["groups"]
        except (OSError, ValueError):
            groups = []
        running = [t for g in groups for t in g.get("tasks", []) if t["status"] == "running"]
        if running:  # a worker inside its group (compiling or between chunks)
            killed = running[0]["pid"]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    thread.join(timeout=300)
    assert "error" not in done, done.get("error")
    assert killed is not None, "no task was seen running"
    results, record = done["r"]
    assert_same(results, local)
    assert record["status"] == "complete"
    pids = {t["pid"] for g in record["groups"] for t in g["tasks"]}
    assert killed not in pids  # the killed task's retry ran in another worker process


def test_interrupted_ray_sweep_resumes_to_the_same_numbers(cluster, local, tmp_path, monkeypatch):
    real_join = distributed._join

    def join_then_stop(*args, **kwargs):
        real_join(*args, **kwargs)
        raise KeyboardInterrupt  # Ctrl-C right after the first group is stored

    monkeypatch.setattr(distributed, "_join", join_then_stop)
    with pytest.raises(sweep.Interrupted):
        execute(tmp_path, "run", backend="ray", seeds_per_task=2)
    record = json.loads((tmp_path / "run" / "record.json").read_text())
    assert record["status"] == "interrupted"
    assert sum(g["status"] == "complete" for g in record["groups"]) >= 1
    monkeypatch.setattr(distributed, "_join", real_join)
    results, record = execute(tmp_path, "run", backend="ray", seeds_per_task=2)
    assert_same(results, local)
    assert record["status"] == "complete" and len(record["invocations"]) == 2


def test_group_with_nan_rewards_is_reported_and_the_others_complete(cluster, tmp_path):
    text = BASE + '[variants.ok]\n[variants.broken]\n"task.sigma_r" = [nan, 1.0]\n'
    with pytest.raises(runner.TaskError) as err:
        execute(tmp_path, "run", text=text, grid={}, backend="ray")
    msg = str(err.value)
    assert "1 of 2 group(s) failed (the others are complete): group_001 [broken]" in msg
    assert "non-finite reward" in msg
    record = json.loads((tmp_path / "run" / "record.json").read_text())
    assert record["status"] == "failed" and record["failed"] == ["group_001"]
    assert [g["status"] for g in record["groups"]] == ["complete", "failed"]
    assert (tmp_path / "run" / "group_000" / "metrics.npz").exists()
    assert not (tmp_path / "run" / "group_001" / "metrics.npz").exists()


def test_ray_options_need_the_ray_backend(tmp_path):
    with pytest.raises(ValueError, match="--backend ray"):
        execute(tmp_path, "run", seeds_per_task=2)
    with pytest.raises(ValueError, match="backend 'spark'"):
        execute(tmp_path, "run", backend="spark")


def test_automatic_split_gives_every_cpu_a_task_and_a_stored_split_is_kept(tmp_path):
    whole = distributed.tasks_of(4, 100, None, cpus=2)  # more groups than CPUs: a task a group
    assert [(t.group, t.lo, t.hi, t.whole) for t in whole] == [(g, 0, 100, True) for g in range(4)]
    auto = distributed.tasks_of(1, 100, None, cpus=32)  # 32 CPUs, one group: parts of 8 seeds
    assert [(t.lo, t.hi) for t in auto][:2] == [(0, 8), (8, 16)] and auto[-1].hi == 100
    assert len(auto) == 13 and not any(t.whole for t in auto)
    assert [(t.lo, t.hi) for t in distributed.tasks_of(2, 100, None, cpus=4)][:2] == [(0, 50), (50, 100)]
    gdir = tmp_path / "group_000"
    for lo, hi in [(0, 29), (30, 99)]:  # an earlier invocation's parts: resumed as they are
        (gdir / f"seeds_{lo:05d}-{hi:05d}").mkdir(parents=True)
    kept = distributed.tasks_of(1, 100, 10, cpus=2, gdirs=[gdir])
    assert [(t.lo, t.hi) for t in kept] == [(0, 30), (30, 100)]
    assert kept[0].folder(gdir) == gdir / "seeds_00000-00029"
    assert distributed.stored_split(gdir, 101) is None  # does not tile the seeds: not kept
    with pytest.raises(ValueError, match="seeds_per_task"):
        distributed.tasks_of(1, 10, 0)
