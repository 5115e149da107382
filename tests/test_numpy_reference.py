"""The NumPy/SciPy reference of scripts/numpy_hireps.py is the algorithm of
`HiREPS.update`: fed the same samples and the same old policy, both give the same
dual solution (η, ξ, κ̃), weights (eq. 2.16) and fitted policy (float32 JAX vs
float64 NumPy)."""

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import hireps
from hireps_jax.hireps import _insert

_SPEC = importlib.util.spec_from_file_location(
    "numpy_hireps", Path(__file__).resolve().parents[1] / "scripts" / "numpy_hireps.py"
)
nh = sys.modules.setdefault("numpy_hireps", importlib.util.module_from_spec(_SPEC))
_SPEC.loader.exec_module(nh)


def _reference_policy(params) -> "nh.Policy":
    active = np.asarray(params.active)
    logits = np.asarray(params.gating, np.float64)[:, 0]
    log_gate = np.where(active, logits - np.log(np.sum(np.exp(logits[active]))), -np.inf)
    return nh.Policy(log_gate, np.asarray(params.mean, np.float64),
                     np.asarray(params.cov, np.float64), active.copy())


@pytest.mark.parametrize("options, dim, samples", [(1, 10, 10), (20, 10, 50)])
def test_update_matches_hireps(options, dim, samples):
    if options == 1:
        learner = hireps.reps(dim, samples_per_iteration=samples)
    else:
        learner = hireps.HiREPS(dim, n_options=options, samples_per_iteration=samples)
    hp = {**learner.hyperparameters(), "epsilon": 1.0, "init_mean_std": float(options > 1)}
    ref = nh.Reference.from_learner(learner, hp)
    key = jax.random.PRNGKey(3)
    state = learner.init(key, hp)
    target = 0.5 * np.random.default_rng(0).standard_normal(dim).astype(np.float32)
    ask = jax.jit(lambda k, p: learner.ask(k, state._replace(policy=p), jnp.zeros((samples, 0)), hp))
    update = jax.jit(learner.update)
    policy, xis = state.policy, []
    for it in range(3):
        actions, opts = ask(jax.random.fold_in(key, it), policy)
        rewards = -jnp.sum((jnp.clip(actions, -3.0, 3.0) - target) ** 2, axis=1)
        buffer, _ = _insert(state.buffer, state.cursor, jnp.zeros((samples, 0)), actions, rewards,
                            opts)
        new, sol = update(policy, buffer, hp)
        r_new, r_sol = ref.update(_reference_policy(policy), np.asarray(actions, np.float64),
                                  np.asarray(rewards, np.float64))
        assert bool(sol.entropy_fallback) == r_sol.fallback
        np.testing.assert_allclose(float(sol.eta), r_sol.eta, rtol=5e-4)
        np.testing.assert_allclose(float(sol.xi), r_sol.xi, rtol=5e-4, atol=1e-4)
        np.testing.assert_allclose(float(sol.kappa), r_sol.kappa, rtol=1e-5)
        np.testing.assert_allclose(np.exp(np.asarray(sol.log_weights)), np.exp(r_sol.log_weights),
                                   atol=2e-5)
        np.testing.assert_array_equal(np.asarray(new.active), r_new.active)
        fitted = _reference_policy(new)
        np.testing.assert_allclose(np.exp(fitted.log_gate), np.exp(r_new.log_gate), atol=1e-5)
        np.testing.assert_allclose(np.asarray(new.mean), r_new.mean, atol=1e-4)
        np.testing.assert_allclose(np.asarray(new.cov), r_new.cov, atol=1e-4)
        xis.append(r_sol.xi)
        policy = new
    if options > 1:  # the entropy bound was active in some update (ξ > 0)
        assert max(xis) > 1e-3


def test_reference_rejects_settings_it_does_not_cover():
    with pytest.raises(ValueError, match="context_dim"):
        nh.Reference.from_learner(hireps.HiREPS(2, context_dim=1, n_options=2),
                                  {"epsilon": 1.0, "kappa": 0.9})
