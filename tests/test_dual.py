"""The episodic HiREPS dual (eq. A.15) and its weights (eq. 2.16).

Every check compares against something independent of `dual.solve`: the
constraint residuals the dual's gradient must equal, central finite differences
in float64, a float64 NumPy implementation of A.15 minimised with SciPy's
L-BFGS-B, or the closed form of the REPS weights. The library runs in float32,
so its tolerances are 1e-3 (constraints, dual value) unless stated otherwise.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import logsumexp, softmax

from hireps_jax import dual

# Small programs: LLVM optimisation only costs compile time here.
jit0 = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})

N, O, DV = 20, 3, 2  # samples, options, value features: one shape, one compile per solver
SOLVERS = ("lbfgsb", "optax", "newton")
TOL = 1e-3  # constraint / dual-value tolerance for the float32 solver


def make_problem(seed, kappa=np.inf, eps=0.5, conc=0.5):
    """A random float64 problem: returns 3 + 2 N(0, 1), Dirichlet(conc) responsibilities
    (so per-sample responsibility entropies differ), N(0, 1) value features."""
    rng = np.random.default_rng(seed)
    return dict(
        R=3.0 + 2.0 * rng.standard_normal(N),
        lp=np.log(rng.dirichlet(conc * np.ones(O), size=N)),
        phi=rng.standard_normal((N, DV)),
        eps=float(eps),
        kappa=float(kappa),
    )


def to_jax(pr, dtype=jnp.float32):
    n, o = pr["lp"].shape
    return dual.DualProblem(
        rewards=jnp.asarray(pr["R"], dtype),
        log_resp=jnp.asarray(pr["lp"], dtype),
        valid=jnp.asarray(pr.get("valid", np.ones((n, o), bool))),
        phi=jnp.asarray(pr["phi"], dtype),
        mask=jnp.asarray(pr.get("mask", np.ones(n, bool))),
        epsilon=jnp.asarray(pr["eps"], dtype),
        kappa=jnp.asarray(pr["kappa"], dtype),
    )


@functools.cache
def solver(name, entropy=True):
    return jit0(functools.partial(dual.solve, solver=name, entropy=entropy))


def weights(sol):
    return np.exp(np.asarray(sol.log_weights, np.float64))


# --- NumPy reference of A.15 (float64) ----------------------------------------------


def np_terms(pr, eta, xi, theta):
    """Logits z, normaliser, weights w (eq. 2.16) and KL / entropy of w."""
    lp, valid = pr["lp"], pr.get("valid", np.ones(pr["lp"].shape, bool))
    adv = pr["R"] - pr["phi"] @ theta
    z = np.where(valid, (1.0 + xi / eta) * np.where(valid, lp, 0.0) + adv[:, None] / eta, -np.inf)
    lse = logsumexp(z)
    w = np.exp(z - lse)
    n = len(pr["R"])
    kl = np.sum(np.where(valid, w * (z - lse + np.log(n) - lp), 0.0))
    ent = -np.sum(np.where(valid, w * lp, 0.0))
    return z, lse, w, kl, ent


def np_dual(pr, eta, xi, theta):
    _, lse, _, _, _ = np_terms(pr, eta, xi, theta)
    kappa = pr["kappa"] if np.isfinite(pr["kappa"]) else 0.0
    n = len(pr["R"])
    return eta * (lse - np.log(n)) + eta * pr["eps"] + theta @ pr["phi"].mean(0) + xi * kappa


def np_grad(pr, eta, xi, theta):
    """∂g = (ε - KL, κ̃ - H, φ̂ - E_w[φ]): the dual's gradient is the constraint residuals."""
    _, _, w, kl, ent = np_terms(pr, eta, xi, theta)
    return np.concatenate([[pr["eps"] - kl, pr["kappa"] - ent], pr["phi"].mean(0) - w.sum(1) @ pr["phi"]])


