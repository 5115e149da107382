"""Active reward learning (chapter 4): the GP reward model against closed forms, the
acquisition functions and the query loop's rules, and Expected Policy Divergence."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal, norm

from hireps_jax.arl import acquisition as A
from hireps_jax.arl import epd as E
from hireps_jax.arl import gp


def data(n=12, d=2, pad=4, seed=0, offset=0.0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, (n, d))
    y = np.sin(x[:, 0]) + 0.5 * x[:, -1] + offset + 0.1 * rng.normal(size=n)
    xp = np.concatenate([x, rng.normal(size=(pad, d)) * 50])  # padding: anything finite
    yp = np.concatenate([y, rng.normal(size=pad) * 1e3])
    return x, y, gp.GPData(jnp.asarray(xp), jnp.asarray(yp), jnp.arange(n + pad) < n)


def params(d=2, ard=False):
    ls = jnp.log(jnp.array([0.7, 1.3][:d] if ard else [0.9]))
    return gp.GPParams(jnp.log(1.5), ls, jnp.log(0.05), jnp.asarray(0.2))


def numpy_k(p, a, b):
    ls = np.exp(np.asarray(p.log_lengths))
    d2 = (((a[:, None, :] - b[None, :, :]) / ls) ** 2).sum(-1)
    return np.exp(2 * float(p.log_signal)) * np.exp(-0.5 * d2)


@pytest.mark.parametrize("ard", [False, True])
def test_posterior_is_the_closed_form_and_ignores_padding(ard):
    with jax.enable_x64(True):
        x, y, padded = data()
        p = params(ard=ard)
        xs = np.random.default_rng(1).uniform(-3, 3, (7, 2))
        beta, m = float(p.noise), float(p.mean)
        K = numpy_k(p, x, x) + (beta + gp.JITTER * np.exp(2 * float(p.log_signal))) * np.eye(len(x))
        ks = numpy_k(p, x, xs)
        mean = m + ks.T @ np.linalg.solve(K, y - m)
        var = np.exp(2 * float(p.log_signal)) - np.sum(ks * np.linalg.solve(K, ks), 0) + beta
        mu, v = gp.predict(gp.condition(p, padded), jnp.asarray(xs))
        np.testing.assert_allclose(mu, mean, rtol=1e-10)
        np.testing.assert_allclose(v, var, rtol=1e-10)  # β inside σ²
        _, latent = gp.predict(gp.condition(p, padded), jnp.asarray(xs), noise=False)
        np.testing.assert_allclose(v - latent, beta, rtol=1e-10)
        lml = multivariate_normal(np.full(len(x), m), K).logpdf(y)
        np.testing.assert_allclose(gp.log_marginal_likelihood(p, padded), lml, rtol=1e-10)
        cov = gp.posterior_cov(gp.condition(p, padded), jnp.asarray(xs), jnp.asarray(xs))
        np.testing.assert_allclose(jnp.diagonal(cov), latent, rtol=1e-8)


def test_marginal_likelihood_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        _, _, d = data()
        p = params(ard=True)
        flat, unravel = jax.flatten_util.ravel_pytree(p)
        f = lambda v: gp.log_marginal_likelihood(unravel(v), d)  # noqa: E731
        g = jax.grad(f)(flat)
        h = 1e-6
        fd = np.array([(f(flat.at[i].add(h)) - f(flat.at[i].add(-h))) / (2 * h) for i in range(flat.size)])
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def rated_world(n=40, sd=20.0, seed=0, offset=1000.0):
    """Ratings of a smooth reward around 1000 with a rater of noise sd 20 (§4.6.1)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 2))
    truth = offset - 100 * np.sum((x - 0.3) ** 2, axis=1) + 30 * np.sin(3 * x[:, 0])
    y = truth + sd * rng.normal(size=n)
    return gp.GPData(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32), jnp.ones(n, bool))


# gp.fit as the learners call it, inside one compiled program (called eagerly, its
# preparation would compile op by op)
fit = jax.jit(gp.fit, static_argnames=("ard", "mean", "restarts", "steps", "solver"))


