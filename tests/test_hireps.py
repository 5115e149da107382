"""Episodic HiREPS (Table 2.1) and REPS as its O = 1, entropy-off case."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import registry
from hireps_jax import dual, hireps
from hireps_jax import features as F
from hireps_jax.experiment import runner
from hireps_jax.policies import PolicyParams

jit0 = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})

QUADRATIC = registry.make("quadratic", action_dim=1)  # r(a) = -(a - a*)², a* fixed by the task seed
A_STAR = float(QUADRATIC.optimum(jnp.zeros(0))[0])
REPS = hireps.reps(1, samples_per_iteration=10, init_mean=(-1.0,))  # start ≈ 1 away from a*
SEEDS = np.arange(5)


@pytest.fixture(scope="module")
def reps_run():
    exp = runner.Experiment(QUADRATIC, REPS, REPS.samples_per_iteration)
    return runner.run(exp, SEEDS, REPS.hyperparameters(), 30, chunk=30)


def test_reps_reaches_the_quadratic_optimum(reps_run):
    metrics, carry = reps_run
    mean = np.asarray(carry.learner.policy.mean)[0, :, 0, 0]  # (P, S, O, da) -> per seed
    assert abs(A_STAR + 1.0) > 0.5  # the optimum is not where the search starts
    assert np.all(np.abs(mean - A_STAR) < 0.05), (mean, A_STAR)
    assert np.all(metrics["reward_eval"][0, :, -1] > -0.05**2)
    assert np.all(metrics["converged"])
    eps = REPS.hyperparameters()["epsilon"]
    assert np.all(metrics["kl"] <= eps + 1e-3)  # KL bound of every update (float32: 1e-3)
    assert np.all(np.abs(metrics["kl"][0, :, :5] - eps) <= 1e-3)  # binding while learning
    assert np.all(metrics["xi"] == 0.0) and np.all(metrics["active_options"] == 1)


def test_hireps_one_option_without_entropy_is_reps(reps_run):
    """reps() is exactly the HiREPS configuration O = 1, entropy "off": same static
    structure (so the same program) and bit-identical learning curves."""
    explicit = hireps.HiREPS(action_dim=1, context_dim=0, n_options=1, entropy="off",
                             samples_per_iteration=10, init_mean=(-1.0,))
    assert explicit == REPS and hash(explicit) == hash(REPS)
    exp = runner.Experiment(QUADRATIC, explicit, explicit.samples_per_iteration)
    metrics, carry = runner.run(exp, SEEDS, explicit.hyperparameters(), 30, chunk=30)
    ref_metrics, ref_carry = reps_run
    assert metrics.keys() == ref_metrics.keys()
    for key in metrics:
        np.testing.assert_array_equal(metrics[key], ref_metrics[key], err_msg=key)
    jax.tree.map(np.testing.assert_array_equal, carry, ref_carry)


# --- direct learner loops (no runner) ----------------------------------------------------------


def learn(learner, task, hp, state, key, iterations):
    """`iterations` ask/tell steps; returns the final state and, per step, the active mask
    before the step, the sampled options and the update's info."""
    n = learner.samples_per_iteration

    def step(state, key):
        k_ask, k_rew = jax.random.split(key)
        contexts = jnp.zeros((n, 0))
        actions, options = learner.ask(k_ask, state, contexts, hp)
        rewards = jax.vmap(task.reward, (None, None, 0, 0, None))(k_rew, (), contexts, actions, 0)
        new, info = learner.tell(state, contexts, actions, options, rewards, hp)
        return new, (state.policy.active, options, info)

    return jax.lax.scan(step, state, jax.random.split(key, iterations))


def hp_of(learner, **over):
    return {k: jnp.float32(v) for k, v in {**learner.hyperparameters(), **over}.items()}