def scipy_minimum(pr):
    """min g by L-BFGS-B in float64 on the raw (unstandardised) rewards."""
    entropy = np.isfinite(pr["kappa"])

    def unpack(x):
        return (x[0], x[1], x[2:]) if entropy else (x[0], 0.0, x[1:])

    def fun(x):
        eta, xi, theta = unpack(x)
        g = np_grad(pr, eta, xi, theta)
        return np_dual(pr, eta, xi, theta), (g if entropy else np.delete(g, 1))

    dv = pr["phi"].shape[1]
    x0 = np.concatenate([[np.std(pr["R"])], [1.0] if entropy else [], np.zeros(dv)])
    bounds = [(1e-8, None)] + ([(0.0, None)] if entropy else []) + [(None, None)] * dv
    res = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options=dict(maxiter=20000, ftol=1e-15, gtol=1e-11))
    eta, xi, theta = unpack(res.x)
    return res.fun, eta, xi, theta


# --- gradient -----------------------------------------------------------------------


def _g(problem, x):
    return dual.dual_value(problem, x[0], x[1], x[2:])


_g64, _grad64 = jax.jit(_g), jax.jit(jax.grad(_g, argnums=1))  # called under enable_x64


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gradient_matches_finite_differences_and_constraint_residuals(seed):
    pr = make_problem(seed, kappa=0.4, eps=0.7)
    rng = np.random.default_rng(100 + seed)
    with jax.enable_x64(True):
        problem = to_jax(pr, jnp.float64)

        def g(x):
            return float(_g64(problem, jnp.asarray(x)))

        for _ in range(4):
            x = np.concatenate([rng.uniform(0.5, 3.0, 1), rng.uniform(0.1, 2.0, 1),
                                rng.normal(0.0, 0.5, DV)])
            analytic = np.asarray(_grad64(problem, jnp.asarray(x)))
            assert analytic.dtype == np.float64
            h = 1e-5  # central differences: O(h²) truncation, ~1e-10 rounding in float64
            fd = np.array([(g(x + h * e) - g(x - h * e)) / (2 * h) for e in np.eye(len(x))])
            np.testing.assert_allclose(analytic, fd, rtol=1e-6, atol=1e-7)
            # same point in the NumPy reference: value and the residual form of the gradient
            np.testing.assert_allclose(g(x), np_dual(pr, x[0], x[1], x[2:]), rtol=1e-12)
            np.testing.assert_allclose(analytic, np_grad(pr, x[0], x[1], x[2:]), rtol=1e-9, atol=1e-12)


def test_dual_value_ignores_xi_when_entropy_is_off():
    with jax.enable_x64(True):
        problem = to_jax(make_problem(0), jnp.float64)  # κ̃ = ∞
        a = _g64(problem, jnp.array([1.3, 0.0, 0.2, -0.1]))
        b = _g64(problem, jnp.array([1.3, 5.0, 0.2, -0.1]))
        assert float(a) == float(b)
        assert float(_grad64(problem, jnp.array([1.3, 5.0, 0.2, -0.1]))[1]) == 0.0


# --- the solution's constraints -------------------------------------------------------


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("eps", [0.1, 0.5, 1.0])
def test_kl_bound_binds_and_features_match(name, eps):
    """ε < log N: KL(w || q p̃) = ε at the optimum; Σ_i w_i φ_i = φ̂ (eq. 2.12-2.13)."""
    pr = make_problem(3, eps=eps)
    sol = solver(name)(to_jax(pr))
    w = weights(sol)
    assert bool(sol.converged) and not bool(sol.entropy_fallback)
    assert abs(w.sum() - 1.0) < 1e-5
    lp = pr["lp"]
    kl = np.sum(w * (np.log(w) + np.log(N) - lp))
    assert abs(float(sol.kl) - kl) < 1e-4  # reported KL is the KL of the returned weights
    assert kl <= eps + TOL and abs(kl - eps) <= TOL
    assert abs(float(sol.entropy) + np.sum(w * lp)) < 1e-4
    np.testing.assert_allclose(w.sum(1) @ pr["phi"], pr["phi"].mean(0), atol=TOL)
    # the returned η, θ (reward units) regenerate the weights through eq. 2.16
    _, _, w_np, _, _ = np_terms(pr, float(sol.eta), float(sol.xi), np.asarray(sol.theta, np.float64))
    np.testing.assert_allclose(w, w_np, atol=1e-5)


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("frac", [0.9, 0.5])
def test_binding_entropy_bound_is_met_with_equality(name, frac):
    """κ̃ below the entropy reached without the bound: -Σ w log p̃ = κ̃, ξ > 0, KL = ε."""
    pr = make_problem(4, eps=0.5)
    free = solver(name)(to_jax(pr))
    assert bool(free.converged) and float(free.xi) == 0.0
    kappa = frac * float(free.entropy)
    pr["kappa"] = kappa
    sol = solver(name)(to_jax(pr))
    w = weights(sol)
    ent = -np.sum(w * pr["lp"])
    assert bool(sol.converged) and not bool(sol.entropy_fallback)
    assert float(sol.xi) > 0.0
    assert ent <= kappa + TOL and abs(ent - kappa) <= TOL
    kl = np.sum(w * (np.log(w) + np.log(N) - pr["lp"]))
    assert abs(kl - pr["eps"]) <= TOL
    np.testing.assert_allclose(w.sum(1) @ pr["phi"], pr["phi"].mean(0), atol=TOL)