def test_fit_recovers_the_rater_noise_and_a_zero_mean_extrapolates_to_zero():
    d = rated_world()
    key = jax.random.PRNGKey(0)
    fitted = fit(key, d, ard=True)
    centred = fit(key, d, mean="centred")
    zero = fit(key, d, mean="zero")
    sd = lambda p: float(jnp.sqrt(p.noise))  # noqa: E731
    assert 10.0 < sd(fitted) < 35.0 and 10.0 < sd(centred) < 35.0, (sd(fitted), sd(centred))
    far = jnp.array([[6.0, -6.0]], jnp.float32)  # far from every rated outcome
    lo = float(d.y.min()) - 200.0
    for p in (fitted, centred):
        assert float(gp.predict(gp.condition(p, d), far)[0][0]) > lo
        lml = gp.log_marginal_likelihood(p, d)  # the fit is a (local) optimum
        for bump in (0.2, -0.2):
            assert lml >= gp.log_marginal_likelihood(p._replace(log_noise=p.log_noise + bump), d) - 1e-2
    assert float(gp.predict(gp.condition(zero, d), far)[0][0]) < 0.5 * lo  # back to the prior's 0


def test_fit_vmaps_over_seeds_with_different_numbers_of_ratings():
    d = rated_world(n=30)
    masks = jnp.stack([jnp.arange(30) < 30, jnp.arange(30) < 18])
    batch = jax.vmap(lambda m, k: gp.fit(k, d._replace(mask=m)))(masks, jax.random.split(jax.random.PRNGKey(1), 2))
    alone = fit(jax.random.split(jax.random.PRNGKey(1), 2)[1], gp.GPData(d.x[:18], d.y[:18], jnp.ones(18, bool)))
    np.testing.assert_allclose(batch.log_noise[1], alone.log_noise, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(batch.mean[1], alone.mean, rtol=1e-4)


def dense_objective(v, d: gp.GPData, nl: int):
    """-log p(z | θ) by a dense solve and slogdet (no Cholesky): an independent reference."""
    x, y, m = d.x, d.y, d.mask
    s2, ls2, beta = jnp.exp(2 * v[0]), jnp.exp(2 * v[1:1 + nl]), jnp.exp(v[1 + nl])
    mean = v[2 + nl]
    kf = s2 * (jnp.exp(-0.5 * jnp.sum((x[:, None] - x[None]) ** 2 / ls2, -1)) + gp.JITTER * jnp.eye(len(y)))
    k = jnp.where(m[:, None] & m[None], kf, 0.0) + jnp.diag(jnp.where(m, beta, 1.0))
    r = jnp.where(m, y - mean, 0.0)
    return 0.5 * r @ jnp.linalg.solve(k, r) + 0.5 * jnp.linalg.slogdet(k)[1] + 0.5 * jnp.sum(m) * jnp.log(2 * jnp.pi)


@pytest.mark.parametrize("ard, fit_mean", [(False, True), (True, True), (True, False)])
def test_newton_terms_are_the_gradient_and_hessian_of_the_objective(ard, fit_mean):
    with jax.enable_x64(True):
        _, _, d = data(n=12, d=3, pad=3, seed=4)
        nl = 3 if ard else 1
        v = jnp.asarray(np.random.default_rng(5).normal(size=3 + nl) * 0.3).at[1 + nl].set(-1.5)
        f, g, h, fisher = gp.newton_terms(v, d, gp._sq_dists(d.x, ard), fit_mean)
        ref = lambda w: dense_objective(w, d, nl)  # noqa: E731
        free = slice(None) if fit_mean else slice(0, -1)
        np.testing.assert_allclose(f, ref(v), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(g)[free], np.asarray(jax.grad(ref)(v))[free], atol=1e-10)
        np.testing.assert_allclose(np.asarray(h)[free, free], np.asarray(jax.hessian(ref)(v))[free, free], atol=1e-9)
        assert np.linalg.eigvalsh(np.asarray(fisher)).min() > 0
        if not fit_mean:  # the held mean (whatever its value) gets no step
            assert float(g[-1]) == 0.0 and float(h[-1, -1]) == 1.0 and np.all(np.asarray(h)[-1, :-1] == 0)


@pytest.mark.parametrize("ard", [False, True])
def test_newton_fit_reaches_the_lbfgs_optimum(ard):
    """Both solvers from the same starts: Newton's optimum is at least L-BFGS's (within
    0.01 nats), seed by seed, at a third of the steps."""
    d = jax.tree.map(lambda *a: jnp.stack(a), *[rated_world(n=40, seed=s) for s in range(3)])
    keys = jax.random.split(jax.random.PRNGKey(0), 3)

    def lml(solver):
        fit = jax.vmap(lambda k, d: gp.log_marginal_likelihood(gp.fit(k, d, ard=ard, restarts=5, solver=solver), d))
        return np.asarray(jax.jit(fit)(keys, d))

    newton, lbfgs = lml("newton"), lml("lbfgs")
    assert (newton >= lbfgs - 1e-2).all(), (newton, lbfgs)
    with pytest.raises(ValueError, match="GP solver must be one of"):
        gp.fit(keys[0], rated_world(), solver="bfgs")


def test_acquisition_functions_are_their_formulas():
    mu, sigma, best, xi = np.array([0.0, 1.0, 2.5]), np.array([0.5, 1.0, 2.0]), 1.2, 0.01
    m = (mu - best - xi) / sigma
    np.testing.assert_allclose(A.probability_of_improvement(mu, sigma, best, xi), norm.cdf(m), rtol=1e-6)
    np.testing.assert_allclose(A.expected_improvement(mu, sigma, best, xi),
                               (mu - best - xi) * norm.cdf(m) + sigma * norm.pdf(m), rtol=1e-5)
    n, dim, delta = 7, 5, 0.1
    gamma = 2 * np.log(n ** (dim / 2 + 2) * np.pi ** 2 / (3 * delta))
    np.testing.assert_allclose(A.upper_confidence_bound(mu, sigma, n, dim, 1.0, delta),
                               mu + np.sqrt(gamma) * sigma, rtol=1e-5)


def truth(x):
    return 1000.0 - 100.0 * jnp.sum((x - 0.3) ** 2, axis=-1)


def rater(sd=20.0):
    return lambda key, x, query: truth(x) + sd * jax.random.normal(key, (), x.dtype)


def setup(n_cands=30, n_rated=5):
    rng = np.random.default_rng(3)
    xs = jnp.asarray(rng.uniform(-1, 1, (n_cands, 2)), jnp.float32)
    xs = xs[jnp.argsort(truth(xs))]  # the rated ones are the worst: the maximisers are unrated
    d = gp.empty(64, 2)
    for i in range(n_rated):
        d = gp.add(d, xs[i], truth(xs[i]))
    p = gp.GPParams(jnp.log(jnp.float32(100.0)), jnp.log(jnp.array([0.5], jnp.float32)),
                    jnp.log(jnp.float32(400.0)), jnp.float32(900.0))
    cands = A.Candidates(xs, jnp.ones(n_cands, bool), jnp.arange(n_cands) < n_rated)
    return p, d, cands


@pytest.mark.parametrize("name", A.FUNCTIONS)
def test_query_loop_rules(name):
    p, d, cands = setup()
    run = jax.jit(lambda acq_lam, key: A.query_loop(
        key, lambda k, post, c, g: A.select(A.Acquisition(name, lam=1.1), k, post, c, g), p, d, cands,
        rater(), 10))
    out = run(1.1, jax.random.PRNGKey(0))
    n = int(out.queries)
    assert 1 <= n <= 10
    assert int(out.data.mask.sum()) == 5 + n and int(out.rated.sum()) == 5 + n
    # the loop stopped for a rule: the next nominee is rated, or not uncertain enough, or the cap
    post = gp.condition(p, out.data)
    i, ok, _ = A.select(A.Acquisition(name, lam=1.1), jax.random.PRNGKey(9), post, cands._replace(rated=out.rated),
                        out.gains)
    assert n == 10 or not bool(ok) or name == "hedge"
    never = A.query_loop(jax.random.PRNGKey(0), lambda k, post, c, g: A.select(
        A.Acquisition(name, lam=1e3), k, post, c, g), p, d, cands, rater(), 10)
    assert int(never.queries) == 0  # σ/√β > λ never holds


def test_sparse_sampling_stops_at_a_rated_maximiser():
    p, d, cands = setup(n_cands=6, n_rated=6)  # every candidate rated
    out = A.query_loop(jax.random.PRNGKey(0), lambda k, post, c, g: A.select(A.Acquisition("ucb", lam=0.0), k, post, c, g),
                       p, d, cands, rater(), 10)
    assert int(out.queries) == 0
    dense = A.query_loop(jax.random.PRNGKey(0), lambda k, post, c, g: A.select(
        A.Acquisition("ucb", lam=0.0, sparse=False), k, post, c, g), p, d, cands, rater(), 3)
    assert int(dense.queries) == 3


def test_a_full_gp_asks_no_more_ratings():
    p, d, cands = setup(n_rated=5)
    small = gp.GPData(d.x[:7], d.y[:7], d.mask[:7])  # room for 2 more
    out = A.query_loop(jax.random.PRNGKey(0), lambda k, post, c, g: A.select(
        A.Acquisition("ucb", lam=0.0, sparse=False), k, post, c, g), p, small, cands, rater(), 10)
    assert int(out.queries) == 2 and bool(out.data.mask.all())


def test_rating_update_of_the_mean_is_conditioning_on_the_new_rating():
    p, d, cands = setup()
    post = gp.condition(p, d)
    samples = cands.x[10:20]
    ratings = jnp.array([[950.0, 1010.0]] * 3)
    after = E.means_after_rating(post, samples, cands.x[20:23], ratings)
    for c in range(3):
        for k in range(2):
            d2 = gp.add(d, cands.x[20 + c], ratings[c, k])
            mu, _ = gp.predict(gp.condition(p, d2), samples, noise=False)
            np.testing.assert_allclose(after[c, k], mu, rtol=1e-4)


def softmax_weights(r):
    return jax.nn.softmax((r - jnp.max(r)) / 10.0)


def test_epd_is_a_divergence_that_vanishes_far_from_the_samples():
    p, d, cands = setup()
    post = gp.condition(p, d)
    samples = cands.x[10:20]
    far = jnp.concatenate([cands.x[:5], cands.x[:2] + 50.0])  # the last two: no covariance
    for mode in E.MODES:
        value, base = E.divergence(E.EPD(mode=mode), jax.random.PRNGKey(0), post, far, samples, softmax_weights)
        assert np.all(np.asarray(value) >= -1e-6) and np.all(np.isfinite(np.asarray(value)))
        np.testing.assert_allclose(value[-2:], 0.0, atol=1e-6)
        assert float(jnp.max(value[:5])) > 1e-4
        np.testing.assert_allclose(base.sum(), 1.0, rtol=1e-6)
    # a rating at the mean changes no weight: the sigma points leave μ out for that reason
    mu, _ = gp.predict(post, far[:1])
    same = E.means_after_rating(post, samples, far[:1], mu[:, None])
    np.testing.assert_allclose(same[0, 0], gp.predict(post, samples, noise=False)[0], rtol=1e-6)


def test_epd_query_loop_asks_until_the_policy_would_not_change():
    p, d, cands = setup()
    samples = cands.x[5:25]
    cfg = E.EPD(kappa=1e-3, max_queries=15)
    out = A.query_loop(jax.random.PRNGKey(0), E.select(cfg, samples, softmax_weights), p, d, cands, rater(), 15)
    n = int(out.queries)
    assert n >= 1
    if n < 15:
        post = gp.condition(p, out.data)
        value, _ = E.divergence(cfg, jax.random.PRNGKey(1), post, cands.x, samples, softmax_weights)
        assert float(jnp.max(value)) < cfg.kappa  # sigma points are deterministic: the last check


def test_reps_weights_of_an_engine_learner():
    from hireps_jax.hireps import reps

    learner = reps(action_dim=2, samples_per_iteration=20)
    hp = {"epsilon": 1.0, "kappa": 0.9, "init_std": 1.0, "init_mean_std": 0.0}
    state = learner.init(jax.random.PRNGKey(0), hp)
    acts, aux = learner.ask(jax.random.PRNGKey(1), state, jnp.zeros((20, 0)), hp)
    state, _ = learner.tell(state, jnp.zeros((20, 0)), acts, aux, -jnp.sum(acts ** 2, axis=1), hp)
    f = E.reps_weights(learner, state.policy, state.buffer, hp)
    w = f(-jnp.sum(state.buffer.actions ** 2, axis=1))
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-5)
    assert E.kl_weights(w, w) == pytest.approx(0.0, abs=1e-6)
    w2 = f(jnp.sum(state.buffer.actions ** 2, axis=1))  # the opposite preference
    assert float(E.kl_weights(w2, w)) > 0.1


