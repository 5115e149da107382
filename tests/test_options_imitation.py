"""scripts/options_imitation.py (§3.5.1): EM on pendulum demonstrations raises the
log-likelihood, the imitated policy rolls out finitely, and the metric helpers."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import options as H
from hireps_jax import registry
from hireps_jax.experiment.verdicts import Est

_spec = importlib.util.spec_from_file_location(
    "options_imitation", Path(__file__).resolve().parents[1] / "scripts" / "options_imitation.py"
)
imit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(imit)


@pytest.mark.slow  # EM on the pendulum demonstrations and their rollouts
def test_em_on_five_demonstrations_raises_the_likelihood_and_rollouts_are_finite():
    with jax.enable_x64(True):
        task = registry.make("pendulum-torque")
        model = imit.build_model(3)
        k_demo, k_init, k_roll = imit.trial_keys(0, 1)
        states, actions, obs = imit.make_demonstrations(task, k_demo, 5)
        assert states.shape == (1, 5, 100, 2) and actions.shape == (1, 5, 100, 1)
        assert states.dtype == jnp.float64
        fit = imit.fit_trials(model, k_init, states, actions, iterations=10, init_scale=100.0)
        ll, pen = np.asarray(fit.log_likelihood[0]), np.asarray(fit.penalised[0])
        assert ll.shape == (11,) and np.isfinite(ll).all() and np.isfinite(pen).all()
        # EM never lowers the penalised log-likelihood (float64, relative tolerance)
        assert (np.diff(pen) >= -1e-9 * np.abs(pen[:-1])).all(), np.diff(pen)
        # the fitted model explains the demonstrations better than the initial one
        mask = jnp.ones((5, 100), bool)
        init = model.init(k_init[0], scale=100.0, dtype=jnp.float64)
        ll0 = float(H.posteriors(model, init, states[0], actions[0], mask).log_likelihood.sum())
        np.testing.assert_allclose(ll[0], ll0, rtol=1e-9)
        params = jax.tree.map(lambda x: x[0], fit.params)
        ll_fit = float(H.posteriors(model, params, states[0], actions[0], mask).log_likelihood.sum())
        assert ll_fit > ll0 + 100.0, (ll0, ll_fit)
        traj = imit.rollouts(model, fit.params, task, k_roll, 3)
        assert traj.states.shape == (1, 3, 100, 2) and traj.actions.shape == (1, 3, 100, 1)
        assert np.isfinite(np.asarray(traj.states)).all() and np.isfinite(np.asarray(traj.actions)).all()
        o = np.asarray(traj.options)
        assert ((o >= 0) & (o < 3)).all() and np.asarray(traj.terminations)[..., 0].all()
        np.testing.assert_allclose(imit.usage_counts(o, 3).sum(1), 1.0)


def test_sincos_state_round_trips_and_steps_like_the_task():
    with jax.enable_x64(True):
        task = registry.make("pendulum-torque")
        obs = jnp.array([[0.3, -2.0], [-3.0, 5.0]])
        np.testing.assert_allclose(imit.to_obs(imit.to_model(obs, "sincos"), "sincos"), obs, atol=1e-12)
        a = jnp.array([25.0])
        wrapped = imit.env_step_fn(task, "wrapped")(None, obs[0], a)
        periodic = imit.env_step_fn(task, "sincos")(None, imit.to_model(obs[0], "sincos"), a)
        np.testing.assert_allclose(imit.to_obs(periodic, "sincos"), wrapped, atol=1e-9)


def test_metric_helpers():
    # rise 100 from -200: the first k whose best later value is within 1 (1 %) of it
    ll = np.array([-200.0, -150.0, -110.0, -101.5, -100.5, -100.2, -100.0])
    assert imit.convergence_iteration(ll) == 4
    assert imit.convergence_iteration(np.full(5, -3.0)) == 0
    assert imit.convergence_iteration(np.array([-10.0, -5.0, -5.0, -1.0])) == 3  # a late jump counts
    p, lo, hi = imit.wilson(0, 10)[:3]
    assert p == 0.0 and lo == 0.0 and abs(hi - 0.2775) < 1e-3
    p, lo, hi = imit.wilson(9, 10)[:3]
    assert abs(lo - 0.5958) < 1e-3 and abs(hi - 0.9821) < 1e-3
    def share_verdict(lo, hi):
        return imit.verdict(Est(0.5, lo, hi, True), low=0.5)

    assert share_verdict(0.6, 0.98) == "holds" and share_verdict(0.0, 0.28) == "does not hold"
    assert share_verdict(0.3, 0.8) == "not decided"
    theta = np.zeros((2, 100))
    theta[1, -5] = 0.5
    np.testing.assert_array_equal(imit.swings_up(theta), [True, False])


def test_default_output_is_runs_not_the_committed_results():
    root = Path(__file__).resolve().parents[1]
    assert imit.parser().parse_args([]).out == root / "runs" / "options_imitation"
    assert not imit.parser().parse_args([]).out.is_relative_to(root / "results")
    assert imit.parser().parse_args(["--out", "results/x"]).out == Path("results/x")  # only when asked
    readme = (root / "README.md").read_text()
    commands = [line for line in readme.splitlines() if "scripts/options_imitation.py" in line and "--out" in line]
    assert commands and all("--out results/" not in line for line in commands)