def test_slack_entropy_bound_changes_nothing():
    """κ̃ above the free entropy: the bound is inactive, ξ = 0 and the weights are the free ones."""
    pr = make_problem(4, eps=0.5)
    free = solver("lbfgsb")(to_jax(pr))
    pr["kappa"] = float(free.entropy) + 0.2
    sol = solver("lbfgsb")(to_jax(pr))
    assert float(sol.xi) < 1e-4 * float(sol.eta)
    np.testing.assert_allclose(weights(sol), weights(free), atol=1e-4)


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_newton_holds_a_slack_entropy_bound_at_zero(seed):
    """The Newton minimiser alone (no fallback of `solve`): with the entropy bound
    slack its fixed steps end at ξ ≈ 0 (to rounding) and at the optimality conditions
    (ξ is linear and starts at 0; a log ξ creeps towards 0 by one unit per step)."""
    pr = make_problem(seed, eps=0.5)
    free = solver("lbfgsb")(to_jax(pr))
    pr["kappa"] = float(free.entropy) + 0.2
    std, _, _, _ = dual._standardise(to_jax(pr))
    (eta, xi, theta), _, _ = jit0(dual._solve_newton)(std, 200, 1e-5)
    assert float(xi) < 1e-10  # a log ξ from 0 is above e^-20 ≈ 2e-9 after 20 steps
    assert bool(dual._optimal(std, eta, xi, theta, 0.0))
    _, kl, _, _ = dual.measures(std, eta, xi, theta)
    assert abs(float(kl) - 0.5) < 1e-3


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("kappa", [np.inf, "binding"])
def test_dual_value_matches_scipy_reference(name, kappa):
    pr = make_problem(5, eps=0.6)
    if kappa == "binding":
        pr["kappa"] = 0.7 * float(solver(name)(to_jax(pr)).entropy)
    sol = solver(name)(to_jax(pr))
    ref, eta, xi, theta = scipy_minimum(pr)
    assert bool(sol.converged)
    np.testing.assert_allclose(float(sol.value), ref, rtol=TOL)
    # the reported value is g at the reported (η, ξ, θ), in reward units
    np.testing.assert_allclose(
        float(sol.value), np_dual(pr, float(sol.eta), float(sol.xi), np.asarray(sol.theta, np.float64)),
        rtol=1e-5)
    # the minimiser itself (g is strictly convex here): 1e-2 relative
    np.testing.assert_allclose(float(sol.eta), eta, rtol=1e-2)
    np.testing.assert_allclose(float(sol.xi), xi, rtol=1e-2, atol=1e-3)
    np.testing.assert_allclose(np.asarray(sol.theta), theta, rtol=1e-2, atol=1e-3)
    _, _, w_ref, _, _ = np_terms(pr, eta, xi, theta)
    np.testing.assert_allclose(weights(sol), w_ref, atol=1e-4)


