"""Reinforcement learning with options (§3.3.2): REPS weights into weighted EM, the
options runner that carries the active option, and the `setting = "options"` config."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import features as F
from hireps_jax import registry
from hireps_jax.experiment import build, config
from hireps_jax.experiment.runner import run
from hireps_jax.experiment.step_runner import OptionsExperiment
from hireps_jax.options import LinearGaussian, OptionModel
from hireps_jax.options.learner import OptionREPS

HP = {"epsilon": 0.5, "init_std": 30.0, "init_mean_std": 10.0}
SQ = F.Concat((F.Constant(), F.Squared()))


def learner(options=2, rollouts=6, steps=30):
    task = registry.make("pendulum-torque")
    model = OptionModel(options, 2, LinearGaussian(1), SQ, SQ)
    vf = F.Concat((F.Fourier(3, task.state_low, task.state_high),))
    return task, OptionREPS(model, vf, rollouts=rollouts, max_steps=steps, em_iterations=2)


def test_weights_meet_the_kl_bound_and_ignore_masked_steps():
    task, lrn = learner()
    exp = OptionsExperiment(task, lrn, 6, eval_contexts=2)
    carry = exp.init(0, HP)
    tr, _, ok = exp.rollout(jax.random.key(1), carry, 6, False, True)
    assert bool(ok) and not bool(tr.mask.all())  # some rollouts ended at a reset
    w, sol = lrn.weights(tr, HP)
    w, mask = np.asarray(w), np.asarray(tr.mask)
    assert np.all(w[~mask] == 0.0)
    np.testing.assert_allclose(w[mask].mean(), 1.0, rtol=1e-4)
    p = w[mask] / w[mask].sum()
    kl = float(np.sum(p * np.log(np.maximum(p * mask.sum(), 1e-30))))  # KL(p || uniform)
    assert kl <= HP["epsilon"] * (1 + 1e-3) and bool(sol.converged)


def test_rollouts_carry_the_option_until_it_terminates():
    task, lrn = learner(options=3)
    exp = OptionsExperiment(task, lrn, 6, eval_contexts=2)
    carry = exp.init(0, HP)
    params = carry.learner.params
    never = params._replace(termination=params.termination.at[:, 0].set(-1e4))
    always = params._replace(termination=params.termination.at[:, 0].set(1e4))
    stay, _, _ = exp.rollout(jax.random.key(2), carry._replace(learner=carry.learner._replace(params=never)), 6, False, False)
    o = np.asarray(stay.options)
    assert (o == o[:, :1]).all() and np.asarray(stay.terminations)[:, 1:].sum() == 0
    assert np.asarray(stay.terminations)[:, 0].all()  # b_1 = 1
    redraw, _, _ = exp.rollout(jax.random.key(2), carry._replace(learner=carry.learner._replace(params=always)), 6, False, False)
    assert np.asarray(redraw.terminations).all() and len(np.unique(np.asarray(redraw.options))) == 3


def test_fit_executed_hands_em_the_clipped_torques():
    """With init_std = 30 N m about a third of the samples pass the ±30 N m motor limit:
    the transitions keep them as sampled, or clipped with `fit_executed`, on the same
    random stream (same states, same executed torques)."""
    task, lrn = learner()
    sampled = OptionsExperiment(task, lrn, 6, eval_contexts=2)
    executed = OptionsExperiment(task, dataclasses.replace(lrn, fit_executed=True), 6, eval_contexts=2)
    carry = sampled.init(0, HP)
    a, _, _ = sampled.rollout(jax.random.key(3), carry, 6, False, True)
    b, _, _ = executed.rollout(jax.random.key(3), carry, 6, False, True)
    raw, clip = np.asarray(a.actions), np.asarray(b.actions)
    lo, hi = task.action_low[0], task.action_high[0]
    assert (np.abs(raw) > hi).mean() > 0.1 and lo <= clip.min() and clip.max() <= hi
    np.testing.assert_array_equal(clip, np.clip(raw, lo, hi))
    np.testing.assert_array_equal(np.asarray(a.states), np.asarray(b.states))
    cfg = config.load("configs/options_pendulum.toml", {"algorithm.fit_executed": True})
    assert build.experiment(config.variants(cfg)["2 options"]).learner.fit_executed
    with pytest.raises(config.ConfigError, match="algorithm.fit_executed is read only by"):
        config.load("configs/pendulum_inf.toml", {"algorithm.fit_executed": True})


def test_greedy_decision_is_the_most_probable_one():
    _, lrn = learner(options=3)
    params = lrn.init(jax.random.key(0), HP).params
    params = params._replace(activation=params.activation.at[2, 0].set(5.0))  # option 2 favoured
    model = lrn.model
    s = jnp.array([0.3, -1.0])
    o, b, a = model.decide(jax.random.key(0), params, s, jnp.int32(0), True, greedy=True)
    assert int(o) == 2 and bool(b)
    np.testing.assert_allclose(a, params.policy.mean[2] + params.policy.gain[2] @ s, rtol=1e-6)
    o, b, _ = model.decide(jax.random.key(0), params, s, jnp.int32(1), False, greedy=True)
    assert int(o) == 1 and not bool(b)  # β = 0.1 < 1/2: option 1 goes on


def test_options_config_runs_and_a_seed_does_not_depend_on_its_batch():
    cfg = config.load("configs/options_pendulum.toml", {
        "iterations": 2, "samples_per_iteration": 4, "algorithm.max_steps": 20, "algorithm.options": 2,
    })
    exp = build.experiment(cfg)
    hp = build.hyperparameters(cfg, exp.learner)
    assert set(hp) == {"epsilon", "init_std", "init_mean_std"}
    both, _ = run(exp, np.arange(2), hp, 2)
    alone, _ = run(exp, np.arange(1, 2), hp, 2)
    for key in ("reward", "reward_eval", "kl", "log_likelihood"):
        assert np.isfinite(np.asarray(both[key])).all()
        np.testing.assert_array_equal(np.asarray(both[key])[:, 1], np.asarray(alone[key])[:, 0])


def test_em_iterations_belongs_to_the_options_setting():
    with pytest.raises(config.ConfigError, match="em_iterations"):
        config.load("configs/pendulum_inf.toml", {"algorithm.em_iterations": 3})
    dumped = config.load("configs/pendulum_inf.toml").algorithm.model_dump()
    assert "em_iterations" not in dumped  # saved runs' identities stay comparable
