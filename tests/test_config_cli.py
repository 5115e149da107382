"""Config validation messages, sweep planning, and a CLI run end to end."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hireps_jax.experiment import config, store, sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = """
name = "t"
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
"""


def write(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(tmp_path, text, overrides=None):
    with pytest.raises(config.ConfigError) as err:
        config.load(write(tmp_path, text), overrides)
    return str(err.value)


def test_valid_config_loads(tmp_path):
    cfg = config.load(write(tmp_path, BASE))
    assert cfg.algorithm.options == 2 and cfg.task.name == "bimodal"


def test_malformed_toml(tmp_path):
    assert "malformed TOML" in error_of(tmp_path, "name = \n[task")


def test_missing_file(tmp_path):
    with pytest.raises(config.ConfigError, match="no such config file"):
        config.load(tmp_path / "nope.toml")


def test_unknown_task_lists_registered(tmp_path):
    msg = error_of(tmp_path, BASE.replace('name = "bimodal"', 'name = "bimodel"'))
    assert "task.name" in msg and "puddle" in msg and "bimodal" in msg


def test_unknown_task_param_named(tmp_path):
    msg = error_of(tmp_path, BASE.replace('name = "bimodal"', 'name = "bimodal"\nwobble = 3'))
    assert "wobble" in msg


def test_unknown_key_named(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", "options = 2\noptoins = 3"))
    assert "algorithm.optoins" in msg and "unknown key" in msg


def test_wrong_type_named(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", 'options = "two"'))
    assert "algorithm.options" in msg and "integer" in msg


def test_epsilon_must_be_positive(tmp_path):
    msg = error_of(tmp_path, BASE.replace("epsilon = 1.0", "epsilon = 0.0"))
    assert "hyperparameters.epsilon" in msg and "greater than 0" in msg


def test_zero_options(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", "options = 0"))
    assert "algorithm.options" in msg


def test_literal_lists_allowed_values(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", 'options = 2\nassignment = "fuzzy"'))
    assert "algorithm.assignment" in msg and "'soft'" in msg and "'hard'" in msg


def test_too_few_samples(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", "options = 2\nmin_samples_per_option = 6"))
    assert "samples_per_iteration = 10" in msg and "min_samples_per_option" in msg


def test_bad_override_in_variant(tmp_path):
    text = BASE + '\n[variants.bad]\n"algorithm.solver" = "bfgs"\n'
    cfg = config.load(write(tmp_path, text))
    with pytest.raises(config.ConfigError, match=r"variants.bad.*algorithm.solver"):
        config.variants(cfg)


def test_parse_value():
    assert config.parse_value("0.5") == 0.5
    assert config.parse_value("inf") == float("inf")
    assert config.parse_value("3") == 3
    assert config.parse_value("hard") == "hard"
    assert config.parse_values("0.8,0.9") == [0.8, 0.9]
    assert config.parse_values("[0, 1],[1.5, 0]") == [[0, 1], [1.5, 0]]  # commas inside lists
    assert config.parse_values("soft,hard") == ["soft", "hard"]


def test_sweep_groups_numeric_values_together(tmp_path):
    cfg = config.load(write(tmp_path, BASE))
    groups = sweep.plan(cfg, {"hyperparameters.kappa": [0.8, 0.9], "algorithm.options": [1, 3]})
    assert len(groups) == 2  # one compiled program per options value
    assert [len(g.points) for g in groups] == [2, 2]
    assert {p.hp["kappa"] for p in groups[0].points} == {0.8, 0.9}
    assert {p.cfg.algorithm.options for p in groups[1].points} == {3}


def test_sweep_results_match_separate_runs(tmp_path):
    """A sweep point batched with others equals the same point run alone."""
    cfg = config.load(write(tmp_path, BASE))
    both = sweep.plan(cfg, {"hyperparameters.kappa": [0.8, float("inf")]})
    alone = sweep.plan(cfg, {"hyperparameters.kappa": [float("inf")]})
    (m_both,), _ = sweep.execute(both, 2, None, progress=False)
    (m_alone,), _ = sweep.execute(alone, 2, None, progress=False)
    np.testing.assert_allclose(m_both["reward"][1], m_alone["reward"][0], rtol=1e-6)


def test_resume_after_interrupt(tmp_path, monkeypatch):
    """Interrupt after the first chunk, rerun the same command: same numbers as uninterrupted."""
    cfg = config.load(write(tmp_path, BASE))
    (ref,), _ = sweep.execute(sweep.plan(cfg), 2, tmp_path / "ref", progress=False)

    real_save = store.save_checkpoint
    calls = {"n": 0}

    def save_then_die(*args, **kwargs):
        real_save(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(store, "save_checkpoint", save_then_die)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        sweep.execute(sweep.plan(cfg), 2, out, progress=False)
    assert (out / "group_000" / "checkpoint.npz").exists()
    assert not (out / "group_000" / "metrics.npz").exists()
    monkeypatch.setattr(store, "save_checkpoint", real_save)
    (resumed,), record = sweep.execute(sweep.plan(cfg), 2, out, progress=False)
    assert record["status"] == "complete"
    for key in ("reward", "reward_eval", "eta"):
        np.testing.assert_array_equal(resumed[key], ref[key])


def test_cli_run_end_to_end(tmp_path):
    path = write(tmp_path, BASE + '\n[variants.REPS]\n"algorithm.name" = "reps"\n'
                 '"algorithm.options" = 1\n[variants.HiREPS]\n')
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "hireps_jax.cli", "run", str(path), "--seeds", "2",
         "--out", str(out), "--no-progress"],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    record = json.loads((out / "record.json").read_text())
    assert record["status"] == "complete" and record["seeds"] == 2
    assert record["versions"]["jax"] and "commit" in record and "wall_time_s" in record
    assert (out / "learning_curves.png").stat().st_size > 0
    points = store.load_run(out)
    assert [p["label"] for p in points] == ["REPS", "HiREPS"]
    assert points[0]["metrics"]["reward_eval"].shape == (2, 4)


def test_cli_reports_config_error(tmp_path):
    path = write(tmp_path, BASE.replace("epsilon = 1.0", "epsilon = -1.0"))
    proc = subprocess.run(
        [sys.executable, "-m", "hireps_jax.cli", "run", str(path), "--no-progress"],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "hyperparameters.epsilon" in proc.stderr and "Traceback" not in proc.stderr


def test_cli_tasks_lists_registry():
    proc = subprocess.run(
        [sys.executable, "-m", "hireps_jax.cli", "tasks"], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.returncode == 0
    for name in ("bimodal", "puddle", "tetherball-planar", "reaching"):
        assert name in proc.stdout