@pytest.mark.parametrize("name", SOLVERS)
def test_weights_invariant_to_reward_scale(name):
    """R -> s R for s = 1e-6 ... 1e6: same weights (1e-4 abs), KL = ε, η, θ, ξ scale with s."""
    pr = make_problem(6, eps=0.5)
    pr["kappa"] = 0.7 * float(solver(name)(to_jax(pr)).entropy)  # entropy bound binding too
    base = solver(name)(to_jax(pr))
    w0 = weights(base)
    for k in range(-6, 7):
        s = 10.0**k
        sol = solver(name)(to_jax(dict(pr, R=pr["R"] * s)))
        w = weights(sol)
        assert bool(sol.converged), s
        np.testing.assert_allclose(w, w0, atol=1e-4, err_msg=f"scale {s:g}")
        kl = np.sum(w * (np.log(w) + np.log(N) - pr["lp"]))
        assert abs(kl - pr["eps"]) <= TOL, (s, kl)
        np.testing.assert_allclose(float(sol.eta), s * float(base.eta), rtol=1e-3)
        np.testing.assert_allclose(float(sol.xi), s * float(base.xi), rtol=1e-3)
        np.testing.assert_allclose(np.asarray(sol.theta), s * np.asarray(base.theta), rtol=1e-3,
                                   atol=1e-3 * s)


def test_masked_samples_have_no_influence():
    """Samples outside the buffer (mask False, valid False) get no weight and change nothing."""
    pr = make_problem(7, eps=0.5)
    pr["kappa"] = 0.8 * float(solver("lbfgsb")(to_jax(pr)).entropy)
    mask = np.arange(N) < 15
    pr["mask"], pr["valid"] = mask, np.repeat(mask[:, None], O, 1)
    a, b = dict(pr), dict(pr)
    a["R"], b["R"] = pr["R"].copy(), pr["R"].copy()
    a["R"][~mask], b["R"][~mask] = 1e3, -7.0  # whatever sits in unused slots
    b["phi"] = pr["phi"].copy()
    b["phi"][~mask] = 50.0
    sa, sb = solver("lbfgsb")(to_jax(a)), solver("lbfgsb")(to_jax(b))
    wa, wb = weights(sa), weights(sb)
    assert np.all(wa[~mask] == 0.0) and np.all(wb[~mask] == 0.0)
    np.testing.assert_allclose(wa, wb, atol=1e-6)
    np.testing.assert_allclose(wa[mask].sum(1) @ pr["phi"][mask], pr["phi"][mask].mean(0), atol=TOL)
    kl = np.sum(wa[mask] * (np.log(wa[mask]) + np.log(15) - pr["lp"][mask]))
    assert abs(kl - pr["eps"]) <= TOL


# --- REPS: O = 1, entropy off -----------------------------------------------------------


def reps_problem(seed, eps):
    rng = np.random.default_rng(seed)
    return dict(R=1.0 + 3.0 * rng.standard_normal(N), lp=np.zeros((N, 1)), phi=np.zeros((N, 0)),
                eps=float(eps), kappa=np.inf)


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("eps", [0.2, 1.0, 2.0])
def test_reps_weights_are_softmax_of_returns(name, eps):
    """REPS special case (Peters et al. 2010): w_i = softmax(R_i / η), KL(w || 1/N) = ε."""
    pr = reps_problem(8, eps)
    sol = solver(name, entropy=False)(to_jax(pr))
    eta = float(sol.eta)
    assert bool(sol.converged) and float(sol.xi) == 0.0
    w = weights(sol)[:, 0]
    np.testing.assert_allclose(w, softmax(pr["R"] / eta), atol=1e-5)
    kl = np.sum(w * np.log(N * w))
    assert abs(kl - eps) <= TOL
    # η is the root of ε = KL(softmax(R/η) || 1/N): compare with a float64 reference
    ref, eta_ref, _, _ = scipy_minimum(pr)
    np.testing.assert_allclose(eta, eta_ref, rtol=1e-3)
    np.testing.assert_allclose(float(sol.value), ref, rtol=TOL)


