"""Gridworlds through the engine (§3.5.2): the registered task, `setting = "options"` on a
tabular world, its config checks and the CLI."""

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

from hireps_envs import gridworld
from hireps_jax import registry
from hireps_jax.cli import app
from hireps_jax.experiment import build, config
from hireps_jax.experiment.runner import init_carry, run
from hireps_jax.experiment.step_runner import TabularOptionsExperiment
from hireps_jax.options import tabular_rl as R

SMALL = {"iterations": 4, "seeds": 2, "algorithm.options": 3}


def load(**over):
    return config.load("configs/gridworld.toml", {**SMALL, **over})


def test_registered_world_is_the_built_in_map():
    task = registry.make("gridworld", world="corridors", success_prob=0.9)
    ref = gridworld.make("corridors", success_prob=0.9)
    assert isinstance(task, R.TabularWorld)
    assert (task.rows, task.n_states, task.start, task.goal) == (ref.rows, ref.n_states, ref.start, ref.goal)
    np.testing.assert_array_equal(task.transition_matrix(), ref.transition_matrix())
    assert set(registry.allowed_params("gridworld")) == {"world", "success_prob", "slip", "horizon"}


def test_engine_iteration_is_the_tabular_learner_in_lock_step():
    """Each iteration of the engine equals `tabular_rl.iteration` called by hand with the
    same keys, and the return of an episode follows from its steps (−1 per step, +1 per
    remaining step after the goal)."""
    cfg = config.variants(load())["Q-learning"]
    exp = build.experiment(cfg)
    assert isinstance(exp, TabularOptionsExperiment) and exp.learner.config.estimator == "q-learning"
    hp = build.hyperparameters(cfg, exp.learner)
    assert hp["alpha"] == 0.1 and hp["termination_prior"] == 0.5 and hp["gamma"] == R.Hyper().gamma
    metrics, _ = run(exp, np.arange(2), {k: np.array([v]) for k, v in hp.items()}, 4)
    steps, reward = np.asarray(metrics["steps"])[0], np.asarray(metrics["reward"])[0]
    T = exp.task.horizon
    np.testing.assert_allclose(reward, np.where(steps < T, T - 2 * steps + 1, -T))
    seed = 1
    carry = init_carry(exp.task, exp.learner, seed, hp)
    hyper = R.Hyper(**hp)
    for t in range(4):
        k_run, _ = jax.random.split(jax.random.fold_in(carry.key, t))
        state, info = R.iteration(k_run, exp.task, exp.learner.config, hyper, carry.learner)
        carry = carry._replace(learner=state)
        assert float(info.steps[0]) == steps[seed, t]


def test_a_seed_does_not_depend_on_its_batch_and_the_prior_sweeps():
    cfg = config.variants(load())["LSPI"]
    exp = build.experiment(cfg)
    hp = build.hyperparameters(cfg, exp.learner)
    hp = {k: np.array([v, v]) for k, v in hp.items()}
    hp["termination_prior"] = np.array([0.1, 0.9])
    both, _ = run(exp, np.arange(2), hp, 3, block=2)
    alone, _ = run(exp, np.arange(1, 2), {k: v[1:] for k, v in hp.items()}, 3, block=2)
    for key in ("steps", "reward_eval", "switches"):
        np.testing.assert_array_equal(np.asarray(both[key])[1, 1], np.asarray(alone[key])[0, 0])
    assert np.isfinite(np.asarray(both["reward_eval"])).all()


@pytest.mark.parametrize("override, match", [
    ({"task.world": "maze"}, "unknown gridworld layout world = 'maze'; known layouts: two-rooms"),
    ({"setting": "infinite"}, "tabular world; set setting = \"options\""),
    ({"algorithm.name": "cma_es"}, "tabular world needs algorithm.name"),
    ({"algorithm.reuse": 2}, "algorithm.reuse: not read on a tabular world"),
    ({"hyperparameters.alpha": 0.0}, "hyperparameters.alpha"),
    ({"algorithm.estimator": "sarsa"}, "algorithm.estimator"),
])
def test_bad_gridworld_configs_name_the_field(override, match):
    with pytest.raises(config.ConfigError, match=match):
        load(**override)


def test_tabular_settings_on_a_continuous_task_are_refused_and_not_dumped():
    with pytest.raises(config.ConfigError, match="hyperparameters.termination_prior: read only by"):
        config.load("configs/puddle.toml", {"hyperparameters.termination_prior": 0.2})
    with pytest.raises(config.ConfigError, match="algorithm.estimator"):
        config.load("configs/options_pendulum.toml", {"algorithm.estimator": "lspi"})
    cfg = config.load("configs/puddle.toml")
    assert "alpha" not in cfg.hyperparameters.model_dump()  # saved runs' identities unchanged
    assert "estimator" not in cfg.algorithm.model_dump()


def test_cli_lists_and_runs_the_gridworld(tmp_path):
    out = CliRunner().invoke(app, ["tasks"])
    assert out.exit_code == 0 and "gridworld" in out.output and "tabular world (163 states" in out.output
    res = CliRunner().invoke(app, ["run", "configs/gridworld.toml", "--seeds", "1", "--iterations", "2",
                                   "--set", "algorithm.options=2", "--out", str(tmp_path / "run"),
                                   "--no-progress"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run" / "learning_curves.png").exists()