def arl_config(**over):
    from hireps_jax.experiment import config

    base = {"iterations": 3, "seeds": 2, "samples_per_iteration": 10, "arl.capacity": 40, "arl.max_queries": 4,
            "arl.fit_window": 10}
    return config.load("configs/arl_fivelink.toml", {**base, **over})


def test_fivelink_reward_and_outcomes():
    from hireps_jax import registry
    from hireps_envs.reaching import end_effector

    task = registry.make("fivelink")
    zero = jnp.zeros(100)
    np.testing.assert_allclose(task.outcome(None, zero), 0.0, atol=1e-6)
    assert float(task.reward(jax.random.PRNGKey(0), (), None, zero, 0)) == pytest.approx(500.0, abs=1e-3)
    a = jax.random.uniform(jax.random.PRNGKey(1), (100,), minval=-1, maxval=1)
    o = task.outcome(None, a)
    np.testing.assert_allclose(o, task.joint_trajectory(a)[-1])
    p = end_effector(o, jnp.ones(5))
    assert float(task.outcome_reward(o)) == pytest.approx(1000 - 100 * float(jnp.linalg.norm(p - jnp.array([1.0, 3.0]))), rel=1e-5)
    noisy = registry.make("fivelink", rater_sd=20.0)
    r = jax.vmap(lambda k: noisy.reward(k, (), None, a, 0))(jax.random.split(jax.random.PRNGKey(2), 400))
    assert float(jnp.std(r)) == pytest.approx(20.0, rel=0.15)