def test_pruning_keeps_the_floor_of_min_options():
    learner = hireps.HiREPS(2, n_options=6, min_options=2, prune_threshold=0.3,
                            samples_per_iteration=12, solver="optax")
    hp = hp_of(learner, init_mean_std=1.5)
    task = registry.make("bimodal")
    state = learner.init(jax.random.PRNGKey(0), hp)
    _, (active, options, info) = jit0(learn, static_argnums=(0, 1, 5))(
        learner, task, hp, state, jax.random.PRNGKey(1), 6)
    active, options = np.asarray(active), np.asarray(options)
    count = np.asarray(info["active_options"])
    assert np.all(count >= 2)  # never below min_options
    # priors sum to one: at most 3 of them reach 0.3, so pruning cuts at once from 6 options
    assert np.all(count <= 3) and np.all(np.diff(count) <= 0)
    assert np.all(active[1:] <= active[:-1])  # a pruned option never comes back
    np.testing.assert_array_equal(active[1:].sum(1), count[:-1])
    assert np.all(active[np.arange(6)[:, None], options])  # only active options are sampled
    assert np.all(np.asarray(info["converged"]))


def _pruned(learner, priors, active=None):
    o = len(priors)
    active = np.ones(o, bool) if active is None else np.asarray(active)
    policy = PolicyParams(
        gating=jnp.asarray(np.log(priors)[:, None], jnp.float32),  # constant gating: π(o) = prior
        mean=jnp.zeros((o, 1)), gain=jnp.zeros((o, 1, 0)), cov=jnp.ones((o, 1, 1)),
        active=jnp.asarray(active),
    )
    b = learner.buffer_size
    buffer = hireps.Buffer(jnp.zeros((b, 0)), jnp.zeros((b, 1)), jnp.zeros(b), jnp.zeros(b, jnp.int32),
                           jnp.ones(b, bool))
    return np.asarray(learner.prune(policy, buffer).active)


def test_prune_removes_options_with_tiny_prior():
    learner = hireps.HiREPS(1, n_options=6, min_options=2, prune_threshold=1e-3)
    priors = np.array([0.4, 0.3, 0.2, 0.09989, 1e-5, 1e-4])
    np.testing.assert_array_equal(_pruned(learner, priors), [1, 1, 1, 1, 0, 0])


def test_prune_floor_keeps_the_most_probable_active_options():
    learner = hireps.HiREPS(1, n_options=6, min_options=2, prune_threshold=0.3)
    priors = np.array([0.25, 0.1, 0.22, 0.18, 0.15, 0.1])  # all below the threshold
    np.testing.assert_array_equal(_pruned(learner, priors), [1, 0, 1, 0, 0, 0])
    # the floor counts active options only: option 0 is already pruned
    np.testing.assert_array_equal(_pruned(learner, priors, [0, 1, 1, 1, 1, 1]), [0, 0, 1, 1, 0, 0])
    # options above the threshold are all kept, however many
    learner = hireps.HiREPS(1, n_options=6, min_options=1, prune_threshold=0.14)
    np.testing.assert_array_equal(_pruned(learner, priors), [1, 0, 1, 1, 1, 0])


@pytest.mark.parametrize("active", [(1, 1, 1), (1, 1, 0)])
def test_min_samples_per_option_in_ask(active):
    kw = dict(action_dim=2, n_options=3, samples_per_iteration=10)
    forced, free = hireps.HiREPS(min_samples_per_option=3, **kw), hireps.HiREPS(**kw)
    state = forced.init(jax.random.PRNGKey(0), hp_of(forced))
    policy = state.policy._replace(gating=jnp.array([[10.0], [-10.0], [-10.0]]),  # π(0) ≈ 1
                                   active=jnp.asarray(active, bool))
    state = state._replace(policy=policy)
    contexts = jnp.zeros((10, 0))
    keys = jax.random.split(jax.random.PRNGKey(0), 8)

    def draw(learner):
        ask = jax.vmap(lambda k: learner.ask(k, state, contexts, None)[1])
        return np.asarray(jit0(ask)(keys))

    for options in draw(forced):
        count = np.bincount(options, minlength=3)
        assert np.all(count[np.asarray(active, bool)] >= 3), count
        assert count[~np.asarray(active, bool)].sum() == 0, count
    assert np.all(draw(free) == 0)  # without the minimum, option 0 takes every sample


