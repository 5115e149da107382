"""Sub-policy and gating M-steps, responsibilities, sampling and state features,
against NumPy/SciPy references (float64) and closed forms. The library runs in
float32: tolerances are stated per check."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import log_softmax, logsumexp
from scipy.stats import multivariate_normal

from hireps_jax import features as F
from hireps_jax.policies import HierarchicalPolicy, PolicyParams, gating, gaussian

jit0 = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


def random_spd(rng, d, low=0.3, high=2.0):
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    return (q * rng.uniform(low, high, d)) @ q.T


def np_weighted_fit(contexts, actions, w):
    """Weighted least squares for [μ, F] on [1, s] and the weighted residual covariance."""
    w = w / w.sum()
    x = np.concatenate([np.ones((len(w), 1)), contexts], axis=1)
    coef = np.linalg.solve(x.T @ (w[:, None] * x), x.T @ (w[:, None] * actions))
    resid = actions - x @ coef
    return coef[0], coef[1:].T, resid.T @ (w[:, None] * resid)


_fit = jit0(gaussian.weighted_fit)


def fit(contexts, actions, w, prior, cov_prior=0.0, cov_floor=0.0):
    out = _fit(jnp.asarray(contexts, jnp.float32), jnp.asarray(actions, jnp.float32),
                                jnp.asarray(w, jnp.float32),
                                tuple(jnp.asarray(p, jnp.float32) for p in prior), cov_prior, cov_floor)
    return tuple(np.asarray(o, np.float64) for o in out)


# --- linear-Gaussian sub-policy fit -------------------------------------------------------


@pytest.mark.parametrize("ds", [0, 2])
def test_gaussian_fit_equals_weighted_least_squares(ds):
    rng = np.random.default_rng(0)
    n, da = 50, 3
    s = rng.uniform(-1, 1, (n, ds))
    a = rng.standard_normal((n, da)) + s @ rng.standard_normal((ds, da))
    w = rng.exponential(size=n)
    prior = (np.zeros(da), np.zeros((da, ds)), np.eye(da))
    mu, gain, cov = fit(s, a, w, prior)
    mu_ref, gain_ref, cov_ref = np_weighted_fit(s, a, w)
    # float32 normal equations (κ(XᵀWX) ~ 10) plus a 1e-6 relative ridge: 1e-4 abs on O(1) values
    np.testing.assert_allclose(mu, mu_ref, atol=1e-4)
    np.testing.assert_allclose(gain, gain_ref, atol=1e-4)
    np.testing.assert_allclose(cov, cov_ref, atol=1e-4)
    # the weights' normalisation does not matter
    mu2, gain2, cov2 = fit(s, a, 1e-3 * w, prior)
    np.testing.assert_allclose(mu2, mu, atol=1e-5)
    np.testing.assert_allclose(cov2, cov, atol=1e-5)


def test_gaussian_fit_recovers_planted_parameters():
    rng = np.random.default_rng(1)
    n, ds, da = 20000, 2, 3
    mu, gain, cov = np.array([0.5, -1.0, 2.0]), rng.standard_normal((da, ds)), random_spd(rng, da)
    s = rng.uniform(-1, 1, (n, ds))
    a = mu + s @ gain.T + rng.multivariate_normal(np.zeros(da), cov, n)
    w = rng.uniform(0.2, 1.0, n)  # weights independent of the data: the fit stays unbiased
    m, g, c = fit(s, a, w, (np.zeros(da), np.zeros((da, ds)), np.eye(da)))
    # n_eff ≈ 17000: standard errors ≈ 0.01 (μ), 0.015 (F), 0.015 (Σ); tolerances ≈ 5 SE
    np.testing.assert_allclose(m, mu, atol=0.05)
    np.testing.assert_allclose(g, gain, atol=0.07)
    np.testing.assert_allclose(c, cov, atol=0.07)


@pytest.mark.parametrize("ds", [0, 8])
def test_gaussian_fit_with_fewer_samples_than_dimensions_stays_full_rank(ds):
    """5 samples of 20-D actions (and, for ds = 8, fewer samples than design columns):
    the ML covariance has rank ≤ 4; the prior blend Σ = (n_eff Σ_ML + ν Σ_old)/(n_eff + ν)
    keeps λ_min(Σ) ≥ ν/(n_eff + ν) λ_min(Σ_old)."""
    rng = np.random.default_rng(2)
    n, da = 5, 20
    s = rng.uniform(-1, 1, (n, ds))
    a = rng.standard_normal((n, da))
    w = rng.uniform(0.1, 1.0, n)
    old_cov = random_spd(rng, da, 0.5, 2.0)
    prior = (np.zeros(da), np.zeros((da, ds)), old_cov)
    nu = 1.0
    mu, gain, cov = fit(s, a, w, prior, cov_prior=nu, cov_floor=1e-8)
    assert np.all(np.isfinite(mu)) and np.all(np.isfinite(gain)) and np.all(np.isfinite(cov))
    np.testing.assert_allclose(cov, cov.T, atol=1e-6)
    eig = np.linalg.eigvalsh(cov)
    n_eff = w.sum() ** 2 / np.sum(w**2)
    bound = nu / (n_eff + nu) * np.linalg.eigvalsh(old_cov).min()
    assert eig.min() > 0.0
    assert eig.min() >= bound * (1 - 1e-3), (eig.min(), bound)  # 1e-3: float32 eigenvalues
    np.linalg.cholesky(cov)
    # the blend is exactly what makes it full rank: without prior and floor it is singular
    _, _, cov_ml = fit(s, a, w, prior)
    eig_ml = np.linalg.eigvalsh(cov_ml)
    scale = max(eig_ml.max(), 1.0)  # with ds = 8 the 9-column design interpolates: Σ_ML ≈ 0
    assert eig_ml.min() < 1e-5 * scale
    assert np.sum(eig_ml > 1e-5 * scale) <= n - 1
    # the floor alone also bounds λ_min (1e-2 relative: float32 eigenvalues of an O(1) matrix)
    _, _, cov_floor = fit(s, a, w, prior, cov_floor=1e-3)
    assert np.linalg.eigvalsh(cov_floor).min() >= 1e-3 * (1 - 1e-2)
    # and the result is usable for sampling / densities
    lp = gaussian.logpdf(jnp.asarray(mu, jnp.float32), jnp.asarray(gain, jnp.float32),
                         jnp.asarray(cov, jnp.float32), jnp.zeros(ds), jnp.asarray(a[0], jnp.float32))
    assert np.isfinite(float(lp))


def test_gaussian_fit_without_weight_keeps_old_parameters():
    rng = np.random.default_rng(3)
    prior = (rng.standard_normal(2), rng.standard_normal((2, 1)), random_spd(rng, 2))
    out = fit(rng.standard_normal((6, 1)), rng.standard_normal((6, 2)), np.zeros(6), prior, 1.0, 1e-8)
    for new, old in zip(out, prior):
        np.testing.assert_array_equal(new, np.asarray(old, np.float32))


# --- gating -------------------------------------------------------------------------------


def np_gating_fit(phi, w, active, l2):
    """Weighted multinomial logistic regression over the active options (float64, SciPy)."""
    o_act = int(active.sum())
    wa = w[:, active]

    def fun(x):
        beta = x.reshape(o_act, -1)
        logits = phi @ beta.T
        lp = log_softmax(logits, axis=1)
        p = np.exp(lp)
        value = -np.sum(wa * lp) + 0.5 * l2 * np.sum(beta**2)
        grad = -(wa - p * wa.sum(1, keepdims=True)).T @ phi + l2 * beta
        return value, grad.ravel()

    res = minimize(fun, np.zeros(o_act * phi.shape[1]), jac=True, method="L-BFGS-B",
                   options=dict(maxiter=10000, ftol=1e-15, gtol=1e-12))
    beta = res.x.reshape(o_act, -1)
    return np.exp(log_softmax(phi @ beta.T, axis=1))


@pytest.mark.parametrize("l2", [1e-4, 1e-2])
def test_gating_fit_matches_scipy_logistic_regression(l2):
    """Non-constant gating features [1, s, s²]: same probabilities as the SciPy optimum (1e-2),
    with one inactive option whose parameters stay put."""
    rng = np.random.default_rng(4)
    n, o = 60, 4
    feats = F.Concat((F.Constant(), F.Squared()))
    s = rng.uniform(-1, 1, (n, 1))
    phi = np.asarray(jax.vmap(feats)(jnp.asarray(s, jnp.float32)), np.float64)
    true_beta = np.array([[0.0, 2.0, -1.0], [0.5, -2.0, 0.0], [0.0, 0.0, 0.0], [-0.3, 0.5, 1.0]])
    w = np.exp(log_softmax(phi @ true_beta.T, axis=1)) * rng.uniform(0.5, 1.5, (n, 1))
    w[:, 2] = rng.uniform(0, 1, n)  # mass on the inactive option is ignored
    w /= w.sum()
    active = np.array([True, True, False, True])
    beta0 = 0.1 * rng.standard_normal((o, 3))
    beta = jit0(gating.weighted_fit, static_argnames=("iters", "constant_only"))(
        jnp.asarray(beta0, jnp.float32), jnp.asarray(phi, jnp.float32), jnp.asarray(w, jnp.float32),
        jnp.asarray(active), l2)
    beta = np.asarray(beta, np.float64)
    np.testing.assert_array_equal(beta[2], np.asarray(beta0[2], np.float32))
    probs = np.exp(np.asarray(jax.vmap(gating.log_probs, (None, 0, None))(
        jnp.asarray(beta, jnp.float32), jnp.asarray(phi, jnp.float32), jnp.asarray(active))))
    assert np.all(probs[:, 2] == 0.0)
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-5)
    ref = np_gating_fit(phi, w, active, l2)
    np.testing.assert_allclose(probs[:, active], ref, atol=1e-2)


def test_constant_gating_is_closed_form():
    """Constant feature only: π(o) = Σ_i w_io / Σ_io w_io over the active options."""
    rng = np.random.default_rng(5)
    w = rng.uniform(0, 1, (30, 4))
    w /= w.sum()
    active = np.array([True, False, True, True])
    beta = gating.weighted_fit(jnp.zeros((4, 1)), jnp.ones((30, 1)), jnp.asarray(w, jnp.float32),
                               jnp.asarray(active), constant_only=True)
    lp = np.asarray(gating.log_probs(beta, jnp.ones(1), jnp.asarray(active)), np.float64)
    mass = np.where(active, w.sum(0), 0.0)
    np.testing.assert_allclose(np.exp(lp), mass / mass.sum(), atol=1e-6)
    assert lp[1] == -np.inf


# --- hierarchical policy: responsibilities and sampling -----------------------------------------


@pytest.fixture(scope="module")
def hpolicy():
    rng = np.random.default_rng(6)
    o, da, ds = 4, 2, 1
    pol = HierarchicalPolicy(o, da, ds, F.Concat((F.Constant(), F.Linear())))
    params = PolicyParams(
        gating=jnp.asarray(rng.standard_normal((o, 2)), jnp.float32),
        mean=jnp.asarray(2.0 * rng.standard_normal((o, da)), jnp.float32),
        gain=jnp.asarray(rng.standard_normal((o, da, ds)), jnp.float32),
        cov=jnp.asarray(np.stack([random_spd(rng, da) for _ in range(o)]), jnp.float32),
        active=jnp.array([True, True, False, True]),
    )
    return pol, params


def np_responsibilities(params, s, a):
    p = jax.tree.map(lambda x: np.asarray(x, np.float64), params)
    active = np.asarray(params.active)
    out = np.zeros((len(s), len(active)))
    for i in range(len(s)):
        logits = np.where(active, p.gating @ np.concatenate([[1.0], s[i]]), -np.inf)
        log_gate = logits - logsumexp(logits)
        log_joint = np.array([
            log_gate[o] + multivariate_normal.logpdf(a[i], p.mean[o] + p.gain[o] @ s[i], p.cov[o])
            if active[o] else -np.inf for o in range(len(active))])
        out[i] = np.exp(log_joint - logsumexp(log_joint))  # Bayes' rule
    return out


def test_responsibilities_are_bayes_rule(hpolicy):
    pol, params = hpolicy
    rng = np.random.default_rng(7)
    s = rng.uniform(-1, 1, (15, 1))
    a = 2.0 * rng.standard_normal((15, 2))
    lr = np.asarray(jit0(pol.log_responsibilities)(params, jnp.asarray(s, jnp.float32), jnp.asarray(a, jnp.float32)))
    resp = np.exp(lr.astype(np.float64))
    np.testing.assert_allclose(resp.sum(1), 1.0, atol=1e-5)
    assert np.all(resp[:, 2] == 0.0) and np.all(lr[:, 2] == -np.inf)
    np.testing.assert_allclose(resp, np_responsibilities(params, s, a), atol=1e-5)  # float32


def test_inactive_options_are_never_sampled(hpolicy):
    pol, params = hpolicy
    n = 4000
    s = jnp.zeros((n, 1))
    forced = jnp.where(jnp.arange(n) < 200, 2, -1)  # forcing the inactive option is ignored
    actions, options = jit0(pol.sample)(jax.random.PRNGKey(0), params, s, forced)
    options = np.asarray(options)
    assert not np.any(options == 2)
    assert np.all(np.isfinite(np.asarray(actions)))
    # the other draws follow the gating: frequencies within 4 binomial SE (≤ 0.032)
    gate = np.exp(np.asarray(pol.log_gating(params, s[:1]))[0])
    freq = np.bincount(options, minlength=4) / n
    np.testing.assert_allclose(freq, gate, atol=4 * 0.5 / np.sqrt(n))


@pytest.mark.parametrize("o", [1, 3])
def test_sampled_action_is_mean_plus_cholesky_noise(o):
    """a_i = μ_o + F_o s_i + L_o z_i with L_o L_oᵀ = Σ_o and z_i the standard-normal
    draw of the action key, for every option count (one option takes a path
    without per-sample gathers)."""
    rng = np.random.default_rng(11)
    da, ds, n = 3, 2, 40
    pol = HierarchicalPolicy(o, da, ds, F.Concat((F.Constant(), F.Linear())))
    params = PolicyParams(
        gating=jnp.asarray(rng.standard_normal((o, 3)), jnp.float32),
        mean=jnp.asarray(rng.standard_normal((o, da)), jnp.float32),
        gain=jnp.asarray(rng.standard_normal((o, da, ds)), jnp.float32),
        cov=jnp.asarray(np.stack([random_spd(rng, da) for _ in range(o)]), jnp.float32),
        active=jnp.ones((o,), bool),
    )
    s = rng.uniform(-1, 1, (n, ds))
    key = jax.random.PRNGKey(3)
    actions, options = jit0(pol.sample)(key, params, jnp.asarray(s, jnp.float32))
    z = np.asarray(jax.random.normal(jax.random.split(key)[1], (n, da)), np.float64)
    p = jax.tree.map(lambda x: np.asarray(x, np.float64), params)
    chol = np.linalg.cholesky(p.cov)
    opt = np.asarray(options)
    expect = p.mean[opt] + np.einsum("nij,nj->ni", p.gain[opt], s) + np.einsum("nij,nj->ni", chol[opt], z)
    np.testing.assert_allclose(np.asarray(actions), expect, atol=2e-5)  # float32
    assert o > 1 or np.all(opt == 0)


# --- features -----------------------------------------------------------------------------------


def test_squared_features():
    s = jnp.array([0.3, -2.0])
    np.testing.assert_allclose(F.Squared()(s), [0.3, -2.0, 0.09, 4.0, -0.6], rtol=1e-6)
    assert F.Squared().size(2) == 5
    s3 = np.array([0.5, -1.5, 2.0])
    expected = list(s3) + [s3[i] ** 2 for i in range(3)] + [s3[i] * s3[j] for i, j in [(0, 1), (0, 2), (1, 2)]]
    np.testing.assert_allclose(F.Squared()(jnp.asarray(s3, jnp.float32)), expected, rtol=1e-6)
    assert F.Squared().size(3) == 9


@pytest.mark.parametrize("order,d", [(1, 1), (3, 2), (2, 3)])
def test_fourier_features(order, d):
    rng = np.random.default_rng(8)
    low, high = tuple(rng.uniform(-2, -1, d)), tuple(rng.uniform(1, 3, d))
    feat = F.Fourier(order, low, high)
    assert feat.size(d) == (order + 1) ** d - 1
    s = rng.uniform(low, high)
    unit = (s - np.array(low)) / (np.array(high) - np.array(low))
    expected = [np.cos(np.pi * np.dot(c, unit))
                for c in itertools.product(range(order + 1), repeat=d) if any(c)]
    out = np.asarray(feat(jnp.asarray(s, jnp.float32)))
    assert out.shape == (feat.size(d),)
    np.testing.assert_allclose(out, expected, atol=1e-5)  # float32 cos of arguments ≤ 3π·order
    np.testing.assert_allclose(feat(jnp.asarray(low, jnp.float32)), 1.0, atol=1e-6)  # s̄ = 0
    with pytest.raises(ValueError, match="2-D|-D states"):
        feat.size(d + 1)


def test_rbf_features():
    rng = np.random.default_rng(9)
    centers = tuple(tuple(c) for c in rng.uniform(-1, 1, (5, 2)))
    bandwidth = (0.3, 1.7)
    s = np.array([0.2, -0.4])
    expected = np.exp(-0.5 * np.sum((s - np.array(centers)) ** 2 / np.array(bandwidth), axis=1))
    feat = F.RBF(centers, bandwidth)
    assert feat.size(2) == 5
    np.testing.assert_allclose(feat(jnp.asarray(s, jnp.float32)), expected, rtol=1e-5)


def test_build_and_unknown_type():
    feats = F.build([{"type": "constant"}, {"type": "fourier", "order": 2, "low": [0, 0], "high": [1, 2]},
                     {"type": "rbf", "centers": [[0, 0], [1, 1]], "bandwidth": [1, 1]}])
    assert feats.size(2) == 1 + 8 + 2
    assert feats(jnp.array([0.5, 1.0])).shape == (11,)
    with pytest.raises(ValueError) as err:
        F.build([{"type": "polynomial"}])
    msg = str(err.value)
    assert "polynomial" in msg
    for name in ("constant", "linear", "squared", "fourier", "rbf"):
        assert name in msg


def test_weighted_fit_stays_finite_with_weight_on_few_samples():
    """Weight on 1-3 of 60 samples (the rest ~1e-30, as a softmax leaves them) with a
    6-D context: the weighted Gram matrix is singular up to the ridge, and float32
    Cholesky of it returned NaN in 21 of these 2000 cases before the retry."""
    from hireps_jax.policies.gaussian import weighted_fit

    rng = np.random.default_rng(0)
    b, n, ds = 2000, 60, 6
    ctx = rng.standard_normal((b, n, ds)) * rng.uniform(0.1, 10, (b, 1, 1))
    act = rng.standard_normal((b, n, 1))
    w = 10.0 ** rng.uniform(-40, -20, (b, n))
    for i in range(b):
        k = int(rng.integers(1, 4))
        idx = rng.choice(n, k, replace=False)
        w[i, idx] = rng.uniform(size=k) * 10.0 ** rng.uniform(-30, 0)
    prior = (jnp.zeros(1), jnp.zeros((1, ds)), jnp.eye(1))
    fit = jax.jit(jax.vmap(lambda c, a, ww: weighted_fit(c, a, ww, prior, 1.0, 1e-6)))
    mu, gain, cov = fit(*(jnp.asarray(x, jnp.float32) for x in (ctx, act, w)))
    assert np.isfinite(np.asarray(mu)).all() and np.isfinite(np.asarray(gain)).all()
    assert np.isfinite(np.asarray(cov)).all()
    assert np.all(np.linalg.eigvalsh(np.asarray(cov)) > 0)
