"""Baselines (CMA-ES, xNES, SNES, PI^BB) on a 5-D quadratic bandit."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax.baselines import PIBB, EvosaxLearner

DIM, N, SEEDS, TOL = 5, 10, 4, 1e-2
OPTIMUM = jnp.array([0.5, -0.3, 0.8, -0.6, 0.2])

# name -> (learner, iterations allowed to get the mean within TOL of the optimum,
#          leading iterations in which a seed alone and in a batch agree to rtol 1e-5)
#
# XLA compiles the batched and the single-seed graph differently (fusion, and
# divisions rewritten as multiplications by a reciprocal), so the two can differ
# by an ulp. xNES, SNES and PI^BB stay equal for the whole run. CMA-ES samples along the
# eigenvectors of C, which are ill-determined while C is nearly isotropic, and
# amplifies those ulps to ~1e-5 within about 4 iterations; its check is limited
# to the first 2 (enough to expose any coupling between seeds).
CASES = {
    "cma_es": (EvosaxLearner("cma_es", DIM, N), 60, 2),
    "xnes": (EvosaxLearner("xnes", DIM, N), 100, None),
    "snes": (EvosaxLearner("snes", DIM, N), 70, None),
    "pibb": (PIBB(DIM), 200, None),
}


# LLVM optimisation barely matters for these small programs but triples compile time.
jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


def reward(actions):
    return -jnp.sum((actions - OPTIMUM) ** 2, axis=-1)


def learn(learner, iterations, key, hp):
    """Per-iteration mean action (iterations, DIM) and step size of one seed."""
    contexts = jnp.zeros((N, 0))
    init_key, key = jax.random.split(key)

    def iteration(state, key):
        actions, aux = learner.ask(key, state, contexts, hp)
        state, info = learner.tell(state, contexts, actions, aux, reward(actions), hp)
        return state, (learner.mean_action(state, contexts)[0], info["step_size"])

    _, trajectory = jax.lax.scan(iteration, learner.init(init_key, hp), jax.random.split(key, iterations))
    return trajectory


@pytest.mark.parametrize("name", CASES)
def test_reaches_optimum_and_vmap_matches_single_seed(name):
    learner, iterations, exact = CASES[name]
    hp = {k: jnp.asarray(v) for k, v in learner.hyperparameters().items()}
    keys = jax.random.split(jax.random.key(0), SEEDS)
    batched_hp = {k: jnp.full((SEEDS,), v) for k, v in hp.items()}  # hp traced per seed too

    run = lambda key, hp: learn(learner, iterations, key, hp)  # noqa: E731
    means, step_sizes = jit(jax.vmap(run))(keys, batched_hp)
    assert means.shape == (SEEDS, iterations, DIM) and step_sizes.shape == (SEEDS, iterations)
    error = jnp.linalg.norm(means[:, -1] - OPTIMUM, axis=-1)
    assert jnp.all(error < TOL), f"{name}: distances to optimum {error} after {iterations} iterations"

    alone_means, alone_steps = jit(run)(keys[1], hp)
    np.testing.assert_allclose(alone_means[:exact], means[1, :exact], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(alone_steps[:exact], step_sizes[1, :exact], rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("algorithm", ["cma_es", "xnes", "snes"])
def test_initial_samples_have_init_std(algorithm):
    learner = EvosaxLearner(algorithm, 3, 4000, init_mean=(1.0, 0.0, -1.0))
    hp = {"init_std": jnp.asarray(0.3)}

    @jit
    def first_samples(key):
        init_key, ask_key = jax.random.split(key)
        return learner.ask(ask_key, learner.init(init_key, hp), jnp.zeros((4000, 0)), hp)[0]

    actions = np.asarray(first_samples(jax.random.key(1)))
    np.testing.assert_allclose(actions.mean(0), [1.0, 0.0, -1.0], atol=0.03)
    np.testing.assert_allclose(actions.std(0), 0.3, rtol=0.05)


def test_population_size_must_match_samples():
    learner = EvosaxLearner("cma_es", DIM, N)
    hp = learner.hyperparameters()
    actions = jnp.zeros((N - 1, DIM))  # the sizes are checked before the state is used
    with pytest.raises(ValueError, match="population_size=10"):
        learner.ask(jax.random.key(1), None, jnp.zeros((N + 2, 0)), hp)
    with pytest.raises(ValueError, match="population_size=10"):
        learner.tell(None, jnp.zeros((N - 1, 0)), actions, None, reward(actions), hp)
    with pytest.raises(ValueError, match="unknown algorithm"):
        EvosaxLearner("nes", DIM, N)


def test_pibb_samples_an_ill_conditioned_covariance():
    """Σ as PI^BB's update leaves it (eigenvalues floored at min_var = 1e-6 under a
    largest of 100): float32 Cholesky of it returns NaN, the samples stay finite
    and have that covariance."""
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    cov = jnp.asarray(q * np.array([100.0, 30.0, 1e-2, 1e-6, 1e-6, 1e-6]) @ q.T, jnp.float32)
    lam, vec = jnp.linalg.eigh(0.5 * (cov + cov.T))
    cov = (vec * jnp.maximum(lam, 1e-6)) @ vec.T
    assert not bool(jnp.all(jnp.isfinite(jnp.linalg.cholesky(cov))))
    learner = PIBB(6)
    state = learner.init(jax.random.PRNGKey(0), learner.hyperparameters())._replace(cov=cov)
    samples, _ = learner.ask(jax.random.PRNGKey(1), state, jnp.zeros((20000, 0)), {})
    assert bool(jnp.all(jnp.isfinite(samples)))
    np.testing.assert_allclose(np.cov(np.asarray(samples).T), np.asarray(cov), atol=2.0)