@pytest.mark.parametrize("variant, over", [("EPD", {}), ("PI", {}), ("PI", {"arl.gp_solver": "newton"})])
def test_arl_setting_runs_and_a_seed_does_not_depend_on_its_batch(variant, over):
    from hireps_jax.experiment import build, config
    from hireps_jax.experiment.runner import run

    cfg = config.variants(arl_config(**over))[variant]
    exp = build.experiment(cfg)
    hp = build.hyperparameters(cfg, exp.learner)
    both, _ = run(exp, np.arange(2), hp, 3)
    alone, _ = run(exp, np.arange(1, 2), hp, 3)
    for k in ("reward_eval", "queries", "gp_noise_sd", "model_error"):
        assert np.isfinite(np.asarray(both[k])).all()
        np.testing.assert_array_equal(np.asarray(both[k])[:, 1], np.asarray(alone[k])[:, 0])
    q = np.asarray(both["queries"])[0]
    assert (np.diff(q, axis=1) >= 0).all() and (q[:, 0] >= 1).all()  # the first iteration asks
    np.testing.assert_array_equal(np.cumsum(np.asarray(both["queries_iteration"])[0], axis=1), q)
    assert (q[:, -1] <= 3 * 4).all()  # max_queries per iteration


@pytest.mark.parametrize("over, match", [
    ({"setting": "episodic"}, r"\[arl\] table goes with setting = \"arl\""),
    ({"task.name": "reaching"}, "needs a task with outcomes"),
    ({"algorithm.reuse": 2}, "needs algorithm.reuse = 1"),
    ({"arl.acquisition": "thompson"}, "arl.acquisition"),
    ({"arl.gp_solver": "bfgs"}, "arl.gp_solver"),
    ({"algorithm.name": "cma_es"}, "needs algorithm.name"),
])
def test_bad_arl_configs_name_the_field(over, match):
    from hireps_jax.experiment import config

    with pytest.raises(config.ConfigError, match=match):
        arl_config(**over)


