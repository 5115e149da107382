"""The learners of §4.6.1 beside REPS (Bayesian Policy Gradient, MaxEnt IRL), the DMP
via-point tasks they run on, and the DMP pendulum of §4.6.2."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import registry
from hireps_jax.arl import irl
from hireps_jax.baselines.bpg import BPG, BPGState


def test_via_point_reward_outcomes_and_exact_demonstrations():
    for k in (1, 2):
        task = registry.make("viapoint-dmp", via_points=k)
        steps, points = task.via
        a = jax.random.uniform(jax.random.PRNGKey(k), (20,), minval=-1, maxval=1)
        path = task.trajectory(a)
        np.testing.assert_allclose(path[0], 0.0, atol=1e-7)
        o = task.outcome(None, a)
        np.testing.assert_allclose(o, path[np.array(steps)].reshape(-1))
        gaps = np.linalg.norm(np.asarray(o).reshape(-1, 2) - np.asarray(points), axis=1)
        assert float(task.outcome_reward(o)) == pytest.approx(1000 - 100 * gaps.sum(), rel=1e-6)
        # the outcome is affine in the parameters: one Gauss-Newton step hits any target
        exact = irl.demonstrate(task, points.reshape(-1), jnp.zeros(20))
        assert float(task.outcome_reward(task.outcome(None, exact))) == pytest.approx(1000.0, abs=1e-2)
        targets = jax.vmap(task.demonstration_target)(jax.random.split(jax.random.PRNGKey(0), 200))
        off = np.linalg.norm(np.asarray(targets).reshape(200, k, 2) - np.asarray(points), axis=-1)
        assert off.max() <= 0.1 and off.max() > 0.08  # "at most 0.1 units away", the disc is filled
        points_drawn, marks = task.scene(None, a)
        assert points_drawn.shape == (101, 1, 2) and marks.shape == (k + 1, 2)
    with pytest.raises(registry.TaskParamError, match="via_points must be 1 or 2"):
        registry.make("viapoint-dmp", via_points=3)


def test_dmp_pendulum_needs_a_pre_swing_and_scores_phi1():
    task = registry.make("pendulum-dmp")
    plant = task.plant
    assert plant.mass * plant.gravity * plant.length > task.max_torque  # no direct swing-up (§4.6.2)
    rest = jnp.zeros(11)
    np.testing.assert_allclose(task.angles(rest), 0.0, atol=1e-6)  # hanging still
    assert float(task.outcome_reward(task.outcome(None, rest))) == pytest.approx(-500.0, abs=1e-3)
    direct = rest.at[10].set(jnp.pi)  # track the upright goal straight away
    q = np.asarray(task.angles(direct))
    assert np.abs(q).max() < 2.0  # the torque limit stops it short of upright
    a = jax.random.normal(jax.random.PRNGKey(0), (11,)) * 2
    o = task.outcome(None, task.clip(a))
    q = task.angles(task.clip(a))
    assert q.shape == (250,)
    assert float(o[0]) == pytest.approx(-float(jnp.sum(1 - jnp.cos(q + jnp.pi))), rel=1e-6)
    assert -500.0 <= float(o[0]) <= 0.0
    points, marks = task.scene(None, task.clip(a))
    assert points.shape == (251, 2, 2) and marks.shape == (1, 2)
    np.testing.assert_allclose(jnp.linalg.norm(points[:, 1] - points[:, 0], axis=-1), 0.5, rtol=1e-5)


def bpg_batch(m=12, d=3, seed=0):
    key = jax.random.split(jax.random.PRNGKey(seed), 3)
    state = BPGState(jax.random.normal(key[0], (d,)), jnp.log(jnp.linspace(0.5, 1.5, d)))
    actions = state.mean + jnp.exp(state.log_std) * jax.random.normal(key[1], (m, d))
    rewards = jnp.sin(actions).sum(-1) + 0.1 * jax.random.normal(key[2], (m,))
    return state, actions, rewards


def test_bpg_gradient_posterior_is_the_fisher_kernel_closed_form():
    with jax.enable_x64(True):
        state, actions, rewards = bpg_batch()
        state = jax.tree.map(lambda x: x.astype(jnp.float64), state)
        actions, rewards = actions.astype(jnp.float64), rewards.astype(jnp.float64)
        mean, cov, fisher = BPG(action_dim=3, noise=0.5).gradient(state, actions, rewards)
    mu, sd, a = np.asarray(state.mean), np.exp(np.asarray(state.log_std)), np.asarray(actions)
    u = np.concatenate([(a - mu) / sd**2, (a - mu) ** 2 / sd**2 - 1], 1)  # scores of (μ, log σ)
    g = np.concatenate([1 / sd**2, np.full(3, 2.0)])  # E[u uᵀ] of a diagonal Gaussian
    # the Fisher information is E[u uᵀ]: check it on many draws
    draws = mu + sd * np.random.default_rng(0).standard_normal((200_000, 3))
    ud = np.concatenate([(draws - mu) / sd**2, (draws - mu) ** 2 / sd**2 - 1], 1)
    np.testing.assert_allclose(ud.T @ ud / len(ud), np.diag(g), atol=0.05 * g.max())
    y = np.asarray(rewards)
    y = (y - y.mean()) / y.std()
    c = u @ np.diag(1 / g) @ u.T + 0.5 * np.eye(len(y))
    np.testing.assert_allclose(mean, u.T @ np.linalg.solve(c, y), rtol=1e-8)
    np.testing.assert_allclose(cov, np.diag(g) - u.T @ np.linalg.solve(c, u), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(fisher, g, rtol=1e-12)
    assert np.linalg.eigvalsh(np.asarray(cov)).min() > -1e-9  # a covariance
    # more episodes make the gradient surer
    state2, actions2, rewards2 = bpg_batch(m=60)
    _, cov_few, _ = BPG(action_dim=3).gradient(state2, actions2[:12], rewards2[:12])
    _, cov_many, _ = BPG(action_dim=3).gradient(state2, actions2, rewards2)
    assert float(jnp.trace(cov_many)) < float(jnp.trace(cov_few))


def test_bpg_follows_the_natural_gradient_with_a_step_of_kl_epsilon():
    d, c = 5, jnp.array([1.0, -2.0, 0.5, 0.0, 3.0])
    bpg = BPG(action_dim=d)
    state = bpg.init(None, {"init_std": 0.7})
    actions, _ = bpg.ask(jax.random.PRNGKey(0), state, jnp.zeros((400, 0)), {})
    new, info = bpg.tell(state, None, actions, (), actions @ c, {"epsilon": 1e-3})
    step = np.asarray(new.mean - state.mean)
    # the natural gradient of E[cᵀω] in μ is Σ c: the step points along c (σ is equal)
    assert step @ np.asarray(c) / np.linalg.norm(step) / np.linalg.norm(c) > 0.98
    assert float(info["kl"]) == pytest.approx(1e-3, rel=0.05)
    # and it learns: a quadratic bowl climbed by 40 steps of KL 0.1
    hp = {"init_std": 1.0, "epsilon": 0.1}
    s = bpg.init(None, hp)
    for t in range(40):
        a, _ = bpg.ask(jax.random.PRNGKey(t), s, jnp.zeros((20, 0)), hp)
        s, _ = bpg.tell(s, None, a, (), -jnp.sum((a - c) ** 2, -1), hp)
    assert float(jnp.linalg.norm(s.mean - c)) < 0.25 * float(jnp.linalg.norm(c))


def test_maxent_irl_recovers_the_demonstrations_gaussian():
    """With features (o, o²) and an exact partition function the MaxEnt distribution is
    the Gaussian of the demonstrations' moments: the reward's maximiser is their mean and
    its curvature their variance. Here Z is estimated on reference samples far wider than
    the demonstrations."""
    rng = np.random.default_rng(0)
    demos = rng.normal([0.3, -0.5], [0.1, 0.2], (50, 2)).astype(np.float32)
    refs = rng.normal(0.0, 1.0, (40_000, 2)).astype(np.float32)
    fitted = irl.fit(jnp.asarray(demos), jnp.asarray(refs), l2=0.0)
    w = np.asarray(fitted.w / fitted.scale)
    w1, w2 = w[:2], w[2:]
    np.testing.assert_allclose(-w1 / (2 * w2), demos.mean(0), atol=0.02)
    np.testing.assert_allclose(-1 / (2 * w2), demos.var(0), rtol=0.15)
    assert float(fitted.gradient) < 1e-3  # the fit is at a stationary point of L
    # r_w is the log density of that Gaussian up to a constant
    x = jnp.asarray(rng.normal(0.0, 0.5, (5, 2)), jnp.float32)
    r = np.asarray(irl.evaluate(fitted, x))
    logp = -0.5 * ((np.asarray(x) - demos.mean(0)) ** 2 / demos.var(0)).sum(-1)
    np.testing.assert_allclose(r - r[0], logp - logp[0], rtol=0.1, atol=0.5)


def viapoint_config(**over):
    from hireps_jax.experiment import config

    base = {"iterations": 6, "seeds": 2}
    return config.load("configs/arl_viapoint.toml", {**base, **over})


@pytest.mark.slow  # two engine runs of the 20-D via-point task
@pytest.mark.parametrize("variant", ["IRL 2VP 5", "ARL 1VP 5"])
def test_viapoint_variants_learn_and_count_their_user_interactions(variant):
    from hireps_jax.experiment import build, config
    from hireps_jax.experiment.runner import run

    cfg = config.variants(viapoint_config())[variant]
    exp = build.experiment(cfg)
    m, _ = run(exp, np.arange(2), build.hyperparameters(cfg, exp.learner), cfg.iterations)
    r, q = np.asarray(m["reward_eval"])[0], np.asarray(m["queries"])[0]
    assert (q <= 5).all() and (q[:, -1] == 5).all()  # the budget of five UIs is spent, not exceeded
    if variant.startswith("IRL"):
        alone, _ = run(exp, np.arange(1, 2), build.hyperparameters(cfg, exp.learner), cfg.iterations)
        np.testing.assert_array_equal(np.asarray(alone["reward_eval"])[0, 0], r[1])  # seed 1 alone = in the batch
        assert (r[:, -1] > r[:, 0]).all()
        assert float(np.max(m["demo_error"])) < 1e-4
    else:  # a full GP asks no more
        full = np.asarray(m["gp_full"])[0]
        np.testing.assert_array_equal(full, q == 5)
        assert (np.asarray(m["queries_iteration"])[0][:, 1:][full[:, :-1]] == 0).all()


@pytest.mark.slow
def test_bpg_runs_in_the_arl_loop():
    from hireps_jax.experiment import build, config
    from hireps_jax.experiment.runner import run

    cfg = config.variants(config.load("configs/arl_viapoint_bpg.toml", {"iterations": 6, "seeds": 2}))["BPG"]
    exp = build.experiment(cfg)
    assert isinstance(exp.learner, BPG)
    m, _ = run(exp, np.arange(2), build.hyperparameters(cfg, exp.learner), cfg.iterations)
    assert np.isfinite(np.asarray(m["reward_eval"])).all()
    # iteration 1 has one rating, so a flat GP mean and no gradient; then steps of KL ε
    np.testing.assert_allclose(np.asarray(m["kl"])[0][:, 1:], 0.3, rtol=0.05)


@pytest.mark.parametrize("over, match", [
    ({"arl.reward": "ratings", "arl.demonstrations": 5}, "read only by arl.reward = \"maxent-irl\""),
    ({"arl.reward": "maxent-irl", "base": "configs/arl_fivelink.toml"}, "needs a task that can be demonstrated"),
    ({"arl.reward": "maxent-irl", "arl.rater": "person"}, "not a rater"),
    ({"algorithm.name": "bpg", "arl.acquisition": "epd"}, "no sample weights for EPD"),
])
def test_bad_viapoint_configs_name_the_field(over, match):
    from hireps_jax.experiment import config

    over = dict(over)
    base = over.pop("base", None)
    with pytest.raises(config.ConfigError, match=match):
        config.load(base, over) if base else viapoint_config(**over)