@pytest.mark.parametrize("name", SOLVERS)
def test_kl_bound_does_not_bind_beyond_log_n(name):
    """With one option KL(w || 1/N) ≤ log N for any w, reached only by the greedy one-hot.
    ε = log N + 0.5 cannot bind: all weight goes to the best sample, KL ≈ log N < ε."""
    pr = reps_problem(9, np.log(N) + 0.5)
    sol = solver(name, entropy=False)(to_jax(pr))
    w = weights(sol)[:, 0]
    assert np.all(np.isfinite(w))
    assert w[np.argmax(pr["R"])] > 0.999
    assert float(sol.kl) <= np.log(N) + 1e-3 < pr["eps"] - 0.4


# --- infeasible entropy bound ---------------------------------------------------------------


@pytest.mark.parametrize("name", SOLVERS)
def test_infeasible_entropy_bound_falls_back_to_kl_only(name):
    """Near-identical responsibilities: every reweighting keeps -Σ w log p̃ ≈ log 3, so
    κ̃ = ½ log 3 is infeasible and leaves no room: the update drops the entropy bound
    (void, `kappa` = ∞, or a failed bounded solve, `entropy_fallback`)."""
    rng = np.random.default_rng(11)
    p = 1.0 / O + 1e-4 * rng.standard_normal((N, O))
    pr = make_problem(11, eps=0.5)
    pr["lp"] = np.log(p / p.sum(1, keepdims=True))
    pr["kappa"] = 0.5 * np.log(O)
    sol = solver(name)(to_jax(pr))
    w = weights(sol)
    assert bool(sol.entropy_fallback) or np.isinf(float(sol.kappa))
    assert np.all(np.isfinite(np.asarray(sol.log_weights))) and np.all(np.isfinite(w))
    assert abs(w.sum() - 1.0) < 1e-5 and float(sol.xi) == 0.0
    kl = np.sum(w * (np.log(w) + np.log(N) - pr["lp"]))
    assert kl <= pr["eps"] + TOL and float(sol.kl) <= pr["eps"] + TOL
    assert np.isfinite(float(sol.eta)) and float(sol.eta) > 0 and np.isfinite(float(sol.value))
    # the fallback weights are eq. 2.16 without the entropy term (ξ = 0) at the returned η, θ
    _, _, w_ref, _, _ = np_terms(pr, float(sol.eta), 0.0, np.asarray(sol.theta, np.float64))
    np.testing.assert_allclose(w, w_ref, atol=1e-5)


@pytest.mark.parametrize("name", SOLVERS)
def test_infeasible_entropy_bound_is_raised_to_what_the_kl_bound_allows(name):
    """Partly overlapping options: κ̃ below the lowest entropy reachable within ε is
    raised to H_min + 0.1 (H_q - H_min), and the weights meet that raised bound."""
    rng = np.random.default_rng(5)
    p = 1.0 / O + 0.05 * rng.standard_normal((N, O))
    pr = make_problem(5, eps=0.5)
    pr["lp"] = np.log(np.abs(p) / np.abs(p).sum(1, keepdims=True))
    pr["kappa"] = 0.1
    problem = to_jax(pr)
    h_min = float(dual.min_entropy(problem))
    h_q = -np.sum(np.exp(pr["lp"]) * pr["lp"]) / N
    assert 0.1 < h_min < h_q
    raised = h_min + 0.1 * (h_q - h_min)
    np.testing.assert_allclose(float(dual._feasible_kappa(problem)), raised, rtol=1e-4)
    sol = solver(name)(problem)
    if bool(sol.entropy_fallback):
        assert np.isinf(float(sol.kappa)) and float(sol.xi) == 0.0
    else:
        np.testing.assert_allclose(float(sol.kappa), raised, rtol=1e-4)
        assert float(sol.entropy) <= float(sol.kappa) + TOL
        assert abs(float(sol.kl) - pr["eps"]) <= TOL


# --- exactly constant returns -------------------------------------------------------------------