def test_ratings_are_committed_before_they_are_acknowledged_and_rebuild_the_gp(tmp_path):
    from hireps_jax.arl.ratings import RatingError, RatingStore, terminal_rater

    path = tmp_path / "r.sqlite"
    store = RatingStore(path)
    answers = iter(["abc", "2000", "nan", "640"])
    seen = []

    def ask(prompt):
        seen.append(prompt)
        return next(answers)

    def check_stored(value):  # a second connection sees the rating once rate() returns
        with RatingStore(path) as other:
            assert other.ratings("run", 0)[-1][2] == value

    rate = terminal_rater(store, "run", seed=0, low=0, high=1000, ask=ask, say=lambda s: None)
    r = rate(3, np.array([0.1, 0.2]), "outcome")
    assert r == 640.0 and len(seen) == 4 and "[0, 1000]" in seen[0]
    check_stored(640.0)
    store.add("run", 0, 4, [0.3, 0.4], 700.0)
    store.add("run", 1, 4, [0.5, 0.6], 10.0)
    store.close()  # a crash after the commit loses nothing
    with RatingStore(path) as again:
        d = again.gp_data("run", 0, capacity=4, dim=2)
        np.testing.assert_allclose(d.x[:2], [[0.1, 0.2], [0.3, 0.4]], rtol=1e-6)
        np.testing.assert_allclose(d.y[:2], [640.0, 700.0])
        assert d.mask.tolist() == [True, True, False, False]
        with pytest.raises(RatingError, match="capacity 1"):
            again.gp_data("run", 0, capacity=1, dim=2)
        with pytest.raises(RatingError, match="size 2, got 3"):
            again.add("run", 0, 5, [1.0, 2.0, 3.0], 5.0)
        with pytest.raises(RatingError, match="not a finite number"):
            again.add("run", 0, 5, [1.0, 2.0], float("inf"))
        assert len(again.ratings("run")) == 3


