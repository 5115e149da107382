"""The time-indexed dual (A.26, `dual_stages`) and the infinite-horizon dual (A.29,
`dual.DualProblem` with successor features).

Gradients are checked against central finite differences in float64 and against
the constraint residuals they must equal (KL, entropy and feature matching per
stage, eq. 2.20 / 2.24); with one stage the time-indexed dual is the episodic
one; solutions meet every stage's KL and entropy bound.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import dual, dual_stages

jit0 = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})

K, N, O, DV = 3, 24, 2, 2
TOL = 1e-3


def stage_problem(seed, kappa=np.inf, eps=0.6, dtype=jnp.float32, final_stage=True):
    """K stages (the last one a final-state stage with one option if `final_stage`);
    states s_{1..K+1} and rewards drawn at random."""
    rng = np.random.default_rng(seed)
    phi = rng.standard_normal((K + 1, N, DV))  # φ(s_1), ..., φ(s_{K+1})
    lp = np.log(rng.dirichlet(0.7 * np.ones(O), size=(K, N)))
    valid = np.ones((K, N, O), bool)
    kap = np.full(K, kappa)
    if final_stage:
        lp[-1] = 0.0
        valid[-1, :, 1:] = False
        kap[-1] = np.inf
    phi_next = phi[1:].copy()
    phi_next[-1] = 0.0
    stages = dual.DualProblem(
        rewards=jnp.asarray(2.0 + rng.standard_normal((K, N)), dtype),
        log_resp=jnp.asarray(lp, dtype),
        valid=jnp.asarray(valid),
        phi=jnp.asarray(phi[:K], dtype),
        mask=jnp.ones((K, N), bool),
        epsilon=jnp.full((K,), eps, dtype),
        kappa=jnp.asarray(kap, dtype),
        phi_next=jnp.asarray(phi_next, dtype),
    )
    return dual_stages.StagedProblem(stages, jnp.asarray(phi[0].mean(0), dtype))


def residuals(problem, eta, xi, theta):
    """The dual's gradient written as constraint residuals: ∂η_k = ε - KL_k,
    ∂ξ_k = κ̃_k - H_k, ∂θ_k = E_{w_{k-1}}[φ(s_k)] - E_{w_k}[φ(s_k)] (E_{w_0} = φ̂_1)."""
    st = problem.stages
    theta_next = jnp.concatenate([theta[1:], jnp.zeros_like(theta[:1])])
    log_w, kl, ent, _ = jax.vmap(dual.measures)(st, eta, xi, theta, theta_next)
    w = jnp.exp(log_w).sum(-1)  # (K, N)
    into = jnp.concatenate([problem.phi_init[None], jnp.einsum("kn,knd->kd", w[:-1], st.phi_next[:-1])])
    d_theta = into - jnp.einsum("kn,knd->kd", w, st.phi)
    on = jnp.isfinite(st.kappa)
    d_xi = jnp.where(on, st.kappa - ent, 0.0)
    return st.epsilon - kl, d_xi, d_theta


@pytest.mark.parametrize("seed", [0, 1])
def test_staged_gradient_matches_finite_differences_and_residuals(seed):
    with jax.enable_x64(True):
        problem = stage_problem(seed, kappa=0.4, dtype=jnp.float64)
        rng = np.random.default_rng(seed + 10)
        eta = jnp.asarray(rng.uniform(0.5, 2.0, K))
        xi = jnp.asarray(rng.uniform(0.1, 1.0, K)).at[-1].set(0.0)
        theta = jnp.asarray(rng.standard_normal((K, DV)))
        value = jax.jit(dual_stages.staged_value)
        g_eta, g_xi, g_theta = jax.grad(dual_stages.staged_value, argnums=(1, 2, 3))(
            problem, eta, xi, theta
        )
        h = 1e-6
        fd_theta = np.zeros((K, DV))
        for k in range(K):
            for d in range(DV):
                e = jnp.zeros((K, DV)).at[k, d].set(h)
                fd_theta[k, d] = (value(problem, eta, xi, theta + e) - value(problem, eta, xi, theta - e)) / (2 * h)
        fd_eta = np.array([
            (value(problem, eta.at[k].add(h), xi, theta) - value(problem, eta.at[k].add(-h), xi, theta)) / (2 * h)
            for k in range(K)
        ])
        np.testing.assert_allclose(np.asarray(g_theta), fd_theta, atol=1e-6)
        np.testing.assert_allclose(np.asarray(g_eta), fd_eta, atol=1e-6)
        r_eta, r_xi, r_theta = residuals(problem, eta, xi, theta)
        np.testing.assert_allclose(np.asarray(g_eta), np.asarray(r_eta), atol=1e-9)
        np.testing.assert_allclose(np.asarray(g_xi[:-1]), np.asarray(r_xi[:-1]), atol=1e-9)
        np.testing.assert_allclose(np.asarray(g_theta), np.asarray(r_theta), atol=1e-9)


def test_one_stage_equals_episodic_dual():
    """K = 1 without a final-state stage: A.26 = A.15 on the same samples, at any
    point and at the solution."""
    rng = np.random.default_rng(3)
    n = N
    rewards = jnp.asarray(rng.standard_normal(n) * 3 + 1, jnp.float32)
    lp = jnp.asarray(np.log(rng.dirichlet(0.7 * np.ones(O), size=n)), jnp.float32)
    phi = jnp.asarray(rng.standard_normal((n, DV)), jnp.float32)
    episodic = dual.DualProblem(rewards, lp, jnp.ones((n, O), bool), phi, jnp.ones(n, bool),
                                jnp.float32(0.5), jnp.float32(0.45))
    staged = dual_stages.StagedProblem(
        jax.tree.map(lambda x: x[None], episodic._replace(phi_next=jnp.zeros_like(phi))),
        jnp.mean(phi, axis=0),
    )
    for _ in range(3):
        eta, xi = rng.uniform(0.3, 2.0), rng.uniform(0.0, 1.0)
        theta = rng.standard_normal(DV).astype(np.float32)
        a = dual.dual_value(episodic, eta, xi, theta)
        b = dual_stages.staged_value(staged, jnp.array([eta]), jnp.array([xi]), theta[None])
        np.testing.assert_allclose(float(a), float(b), rtol=1e-5, atol=1e-5)
    sol_e = jit0(dual.solve)(episodic)
    sol_s = jit0(dual_stages.solve)(staged)
    assert bool(sol_e.converged) and bool(sol_s.converged)
    np.testing.assert_allclose(float(sol_s.value), float(sol_e.value), rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(np.exp(np.asarray(sol_s.log_weights[0])),
                               np.exp(np.asarray(sol_e.log_weights)), atol=2e-3)


@pytest.mark.parametrize("solver", ["optax", "newton"])
@pytest.mark.parametrize("kappa", [np.inf, 0.45])
def test_staged_solution_meets_every_stage_bound(kappa, solver):
    problem = stage_problem(4, kappa=kappa)
    sol = jit0(functools.partial(dual_stages.solve, entropy=bool(np.isfinite(kappa)),
                                 solver=solver))(problem)
    assert bool(sol.converged)
    assert not bool(np.any(sol.entropy_fallback))
    kl = np.asarray(sol.kl)
    assert np.all(kl <= 0.6 + TOL) and np.all(np.abs(kl - 0.6) <= 5 * TOL), kl
    w = np.exp(np.asarray(sol.log_weights))
    np.testing.assert_allclose(w.sum(axis=(1, 2)), 1.0, atol=1e-5)
    if np.isfinite(kappa):
        used = np.asarray(sol.kappa)[:-1]
        assert np.all(np.asarray(sol.entropy)[:-1] <= used + TOL)
    # ∇_θ g = 0 at the solution: feature matching between consecutive stages
    std = problem  # residuals are invariant to the reward scale used inside `solve`
    _, _, r_theta = residuals(std, sol.eta, sol.xi, sol.theta)
    assert np.max(np.abs(np.asarray(r_theta))) <= 1e-2


def test_staged_fallback_when_iterations_run_out():
    """An iterative solver stopped after one step: every stage falls back (the
    Newton solver has a fixed trip count and ignores maxiter)."""
    problem = stage_problem(5, kappa=0.45)
    sol = jit0(functools.partial(dual_stages.solve, solver="optax", maxiter=1))(problem)
    assert bool(np.all(sol.entropy_fallback))
    assert np.all(np.asarray(sol.kl) <= 0.6 + TOL)
    np.testing.assert_allclose(np.asarray(sol.theta), 0.0)


# --- infinite horizon (A.29) -----------------------------------------------------------


def infinite_problem(seed, kappa=np.inf, dtype=jnp.float32, reset=0.05):
    rng = np.random.default_rng(seed)
    phi = rng.standard_normal((N, DV))
    phi_succ = phi + 0.3 * rng.standard_normal((N, DV))
    phi0 = rng.standard_normal(DV)
    phi_next = (1 - reset) * phi_succ + reset * phi0  # eq. 2.22
    return dual.DualProblem(
        rewards=jnp.asarray(rng.standard_normal(N), dtype),
        log_resp=jnp.asarray(np.log(rng.dirichlet(0.7 * np.ones(O), size=N)), dtype),
        valid=jnp.ones((N, O), bool),
        phi=jnp.asarray(phi, dtype),
        mask=jnp.ones(N, bool),
        epsilon=jnp.asarray(0.5, dtype),
        kappa=jnp.asarray(kappa, dtype),
        phi_next=jnp.asarray(phi_next, dtype),
    )


def test_infinite_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        problem = infinite_problem(0, kappa=0.4, dtype=jnp.float64)
        eta, xi, theta = 0.8, 0.3, jnp.asarray([0.4, -0.7])
        f = jax.jit(dual.dual_value)
        g_eta, g_xi, g_theta = jax.grad(dual.dual_value, argnums=(1, 2, 3))(problem, eta, xi, theta)
        h = 1e-6
        fd = [(f(problem, eta, xi, theta.at[d].add(h)) - f(problem, eta, xi, theta.at[d].add(-h))) / (2 * h)
              for d in range(DV)]
        np.testing.assert_allclose(np.asarray(g_theta), np.asarray(fd), atol=1e-6)
        np.testing.assert_allclose(float(g_eta), float((f(problem, eta + h, xi, theta) - f(problem, eta - h, xi, theta)) / (2 * h)), atol=1e-6)
        np.testing.assert_allclose(float(g_xi), float((f(problem, eta, xi + h, theta) - f(problem, eta, xi - h, theta)) / (2 * h)), atol=1e-6)
        # ∂g/∂θ = E_w[φ' - φ]: the stationarity constraint (2.23)
        log_w, *_ = dual.measures(problem, eta, xi, theta)
        w = np.exp(np.asarray(log_w)).sum(1)
        np.testing.assert_allclose(np.asarray(g_theta), w @ np.asarray(problem.phi_next - problem.phi), atol=1e-9)


@pytest.mark.parametrize("solver", ["optax", "newton"])
@pytest.mark.parametrize("kappa", [np.inf, 0.45])
def test_infinite_weights_meet_the_kl_bound_and_stationarity(kappa, solver):
    problem = infinite_problem(1, kappa=kappa)
    sol = jit0(functools.partial(dual.solve, entropy=bool(np.isfinite(kappa)), solver=solver))(problem)
    assert bool(sol.converged) and not bool(sol.entropy_fallback)
    assert float(sol.kl) <= 0.5 + TOL and abs(float(sol.kl) - 0.5) <= 5 * TOL
    w = np.exp(np.asarray(sol.log_weights)).sum(1)
    resid = w @ np.asarray(problem.phi_next - problem.phi)
    assert np.max(np.abs(resid)) <= 1e-2


def test_infinite_fallback_keeps_the_value_function(monkeypatch):
    """When the entropy-bounded solve fails, A.29 is solved again without the
    entropy term: KL = ε and feature matching still hold (θ is not dropped)."""
    problem = infinite_problem(2, kappa=0.45)
    real = dual.MINIMISERS["optax"]

    def fails_with_entropy(value, stages, dv, on, maxiter, tol, dtype):
        """The real minimiser where the entropy term is off; η = 1, ξ = θ = 0 where on."""
        (eta, xi, theta), it, conv = real(value, stages, dv, on, maxiter, tol, dtype)
        bad = on[0]
        return ((jnp.where(bad, 1.0, eta), jnp.where(bad, 0.0, xi), jnp.where(bad, 0.0, theta)),
                it, conv & ~bad)

    monkeypatch.setitem(dual.MINIMISERS, "optax", fails_with_entropy)
    sol = jax.jit(functools.partial(dual.solve, solver="optax"))(problem)
    assert bool(sol.entropy_fallback) and bool(sol.converged)
    assert abs(float(sol.kl) - 0.5) <= 5 * TOL
    assert np.any(np.abs(np.asarray(sol.theta)) > 1e-3)
    w = np.exp(np.asarray(sol.log_weights)).sum(1)
    assert np.max(np.abs(w @ np.asarray(problem.phi_next - problem.phi))) <= 1e-2