def test_hard_assignment_weights_only_the_generating_option():
    learner = hireps.HiREPS(2, n_options=3, assignment="hard", samples_per_iteration=12, solver="optax")
    hp = hp_of(learner, init_mean_std=1.5)
    state = learner.init(jax.random.PRNGKey(2), hp)
    # option 2 is (practically) never drawn: π(2) = e^-30 / (2 + e^-30)
    state = state._replace(policy=state.policy._replace(gating=jnp.array([[0.0], [0.0], [-30.0]])))
    task = registry.make("bimodal")
    contexts = jnp.zeros((12, 0))
    actions, options = learner.ask(jax.random.PRNGKey(3), state, contexts, hp)
    rewards = jax.vmap(task.reward, (None, None, 0, 0, None))(jax.random.PRNGKey(4), (), contexts, actions, 0)
    actions, options = np.asarray(actions), np.asarray(options)
    assert set(options) == {0, 1}

    buffer, _ = hireps._insert(state.buffer, state.cursor, contexts, actions, rewards, options)
    log_resp, valid = learner._responsibilities(state.policy, buffer)
    onehot = np.eye(3, dtype=bool)[options]
    np.testing.assert_array_equal(np.asarray(valid), onehot)
    np.testing.assert_array_equal(np.asarray(log_resp)[onehot], 0.0)  # p̃ = 1 for the generator
    # eq. 2.16 at any (η, ξ, θ): zero weight wherever p̃ = 0
    problem = dual.DualProblem(buffer.rewards, log_resp, valid, jnp.zeros((12, 0)), buffer.valid,
                               jnp.float32(1.0), jnp.float32(0.0))
    z = np.asarray(dual._logits(problem, jnp.float32(0.7), jnp.float32(2.0), jnp.zeros(0)))
    assert np.all(z[~onehot] == -np.inf) and np.all(np.isfinite(z[onehot]))

    new, info = jit0(learner.tell)(state, contexts, jnp.asarray(actions), jnp.asarray(options), rewards, hp)
    assert bool(info["converged"]) and float(info["entropy"]) == 0.0
    mean, cov = np.asarray(new.policy.mean), np.asarray(new.policy.cov)
    for o in (0, 1):  # each fit is a weighted average of the option's own samples only
        own = actions[options == o]
        assert np.all(mean[o] >= own.min(0) - 1e-5) and np.all(mean[o] <= own.max(0) + 1e-5)
    # the option without samples keeps its parameters, gets no gating mass and is pruned
    np.testing.assert_array_equal(mean[2], np.asarray(state.policy.mean[2]))
    np.testing.assert_array_equal(cov[2], np.asarray(state.policy.cov[2]))
    np.testing.assert_array_equal(np.asarray(new.policy.active), [True, True, False])


# --- numerical edge cases ----------------------------------------------------------------------


def _three_options(entropy, kappa, **kw):
    learner = hireps.HiREPS(2, n_options=3, samples_per_iteration=12, entropy=entropy, **kw)
    hp = hp_of(learner, init_mean_std=1.0, kappa=kappa)
    state = learner.init(jax.random.PRNGKey(0), hp)
    contexts = jnp.zeros((12, learner.context_dim))
    actions, options = learner.ask(jax.random.PRNGKey(1), state, contexts, hp)
    return learner, hp, state, contexts, actions, options