class Bowl:
    """ω in [-2, 2]², outcome = ω, R = 1000 - 100 ‖ω - ω_goal‖² (911 at ω = 0)."""

    name = "bowl"
    context_dim = 0
    action_dim = 2

    def init(self, key):
        return ()

    def clip(self, a):
        return jnp.clip(a, -2.0, 2.0)

    def outcome(self, context, action):
        return action

    def outcome_reward(self, o):
        return 1000.0 - 100.0 * jnp.sum((o - jnp.array([0.8, -0.5], o.dtype)) ** 2)


@pytest.mark.slow
def test_bo_direct_rates_every_iteration_and_finds_the_optimum_of_a_bowl():
    from hireps_jax.arl.bo_direct import BoDirect, BoDirectExperiment
    from hireps_jax.experiment.runner import run

    bo = BoDirect(A.Acquisition("ei"), action_dim=2, init_mean=(0.0, 0.0), capacity=30, candidates=20)
    m, _ = run(BoDirectExperiment(Bowl(), bo, 1, rater_sd=5.0), np.arange(4), {"init_std": 0.3}, 30)
    alone, _ = run(BoDirectExperiment(Bowl(), bo, 1, rater_sd=5.0), np.arange(2, 3), {"init_std": 0.3}, 30)
    for k in ("reward_eval", "reward", "gp_noise_sd"):  # a seed does not depend on its batch
        np.testing.assert_array_equal(np.asarray(m[k])[:, 2], np.asarray(alone[k])[:, 0])
    np.testing.assert_array_equal(np.asarray(m["queries"])[0], np.tile(np.arange(1, 31), (4, 1)))
    best = np.asarray(m["reward_eval"])[0]
    assert best[:, 0] == pytest.approx(911.0, abs=1e-3)  # the first rated ω is the initial mean
    assert (best[:, -1] > 985.0).all(), best[:, -1]
    contextual = type("ContextualBowl", (Bowl,), {"context_dim": 1})()
    with pytest.raises(ValueError, match="without contexts"):
        BoDirectExperiment(contextual, bo, 1)


