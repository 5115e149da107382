"""The batched runner: a seed's learning curve is a function of the seed and its
hyperparameters only, and failures name the sweep point, seed and iteration.

Chunking and interrupt-and-resume reproduce a run bit for bit. Neighbours in the
batch (other seeds, other sweep points) change neither the random streams nor
the algorithm, but XLA compiles the (P, S) batch for its size, so some sums may
round differently than for a lone seed. With LLVM at -O0 (tests/conftest.py)
the 2 × 3 batch below is bit-identical to the lone runs; at XLA's default level
only its evaluation return differs (by ~1e-10), and on a contextual task the
M-step's weighted sums differ by an ulp, which the learning dynamics amplify to
~1e-7 within 12 iterations. Those comparisons therefore use a tolerance.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_envs.bandit import QuadraticBandit
from hireps_jax import hireps
from hireps_jax.experiment import runner

NAN_FROM = 1000  # the determinism runs stay far below it
ITERATIONS = 12


@dataclasses.dataclass(frozen=True)
class FlakyQuadratic(QuadraticBandit):
    """The quadratic bandit, except that from iteration NAN_FROM on the reward
    is NaN for the seeds whose task state (one uniform draw per seed) exceeds 1/2."""

    def init(self, key):
        return jax.random.uniform(key)

    def reward(self, key, task_state, context, action, iteration):
        r = super().reward(key, task_state, context, action, iteration)
        return jnp.where((iteration >= NAN_FROM) & (task_state > 0.5), jnp.nan, r)


TASK = FlakyQuadratic(action_dim=1)
# reuse = 2: the sample buffer outlives an iteration, so resuming must carry it
LEARNER = hireps.reps(1, samples_per_iteration=10, reuse=2, solver="optax", init_mean=(-1.0,))
EXP = runner.Experiment(TASK, LEARNER, LEARNER.samples_per_iteration, eval_contexts=4)
EPSILONS = (0.5, 1.0)


def hp(eps):
    return {**LEARNER.hyperparameters(), "epsilon": eps}


def flagged(seed):
    return float(EXP.init(seed, {k: jnp.float32(v) for k, v in hp(1.0).items()}).task) > 0.5


def _pick_seeds():
    """Three seeds of which only the middle one turns NaN from NAN_FROM on."""
    ok, bad = [], []
    for seed in range(100):
        (bad if flagged(seed) else ok).append(seed)
        if len(ok) >= 2 and bad:
            return np.array([ok[0], bad[0], ok[1]])
    raise AssertionError("no suitable seeds")


@pytest.fixture(scope="module")
def seeds():
    return _pick_seeds()


@pytest.fixture(scope="module")
def alone(seeds):
    """run() of one seed and one sweep point, memoised by (seed, epsilon, chunk)."""
    memo = {}

    def get(seed, eps, chunk=3):
        if (seed, eps, chunk) not in memo:
            memo[seed, eps, chunk] = runner.run(EXP, [seed], hp(eps), ITERATIONS, chunk=chunk)
        return memo[seed, eps, chunk]

    return get


@pytest.fixture(scope="module")
def batch(seeds):
    """All seeds × both sweep points in one run."""
    return runner.run(EXP, seeds, hp(np.array(EPSILONS)), ITERATIONS, chunk=3)


def assert_same(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].shape == b[key].shape, key
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def assert_close(a, b, what=""):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind in "biu":  # counts, flags, keys: exact
        np.testing.assert_array_equal(a, b, err_msg=what)
    else:
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5, err_msg=what)


def metrics_at(metrics, p, s):
    return {k: v[p : p + 1, s : s + 1] for k, v in metrics.items()}


def carry_at(carry, p, s):
    return jax.tree.map(lambda x: np.asarray(x)[p : p + 1, s : s + 1], carry)


def test_learning_happens(alone, seeds):
    """Guard against a vacuous comparison: the runs learn and the solver converges."""
    metrics, _ = alone(int(seeds[0]), 1.0)
    assert metrics["reward"].shape == (1, 1, ITERATIONS)
    assert np.all(metrics["converged"])
    assert np.mean(metrics["reward"][0, 0, -3:]) > np.mean(metrics["reward"][0, 0, :3])
    assert len(np.unique(metrics["eta"])) == ITERATIONS


def test_chunk_size_does_not_change_a_seed(alone, seeds):
    seed = int(seeds[1])
    m3, c3 = alone(seed, 1.0, chunk=3)
    m10, c10 = alone(seed, 1.0, chunk=10)  # chunks of 10 and 2
    assert_same(m3, m10)
    jax.tree.map(np.testing.assert_array_equal, c3, c10)


def test_interrupt_and_resume_equals_uninterrupted(alone, seeds):
    seed = int(seeds[1])
    first, carry = runner.run(EXP, [seed], hp(1.0), 6, chunk=3)
    rest, carry = runner.run(EXP, [seed], hp(1.0), ITERATIONS, chunk=3, carry=carry, start=6)
    resumed = {k: np.concatenate([first[k], rest[k]], axis=2) for k in first}
    for chunk in (3, 10):
        metrics, final = alone(seed, 1.0, chunk=chunk)
        assert_same(resumed, metrics)
        jax.tree.map(np.testing.assert_array_equal, carry, final)


def test_seeds_and_sweep_points_beside_do_not_change_a_seed(alone, seeds, batch):
    """Every (sweep point, seed) of a 2 × 3 batch equals that seed run alone at that point:
    neither the other seeds nor the other hyperparameter values leak into it. Exact where
    no float rounding is involved; otherwise to 1e-5 abs + 1e-4 rel (the ulp differences of
    the batched program stay below 1e-6 over 12 iterations; the KL is only determined to
    the solver tolerance 1e-5). A leak (wrong key, wrong hp) shows as O(1e-2)."""
    metrics, carry = batch
    assert metrics["reward"].shape == (len(EPSILONS), len(seeds), ITERATIONS)
    for p, eps in enumerate(EPSILONS):
        for s, seed in enumerate(seeds):
            ref, ref_carry = alone(int(seed), eps)
            got = metrics_at(metrics, p, s)
            assert got.keys() == ref.keys()
            # before the first update: same key, same initial policy -> equal up to the
            # rounding of batched kernels (1 ulp)
            np.testing.assert_allclose(got["reward"][..., 0], ref["reward"][..., 0], rtol=1e-6)
            for key in ref:
                assert_close(got[key], ref[key], key)
            jax.tree.map(assert_close, carry_at(carry, p, s), ref_carry)
    # the sweep points share the seeds' random streams, yet learn differently
    assert not np.allclose(metrics["eta"][0], metrics["eta"][1], rtol=1e-2)
    assert np.all(metrics["kl"][0] <= EPSILONS[0] + 1e-3) and np.all(metrics["kl"][1] <= EPSILONS[1] + 1e-3)
    # and the seeds differ from each other
    assert not np.allclose(metrics["reward"][:, 0], metrics["reward"][:, 2], rtol=1e-2)


def test_nan_reward_raises_solver_error_naming_seed_and_iteration(seeds, batch):
    _, carry = batch  # resume the batch just before the task turns NaN for seeds[1]
    with pytest.raises(runner.SolverError) as err:
        runner.run(EXP, seeds, hp(np.array(EPSILONS)), NAN_FROM + 2, chunk=3, carry=carry,
                   start=NAN_FROM - 1, labels=["eps=0.5", "eps=1.0"])
    msg = str(err.value)
    assert f"seed {int(seeds[1])}," in msg
    assert f"iteration {NAN_FROM}:" in msg  # the chunk started at NAN_FROM - 1
    assert "'eps=0.5'" in msg
    assert flagged(int(seeds[1])) and not flagged(int(seeds[0])) and not flagged(int(seeds[2]))
