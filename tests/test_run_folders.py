"""Run folders never lie: a folder is reused or resumed only by the run that made
it, records say how a run ended, files are strict JSON with the umask's modes,
and the CLI fails with one line naming the cause (no traceback)."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

from hireps_jax import EpisodicTask, registry
from hireps_jax.cli import app
from hireps_jax.experiment import config, store, sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = """
name = "t"
description = "a small bimodal run"
seeds = 2
iterations = 4
samples_per_iteration = 10
chunk = 2
[task]
name = "bimodal"
[algorithm]
name = "hireps"
options = 2
[hyperparameters]
epsilon = 1.0
kappa = inf
"""


def write(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def execute(tmp_path, text=BASE, seeds=2, out="run", sweep_values=None, **kw):
    cfg = config.load(write(tmp_path, text))
    messages = []
    results, record = sweep.execute(sweep.plan(cfg, sweep_values), seeds, tmp_path / out,
                                    progress=True, base=tomllib.loads(text), say=messages.append,
                                    **kw)
    return results, record, messages


def interrupted_after_first_chunk(tmp_path, monkeypatch, text=BASE, out="run"):
    real_save = store.save_checkpoint

    def save_then_stop(*args, **kwargs):
        real_save(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(store, "save_checkpoint", save_then_stop)
    with pytest.raises(sweep.Interrupted) as stop:
        execute(tmp_path, text, out=out)
    monkeypatch.setattr(store, "save_checkpoint", real_save)
    return stop.value


def test_changed_config_is_refused_and_results_stay(tmp_path):
    (ref,), _, _ = execute(tmp_path)
    before = (tmp_path / "run" / "group_000" / "metrics.npz").read_bytes()
    with pytest.raises(store.RunFolderError) as err:
        execute(tmp_path, BASE.replace("epsilon = 1.0", "epsilon = 0.5"))
    msg = str(err.value)
    assert "points[0].hp.epsilon: 1.0 → 0.5" in msg and "--out" in msg and "--overwrite" in msg
    assert (tmp_path / "run" / "group_000" / "metrics.npz").read_bytes() == before
    (same,), record, said = execute(tmp_path)  # the same run is reused, and says so
    assert any("group_000" in m and "complete, reused" in m for m in said)
    np.testing.assert_array_equal(same["reward"], ref["reward"])
    assert record["status"] == "complete" and len(record["invocations"]) == 2


def test_changed_seeds_or_iterations_are_refused(tmp_path):
    execute(tmp_path, seeds=2)
    with pytest.raises(store.RunFolderError, match=r"seeds: \[0, 1\] → \[0, 1, 2\]"):
        execute(tmp_path, seeds=3)
    with pytest.raises(store.RunFolderError, match=r"config.iterations: 4 → 6"):
        execute(tmp_path, BASE.replace("iterations = 4", "iterations = 6"))


def test_sweep_then_run_into_the_same_folder_is_refused(tmp_path):
    execute(tmp_path, sweep_values={"hyperparameters.kappa": [0.8, 0.9]})
    with pytest.raises(store.RunFolderError, match=r"label: 'kappa=0.8' → 't'"):
        execute(tmp_path)


def test_overwrite_replaces_another_run(tmp_path):
    execute(tmp_path, seeds=2)
    (metrics,), record, _ = execute(tmp_path, seeds=3, overwrite=True)
    assert metrics["reward"].shape[1] == 3 and record["seeds"] == 3
    assert len(record["invocations"]) == 1


def test_resume_announced_and_equal_to_uninterrupted(tmp_path, monkeypatch):
    (ref,), _, _ = execute(tmp_path, out="ref")
    stop = interrupted_after_first_chunk(tmp_path, monkeypatch)
    assert stop.message == "interrupted at iteration 2 of group_000; rerun the same command to resume"
    record = store.load_run_record(tmp_path / "run")
    assert record["status"] == "interrupted" and record["groups"][0]["iterations_done"] == 2
    (resumed,), record, said = execute(tmp_path)
    assert any("group_000" in m and "resumes at iteration 2" in m for m in said)
    for key in ref:
        np.testing.assert_array_equal(resumed[key], ref[key], err_msg=key)
    assert record["status"] == "complete"
    walls = [x["wall_time_s"] for x in record["invocations"]]
    assert len(walls) == 2 and record["wall_time_s"] == pytest.approx(sum(walls))


def test_checkpoint_with_changed_task_parameter_is_refused(tmp_path, monkeypatch):
    interrupted_after_first_chunk(tmp_path, monkeypatch)
    changed = BASE.replace('name = "bimodal"', 'name = "bimodal"\nsigma_r = [2.0, 1.0]')
    with pytest.raises(store.RunFolderError, match=r"config.task.sigma_r: \(absent\) → \[2.0, 1.0\]"):
        execute(tmp_path, changed)
    # the checkpoint itself refuses another identity, even if the folder check is bypassed
    ckpt = tmp_path / "run" / "group_000" / "checkpoint.npz"
    cfg = config.load(write(tmp_path, changed))
    ident = sweep.identity(sweep.plan(cfg)[0], 2, 1)
    import jax

    with pytest.raises(store.RunFolderError, match="belongs to another run.*sigma_r"):
        store.load_checkpoint(ckpt, jax.tree.structure(0), ident)


def test_failed_run_is_recorded_with_its_error(tmp_path, monkeypatch):
    from hireps_jax.experiment import runner

    def broken(*args, **kwargs):
        raise runner.SolverError("sweep point 't', seed 0, iteration 0: boom")

    monkeypatch.setattr(sweep, "run", broken)
    with pytest.raises(runner.SolverError):
        execute(tmp_path)
    record = store.load_run_record(tmp_path / "run")
    assert record["status"] == "failed" and "SolverError: sweep point 't'" in record["error"]


def test_record_is_strict_json_and_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        execute(tmp_path)  # kappa = inf in the config and the record
        out = tmp_path / "run"
        from hireps_jax.experiment import plots

        plots.plot_runs([out])
        for path in [out / "record.json", out / "config.toml", out / "learning_curves.png",
                     out / "group_000" / "metrics.npz", out / "group_000" / "identity.json"]:
            assert path.stat().st_mode & 0o777 == 0o644, path
        os.umask(0o002)
        store.write_json(out / "x.json", {"a": float("inf")})
        assert (out / "x.json").stat().st_mode & 0o777 == 0o664
    finally:
        os.umask(old)

    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    record = json.loads((out / "record.json").read_text(), parse_constant=no_constants)
    assert record["groups"][0]["points"][0]["hp"]["kappa"] == "inf"
    assert not list(out.rglob(".*"))  # no temporary files left


def test_unwritable_output_names_the_file(tmp_path, monkeypatch):
    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store.os, "replace", full)
    with pytest.raises(store.RunFolderError, match=r"cannot write .*run/record\.json: No space left on device"):
        execute(tmp_path)


# --- the command line: one line naming the cause --------------------------------------


def cli(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def one_line_error(code, output, *needles):
    assert code == 2, output
    assert "Traceback" not in output, output
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert errors, output
    for needle in needles:
        assert needle in output, (needle, output)


@pytest.mark.parametrize("seeds", ["0", "-3"])
def test_cli_rejects_seed_counts_below_one(tmp_path, seeds):
    code, output = cli("run", write(tmp_path, BASE), "--seeds", seeds, "--out", tmp_path / "o")
    assert code == 2 and "--seeds" in output and "Traceback" not in output
    assert not (tmp_path / "o").exists()


def test_cli_errors_are_one_line(tmp_path):
    one_line_error(*cli("run", write(tmp_path, BASE.replace('name = "bimodal"', 'name = "bimodal"\nsigma_r = "abc"'))),
                   "task: task 'bimodal': parameter 'sigma_r' must be", "got 'abc'")
    one_line_error(*cli("run", tmp_path), "is a folder")
    one_line_error(*cli("run", write(tmp_path, b"name = \"caf\xe9\"\n", "latin1.toml")),
                   "latin1.toml", "not UTF-8")
    one_line_error(*cli("run", write(tmp_path, BASE.replace("seeds = 2", "seeds = true"))),
                   "seeds", "valid integer")
    blocker = write(tmp_path, "x", "afile")
    one_line_error(*cli("run", write(tmp_path, BASE), "--out", blocker / "sub"), "cannot write", "afile")
    one_line_error(*cli("run", write(tmp_path, BASE), "--set", "algorithm.optoins=3"),
                   "algorithm.optoins", "unknown key")


def test_cli_refuses_a_run_that_does_not_fit_before_compiling(tmp_path):
    # carries of 16 GiB per seed: refused by the carry check, before anything compiles
    # (a run whose carry fits but whose chunk does not is refused after compiling)
    big = BASE.replace("samples_per_iteration = 10", "samples_per_iteration = 1000000000")
    t0 = time.perf_counter()
    code, output = cli("run", write(tmp_path, big), "--out", tmp_path / "o", "--no-progress")
    one_line_error(code, output, "GiB", "samples_per_iteration")
    assert time.perf_counter() - t0 < 20


def test_cli_warns_about_a_relative_kappa_above_one(tmp_path):
    code, output = cli("run", write(tmp_path, BASE.replace("kappa = inf", "kappa = 1.5")),
                       "--out", tmp_path / "o", "--no-progress")
    assert code == 0, output
    assert "warning: hyperparameters.kappa = 1.5" in output and "never" in output


def test_cli_run_overrides_and_iterations_without_sweep_labels(tmp_path):
    code, output = cli("run", write(tmp_path, BASE), "--iterations", "3", "--set",
                       "hyperparameters.epsilon=0.5", "--out", tmp_path / "o", "--no-progress")
    assert code == 0, output
    points = store.load_run(tmp_path / "o")
    assert [p["label"] for p in points] == ["t"]
    assert points[0]["hp"]["epsilon"] == 0.5 and points[0]["metrics"]["reward"].shape == (2, 3)
    saved = (tmp_path / "o" / "config.toml").read_text()
    assert "iterations = 3" in saved and "epsilon = 0.5" in saved


def test_stored_config_records_the_seeds_and_iterations_that_ran_and_reruns_into_the_folder(tmp_path):
    """RUN_DIR/config.toml holds --seeds (not the file's 2) and --iterations (also in the
    variant that sets its own), so running it into RUN_DIR again reuses the run."""
    text = BASE + '\n[variants.own]\n"iterations" = 50\n[variants.plain]\n'
    out = tmp_path / "o"
    code, output = cli("run", write(tmp_path, text), "--seeds", "3", "--iterations", "2", "--out", out,
                       "--no-progress")
    assert code == 0, output
    saved = tomllib.loads((out / "config.toml").read_text())
    assert saved["seeds"] == 3 and saved["iterations"] == 2 and saved["variants"]["own"]["iterations"] == 2
    assert [p["metrics"]["reward"].shape for p in store.load_run(out)] == [(3, 2), (3, 2)]
    before = (out / "group_000" / "metrics.npz").stat().st_mtime_ns
    code, output = cli("run", out / "config.toml", "--out", out, "--no-progress")
    assert code == 0, output  # not refused as another run: every identity matches
    record = store.load_run_record(out)
    assert record["seeds"] == 3 and record["status"] == "complete" and len(record["invocations"]) == 2
    assert (out / "group_000" / "metrics.npz").stat().st_mtime_ns == before  # reused, not recomputed


@dataclasses.dataclass(frozen=True)
class FarTarget(EpisodicTask):
    """A custom task on the default action box [-1, 1]: reward -|a - target|²."""

    action_dim: int = 2
    target: float = 3.0

    def reward(self, key, task_state, context, action, iteration):
        return -jnp.sum((action - self.target) ** 2)


def test_a_run_whose_actions_are_mostly_clipped_warns_naming_the_task(tmp_path):
    """A registered custom task whose optimum (3) lies outside the default box: the run
    says a warning naming the task and the fix; with the target inside it says none."""
    registry.register("test-far-target", FarTarget)
    text = BASE.replace('name = "bimodal"', 'name = "test-far-target"')
    far = text.replace("options = 2", "options = 2\ninit_mean = [2.0, 2.0]")
    (metrics,), _, said = execute(tmp_path, far)
    assert metrics["clipped"].mean() > 0.5
    (warning,) = [m for m in said if m.startswith("warning:")]
    assert "task 'test-far-target'" in warning and "[-1, 1]" in warning and "action_low/action_high" in warning
    (metrics,), _, said = execute(tmp_path, text.replace('"test-far-target"', '"test-far-target"\ntarget = 0.0'),
                                  out="inside")
    assert metrics["clipped"].mean() < 0.5 and not [m for m in said if m.startswith("warning:")]


@pytest.mark.slow
def test_sigint_keeps_finished_chunks_and_resumes_to_the_same_numbers(tmp_path):
    """Ctrl-C in the middle of a chunk (~3 s here): the process exits within a second,
    not at the end of the chunk (the message would then say iteration 8), says where
    it stopped, and the rerun ends where an uninterrupted run ends."""
    text = BASE.replace("samples_per_iteration = 10", "samples_per_iteration = 250000").replace(
        "iterations = 4", "iterations = 8").replace("chunk = 2", "chunk = 4").replace(
        "seeds = 2", "seeds = 1")
    path = write(tmp_path, text)
    (ref,), _, _ = execute(tmp_path, text, seeds=1, out="ref")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hireps_jax.cli", "run", str(path), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    ckpt = out / "group_000" / "checkpoint.npz"
    deadline = time.monotonic() + 240
    while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ckpt.exists(), proc.communicate()
    time.sleep(0.2)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == 130, err
    assert "interrupted at iteration 4 of group_000; rerun the same command to resume" in err
    assert "Traceback" not in err
    assert took < 1.5, took
    record = store.load_run_record(out)
    assert record["status"] == "interrupted" and record["groups"][0]["iterations_done"] == 4
    rerun = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert rerun.returncode == 0, rerun.stderr
    (point,) = store.load_run(out)
    for key in ("reward", "reward_eval", "eta", "kl"):
        np.testing.assert_array_equal(point["metrics"][key], ref[key][0], err_msg=key)


def test_plain_episodic_run_loads_neither_jaxopt_nor_mjx(tmp_path):
    """Their import-time warnings ("no longer maintained", "Failed to import warp") stay
    out of a run that does not use them."""
    code = (f"import sys; from typer.testing import CliRunner; from hireps_jax.cli import app; "
            f"r = CliRunner().invoke(app, ['run', {str(write(tmp_path, BASE))!r}, '--out', "
            f"{str(tmp_path / 'o')!r}, '--no-progress']); assert r.exit_code == 0, r.output; "
            f"print(sorted(m for m in ('jaxopt', 'mujoco.mjx', 'evosax', 'brax') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True,
                          text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"
    assert "Warning" not in proc.stderr, proc.stderr


def test_commit_override_names_the_code_that_ran(monkeypatch):
    """An installed copy run from another tree records $HIREPS_JAX_COMMIT, not that tree's git
    metadata; without it, the checkout's commit."""
    monkeypatch.setenv("HIREPS_JAX_COMMIT", "abc1234")
    assert store.git_commit() == "abc1234"
    monkeypatch.delenv("HIREPS_JAX_COMMIT")
    assert store.git_commit().split("-")[0] == subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