def test_bo_direct_variant_runs_in_the_engine_with_one_rating_per_iteration():
    from hireps_jax.experiment import build, config
    from hireps_jax.experiment.runner import run

    cfg = config.variants(arl_config())["BO-direct"]
    exp = build.experiment(cfg)
    m, _ = run(exp, np.arange(2), build.hyperparameters(cfg, exp.learner), cfg.iterations)
    assert cfg.iterations == 3  # arl_config's iterations = 3 replaces the variant's own 50
    np.testing.assert_array_equal(np.asarray(m["queries"])[0, :, -1], [3, 3])
    assert np.isfinite(np.asarray(m["reward_eval"])).all()


@pytest.mark.parametrize("over, match", [
    ({"algorithm.name": "bo-direct"}, "no policy learner whose weights EPD"),
    ({"algorithm.name": "bo-direct", "arl.acquisition": "ei", "arl.rater": "person"}, "programmed expert only"),
])
def test_bad_bo_direct_configs_name_the_field(over, match):
    from hireps_jax.experiment import config

    with pytest.raises(config.ConfigError, match=match):
        arl_config(**over)
    with pytest.raises(config.ConfigError, match="needs setting = \"arl\""):
        config.load("configs/puddle.toml", {"algorithm.name": "bo-direct"})


def test_jittered_cholesky_escalates_and_its_gradient_is_the_cholesky_adjoint():
    """Where the first jitter factorises, the factor and its gradient equal
    jnp.linalg.cholesky's (float64); an indefinite matrix gets the smallest jitter of
    the escalation that factorises it; one that none fixes comes back non-finite."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        x = rng.standard_normal((6, 6))
        a = jnp.asarray(x @ x.T + 6 * np.eye(6))
        g = jnp.asarray(rng.standard_normal((6, 6)))
        eye = jnp.eye(6)
        ref = lambda m: jnp.sum(g * jnp.linalg.cholesky(m + gp.JITTER * eye))  # noqa: E731
        ours = lambda m: jnp.sum(g * gp.jittered_cholesky(m, jnp.ones(6)))  # noqa: E731
        np.testing.assert_allclose(ours(a), ref(a), rtol=1e-12)
        np.testing.assert_allclose(jax.grad(ours)(a), jax.grad(ref)(a), atol=1e-12)
        d = rng.standard_normal((6, 6))
        d = jnp.asarray(d + d.T)
        fd = (ours(a + 1e-6 * d) - ours(a - 1e-6 * d)) / 2e-6
        np.testing.assert_allclose(jnp.sum(jax.grad(ours)(a) * d), fd, rtol=1e-6)
        v = rng.standard_normal((6, 1))
        indefinite = jnp.asarray(v @ v.T - 1e-3 * np.eye(6))  # least eigenvalue -1e-3
        c, k = gp._escalate(indefinite, jnp.ones(6))
        assert int(k) == 2  # 1e-6 and 1e-4 fail, 1e-2 factorises
        np.testing.assert_allclose(c @ c.T, indefinite + 1e-2 * eye, atol=1e-12)
        assert not np.all(np.isfinite(gp.jittered_cholesky(jnp.asarray(-np.eye(6)), jnp.ones(6))))


def test_a_gram_matrix_that_never_factorises_names_seed_and_iteration():
    """A non-finite outcome makes the GP's Gram matrix unfactorisable: the run stops with
    RewardModelError naming the sweep point, the seed and the iteration."""
    from hireps_jax.experiment.runner import RewardModelError, check_finite

    post = gp.condition(gp.GPParams(jnp.float32(0.0), jnp.zeros(1), jnp.float32(-2.0), jnp.float32(0.0)),
                        gp.GPData(jnp.array([[0.0], [jnp.nan]]), jnp.array([1.0, 2.0]), jnp.array([True, True])))
    assert not bool(gp.factor_ok(post))
    ok = np.ones((1, 3, 4), bool)
    ok[0, 2, 3] = False
    metrics = {"reward": np.zeros((1, 3, 4)), "gp_ok": ok}
    with pytest.raises(RewardModelError, match=r"sweep point 'EPD', seed 7, iteration 13.*did not factorise"):
        check_finite(metrics, 10, np.array([5, 6, 7]), ["EPD"])