def scipy_closest_feasible(pr):
    """min KL(w || q p̃) s.t. -Σ w log p̃ ≤ κ̃, Σ_i w_i φ_i = φ̂ (float64): the dual is
    g at η = 1 with R ≡ 0 over (ξ, θ), w ∝ p̃^{1+ξ} exp(-θᵀφ)."""
    zero = dict(pr, R=np.zeros_like(pr["R"]))

    def fun(x):
        return np_dual(zero, 1.0, x[0], x[1:]), np_grad(zero, 1.0, x[0], x[1:])[1:]

    x0 = np.concatenate([[1.0], np.zeros(pr["phi"].shape[1])])
    res = minimize(fun, x0, jac=True, method="L-BFGS-B",
                   bounds=[(0.0, None)] + [(None, None)] * pr["phi"].shape[1],
                   options=dict(maxiter=20000, ftol=1e-15, gtol=1e-11))
    return np_terms(zero, 1.0, res.x[0], res.x[1:])[2]


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("c", [0.0, 0.1, 3.7])
@pytest.mark.parametrize("frac", [0.5, 0.9])
def test_constant_returns_meet_the_entropy_bound(name, c, frac):
    """R ≡ c: every feasible w is optimal and the dual's minimum is the limit η → 0. The
    solve returns the feasible weights closest to q p̃ (entropy = κ̃ < H_q, KL ≤ ε,
    features matched), converged, with the bound neither raised nor dropped. (0.1: the
    float32 mean of 20 copies is off by an ulp; that must not become a unit-scale return.)"""
    pr = make_problem(4, eps=0.5)
    h_q = -np.sum(np.exp(pr["lp"]) * pr["lp"]) / N
    pr["R"], pr["kappa"] = np.full(N, c), frac * h_q
    sol = solver(name)(to_jax(pr))
    w = weights(sol)
    ent = -np.sum(w * pr["lp"])
    kl = np.sum(w * (np.log(w) + np.log(N) - pr["lp"]))
    assert bool(sol.converged) and not bool(sol.entropy_fallback)
    np.testing.assert_allclose(float(sol.kappa), pr["kappa"], rtol=1e-6)
    assert ent <= pr["kappa"] + TOL and abs(ent - pr["kappa"]) <= TOL
    assert kl <= pr["eps"] + TOL
    np.testing.assert_allclose(w.sum(1) @ pr["phi"], pr["phi"].mean(0), atol=TOL)
    np.testing.assert_allclose(w, scipy_closest_feasible(pr), atol=1e-4)
    # η at its lower end; (η, ξ, θ) regenerate the weights (eq. 2.16) and g = c in the limit
    assert float(sol.eta) <= 2 * np.exp(-dual.LOG_BOUND)
    zero = dict(pr, R=np.zeros(N))
    _, _, w_np, _, _ = np_terms(zero, float(sol.eta), float(sol.xi), np.asarray(sol.theta, np.float64))
    np.testing.assert_allclose(w, w_np, atol=1e-5)
    np.testing.assert_allclose(float(sol.value), c, atol=1e-5)


def test_saturated_optax_map_does_not_report_convergence():
    """optax alone on R̃ ≡ 0 drives η to e^-LOG_BOUND (tanh saturated) and ξ to 0,
    where the chain-rule gradient reads 0/0 as 0; the weights (ξ = 0: w = q p̃) break
    the entropy bound, so the minimiser must not call this converged."""
    pr = make_problem(0, eps=0.5)
    h_q = -np.sum(np.exp(pr["lp"]) * pr["lp"]) / N
    pr["R"], pr["kappa"], pr["phi"] = np.zeros(N), 0.5 * h_q, np.zeros((N, 0))
    problem = to_jax(pr)
    # optimised as a run compiles it (not jit0): there tanh rounds to exactly ±1 out here
    optimised = jax.jit(lambda p: dual._solve_optax(p, 200, 1e-5),
                        compiler_options={"xla_backend_optimization_level": 2})
    (eta, xi, theta), _, converged = optimised(problem)
    _, _, ent, _ = dual.measures(problem, eta, xi, theta)
    assert float(ent) > pr["kappa"] + 0.1  # the point the minimiser stopped at breaks the bound
    assert not bool(converged)


def test_unknown_solver_names_the_allowed_ones():
    with pytest.raises(ValueError, match=r"'bfgs'; allowed: \['lbfgsb', 'newton', 'optax'\]"):
        dual.solve(to_jax(make_problem(0)), solver="bfgs")
