"""Pruning turns the gating shares' random walk into an absorbing one (§2.8.1).

Two options, each already converged on its own goal of the bimodal bandit
(§2.4): both are equally good, yet every update still spends the KL budget ε,
so the gating shares p(o) move at random from iteration to iteration. With the
threshold p(o) < 1e-4 of §2.8.1 the walk is absorbing: once one share touches
the threshold the option is deleted although it sits on its own goal. Without
pruning (threshold 0) both options stay on their goals.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import hireps, registry

TASK = registry.make("bimodal")
GOALS = jnp.array([TASK.goal1, TASK.goal2])
SEEDS, ITERATIONS = 64, 40
HP = {"epsilon": 0.5, "kappa": 0.8, "init_std": 0.1, "init_mean_std": 0.0}


def converged_run(prune_threshold):
    """Per seed and iteration: the options' gating shares, activity and means,
    starting from option o on goal o with std 0.1 (shipped bimodal settings:
    N = 10, reuse 2, 2 forced samples per option, ε = 0.5, κ = 0.8)."""
    learner = hireps.HiREPS(2, 0, n_options=2, samples_per_iteration=10, reuse=2,
                            min_samples_per_option=2, prune_threshold=prune_threshold)
    n = learner.samples_per_iteration
    contexts = jnp.zeros((n, 0))

    def one_seed(key):
        state = learner.init(key, HP)
        state = state._replace(policy=state.policy._replace(mean=GOALS))

        def step(state, key):
            k_ask, k_rew = jax.random.split(key)
            actions, options = learner.ask(k_ask, state, contexts, HP)
            rewards = jax.vmap(TASK.reward, (0, None, 0, 0, None))(
                jax.random.split(k_rew, n), (), contexts, actions, state.iteration)
            state, _ = learner.tell(state, contexts, actions, options, rewards, HP)
            share = jnp.exp(learner.policy.log_gating(state.policy, contexts[:1]))[0]
            return state, (share, state.policy.active, state.policy.mean)

        return jax.lax.scan(step, state, jax.random.split(key, ITERATIONS))[1]

    keys = jax.random.split(jax.random.key(0), SEEDS)
    return jax.tree.map(np.asarray, jax.jit(jax.vmap(one_seed))(keys))


@pytest.fixture(scope="module")
def runs():
    return {t: converged_run(t) for t in (1e-4, 0.0)}


def on_goal(mean):
    """(S, T, O): option o's mean lies within 0.3 of goal o."""
    return np.linalg.norm(mean - np.asarray(GOALS), axis=-1) < 0.3


def test_shares_walk_although_both_options_are_converged(runs):
    share, active, mean = runs[0.0]
    assert on_goal(mean).all() and active.all()  # nothing to choose between the two
    log_odds = np.log(share[:, :5, 0] / share[:, :5, 1])
    assert np.median(np.abs(np.diff(log_odds, axis=1))) > 0.1  # the shares keep moving
    touched = (share.min(axis=-1) < 1e-4).any(axis=1)
    assert touched.mean() > 0.5, touched.mean()  # and reach the threshold in most seeds


def test_pruning_deletes_an_option_sitting_on_its_goal(runs):
    share, active, mean = runs[1e-4]
    lost = ~active[:, -1].all(axis=-1)
    assert lost.mean() > 0.5, lost.mean()
    assert np.all(np.diff(active.astype(int), axis=1) <= 0)  # absorbing: never comes back
    # the same seeds and draws: deleted exactly when the unpruned walk first touches 1e-4,
    # while the deleted option sits on its own goal
    free_share = runs[0.0][0]
    touched = free_share.min(axis=-1) < 1e-4
    np.testing.assert_array_equal(lost, touched.any(axis=1))
    first = np.argmax(touched, axis=1)
    np.testing.assert_array_equal(np.argmax(~active.all(axis=-1), axis=1)[lost], first[lost])
    dead = np.argmin(free_share[np.arange(SEEDS), first], axis=-1)
    assert on_goal(mean)[np.arange(SEEDS), first, dead][lost].all()