@pytest.mark.parametrize("entropy,kappa", [("relative", 0.5), ("absolute", 0.2)])
@pytest.mark.parametrize("reward", [0.0, 3.7])
def test_constant_rewards_keep_the_entropy_bound(entropy, kappa, reward):
    """All rewards equal: the update still meets E_w[H(p̃)] ≤ κ̃ (eq. 2.10/2.11) and
    KL ≤ ε, reports converged and keeps the bound (no fallback)."""
    learner, hp, state, contexts, actions, options = _three_options(entropy, kappa)
    log_resp, valid = learner._responsibilities(
        state.policy, hireps._insert(state.buffer, state.cursor, contexts, actions,
                                     jnp.zeros(12), options)[0])
    h_q = float(-jnp.sum(jnp.where(valid, jnp.exp(log_resp) * log_resp, 0.0)) / 12)
    bound = kappa * h_q if entropy == "relative" else kappa
    assert bound < h_q - 0.05  # binding: the weights w = q p̃ would break it
    _, info = jit0(learner.tell)(state, contexts, actions, options, jnp.full(12, reward), hp)
    assert bool(info["converged"]) and not bool(info["entropy_fallback"])
    np.testing.assert_allclose(float(info["kappa_abs"]), bound, rtol=1e-5)
    assert float(info["entropy"]) <= bound + 1e-3
    assert float(info["kl"]) <= float(hp["epsilon"]) + 1e-3


def test_too_few_samples_for_the_value_features_fail_with_the_fields_named():
    """N ≤ dv + 1: Σ w_i = 1 and Σ w_i φ_i = φ̂ have the single solution w_i = 1/N (NumPy:
    [1, φ] has full row rank), which the dual cannot reach; the update refuses."""
    squared = F.Concat((F.Squared(),))  # 5 features of a 2-d context
    rng = np.random.default_rng(0)
    phi = np.asarray(jax.vmap(squared)(jnp.asarray(rng.standard_normal((6, 2)), jnp.float32)))
    assert np.linalg.matrix_rank(np.hstack([np.ones((6, 1)), phi])) == 6
    for n, fails in [(6, True), (7, False)]:
        learner = hireps.HiREPS(1, context_dim=2, n_options=2, samples_per_iteration=n,
                                value_features=squared)
        hp = hp_of(learner, init_mean_std=1.0)
        state = learner.init(jax.random.PRNGKey(0), hp)
        contexts = jnp.asarray(rng.standard_normal((n, 2)), jnp.float32)
        actions, options = learner.ask(jax.random.PRNGKey(1), state, contexts, hp)
        args = (state, contexts, actions, options, jnp.asarray(rng.standard_normal(n), jnp.float32), hp)
        if fails:
            with pytest.raises(ValueError, match=r"samples_per_iteration = 6 .* 5 value "
                               r"features.*samples_per_iteration >= 7"):
                jit0(learner.tell)(*args)
        else:
            _, info = jit0(learner.tell)(*args)
            assert np.isfinite(float(info["kl"]))


def test_non_finite_reward_in_tell_names_the_samples():
    learner, hp, state, contexts, actions, options = _three_options("relative", 0.9)
    rewards = jnp.arange(12.0).at[3].set(jnp.nan).at[7].set(-jnp.inf)
    with pytest.raises(ValueError, match=r"rewards has 2 non-finite entries, at sample "
                       r"indices \[3, 7\] \(values \[nan, -inf\]\)"):
        learner.tell(state, contexts, actions, options, rewards, hp)
    # traced (as the runner calls it, which raises TaskError on its own) it stays pure
    new, info = jit0(learner.tell)(state, contexts, actions, options, rewards, hp)
    assert not np.isfinite(float(info["eta"]))
    # finite rewards pass the eager check
    _, info = learner.tell(state, contexts, actions, options, jnp.arange(12.0), hp)
    assert bool(info["converged"])


# --- constructor checks ---------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs,field", [
    (dict(n_options=0), "n_options"),
    (dict(n_options=3, min_samples_per_option=4, samples_per_iteration=10), "min_samples_per_option"),
    (dict(value_features=F.Concat((F.Linear(), F.Constant()))), "value_features"),
    (dict(min_options=3, n_options=2), "min_options"),
    (dict(init_mean=(0.0, 0.0, 0.0)), "init_mean"),
])
def test_constructor_rejects_bad_configurations(kwargs, field):
    with pytest.raises(ValueError, match=field):
        hireps.HiREPS(action_dim=2, context_dim=1, **kwargs)
