"""The episodic HiREPS dual (eq. A.15), its minimiser, and the weights (eq. 2.16).

For samples i = 1..N (those with `mask`), options o, responsibilities p̃_{io},
returns R_i and value features φ_i = φ(s_i):

    g(η, ξ, θ) = η log 1/N Σ_{i,o} p̃_{io}^{1+ξ/η} exp((R_i - θᵀφ_i)/η)
                 + η ε + θᵀ φ̂ + ξ κ̃,          φ̂ = 1/N Σ_i φ_i      (A.15)

    w_{io} ∝ p̃_{io}^{1+ξ/η} exp((R_i - θᵀφ_i)/η)                     (2.16)

REPS is the case O = 1 with the entropy term off (ξ ≡ 0). With successor
features φ'_i (`phi_next`, a sample-based transition model, §2.8.3) the same code
is the infinite-horizon dual A.29 (φ'_i = γ φ(s'_i) + (1-γ) φ̂_0, eq. 2.22-2.25):

    g(η, ξ, θ) = η log 1/N Σ_{i,o} p̃_{io}^{1+ξ/η} exp((R_i + θᵀφ'_i - θᵀφ_i)/η)
                 + η ε + ξ κ̃                                          (A.29)

and, with one θ per stage, one term of the time-indexed dual A.26
(`hireps_jax.dual_stages`). All sums run in log
space. Returns are standardised ((R - mean)/std over the valid samples) before
the dual is minimised: the weights are invariant to an affine map of R when η,
θ, ξ scale with it, so this makes the solver's problem independent of the reward
scale; η, ξ, θ and g are reported back in the original reward units.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
import optax.tree_utils as otu
from jax.scipy.special import logsumexp

LOG_BOUND = 30.0  # log η is kept within ±LOG_BOUND (standardised units)
XI_MAX = 1e3  # ξ ∈ [0, XI_MAX] (standardised units), see `solve`
ACCEPT = 10.0  # a solve stops at gradient norm `tol` and counts as converged below ACCEPT·tol


class DualProblem(NamedTuple):
    """One dual instance. Shapes: rewards/mask (N,), log_resp/valid (N, O), phi (N, dv)."""

    rewards: jax.Array
    log_resp: jax.Array  # log p̃_{io}; any finite value where not `valid`
    valid: jax.Array  # bool: sample i in the buffer, option o active, p̃_{io} > 0
    phi: jax.Array
    mask: jax.Array
    epsilon: jax.Array
    kappa: jax.Array  # absolute bound κ̃; +inf switches the entropy term off
    # φ'_i of the successor state (N, dv); None: episodic, φ' ≡ φ̂ (A.15)
    phi_next: jax.Array | None = None


class DualSolution(NamedTuple):
    log_weights: jax.Array  # (N, O), normalised over all (i, o); -inf where not valid
    eta: jax.Array
    xi: jax.Array
    theta: jax.Array
    value: jax.Array
    kl: jax.Array  # KL(p || q p̃) achieved by the weights
    entropy: jax.Array  # -Σ w log p̃, the expected responsibility entropy achieved
    iterations: jax.Array
    converged: jax.Array
    kappa: jax.Array  # the entropy bound used: κ̃, raised to a feasible value if needed
    entropy_fallback: jax.Array  # the solve with the entropy bound failed; bound dropped


def _phi_hat(problem: DualProblem):
    m = problem.mask
    return jnp.sum(problem.phi * m[:, None], axis=0) / jnp.sum(m)


def _advantage(problem: DualProblem, theta, theta_next=None):
    """R_i + θ'ᵀφ'_i - θᵀφ_i (θ' = θ unless a later stage's is given); episodic: R_i - θᵀφ_i."""
    adv = problem.rewards - problem.phi @ theta
    if problem.phi_next is None:
        return adv
    return adv + problem.phi_next @ (theta if theta_next is None else theta_next)


def _logits(problem: DualProblem, eta, xi, theta, theta_next=None):
    adv = _advantage(problem, theta, theta_next)
    lp = jnp.where(problem.valid, problem.log_resp, 0.0)
    z = (1.0 + xi / eta) * lp + adv[:, None] / eta
    return jnp.where(problem.valid, z, -jnp.inf)


BISECTION_STEPS = 40


def _bisect_eta(problem: DualProblem, gain, steps: int = BISECTION_STEPS):
    """REPS over the pairs (i, o) with reference q p̃ and per-pair return `gain`:
    w ∝ p̃ exp(gain / η). KL(w) falls as η grows; bisection on log η finds
    KL = ε (η stays at its lower end if even the greedy weights are within ε).
    Returns (log η, log w, KL)."""
    lp = jnp.where(problem.valid, problem.log_resp, 0.0)
    log_n = jnp.log(jnp.sum(problem.mask))
    # shifting the gain cancels in the normalisation and keeps z small in float32
    gain = gain - jnp.max(jnp.where(problem.valid, gain, -jnp.inf))
    gain = jnp.where(problem.valid, gain, 0.0)

    def weights(log_eta):
        z = jnp.where(problem.valid, lp + gain * jnp.exp(-log_eta), -jnp.inf)
        log_w = z - logsumexp(z)
        kl = jnp.sum(jnp.where(problem.valid, jnp.exp(log_w) * (log_w + log_n - lp), 0.0))
        return log_w, kl

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        too_far = weights(mid)[1] > problem.epsilon  # KL too large: raise η
        return jnp.where(too_far, mid, lo), jnp.where(too_far, hi, mid)

    _, hi = jax.lax.fori_loop(0, steps, body, (jnp.float32(-12.0), jnp.float32(12.0)))
    return (hi, *weights(hi))


def min_entropy(problem: DualProblem):
    """The lowest expected responsibility entropy any weights within the KL bound reach:
    minimising E_w[-log p̃] s.t. KL ≤ ε is REPS with per-pair return log p̃."""
    lp = jnp.where(problem.valid, problem.log_resp, 0.0)
    _, log_w, _ = _bisect_eta(problem, lp)
    return -jnp.sum(jnp.where(problem.valid, jnp.exp(log_w) * lp, 0.0))


def _feasible_kappa(problem: DualProblem):
    lp = jnp.where(problem.valid, problem.log_resp, 0.0)
    h_q = -jnp.sum(jnp.where(problem.valid, jnp.exp(lp) * lp, 0.0)) / jnp.sum(problem.mask)
    h_min = min_entropy(problem)
    room = h_q - h_min
    raised = jnp.maximum(problem.kappa, h_min + 0.1 * jnp.maximum(room, 0.0))
    # identical options: no reweighting changes the entropy, the bound is void
    void = room <= 1e-4 * (1.0 + h_q)
    return jnp.where(jnp.isfinite(problem.kappa) & ~void, raised, jnp.inf)


def measures(problem: DualProblem, eta, xi, theta, theta_next=None):
    """The weights of eq. 2.16 at (η, ξ, θ) and what they achieve.

    Returns (log w normalised over all (i, o), KL(w || q p̃), -Σ w log p̃, finite)."""
    xi = jnp.where(_entropy_on(problem), xi, 0.0)
    z = _logits(problem, eta, xi, theta, theta_next)
    log_w = z - logsumexp(z)
    w = jnp.exp(log_w)
    log_n = jnp.log(jnp.sum(problem.mask))
    lp = jnp.where(problem.valid, problem.log_resp, 0.0)
    kl = jnp.sum(jnp.where(problem.valid, w * (log_w + log_n - lp), 0.0))
    ent = -jnp.sum(jnp.where(problem.valid, w * lp, 0.0))
    finite = jnp.all(jnp.isfinite(jnp.where(problem.valid, log_w, 0.0))) & jnp.isfinite(eta)
    return log_w, kl, ent, finite


def _constraints_met(problem: DualProblem, kl, ent, eta, xi, tol=1e-3):
    """The optimality conditions of the dual in η and ξ, checked on the weights.

    ∂g/∂η = 0 and ∂g/∂ξ = 0 mean: KL = ε (or η → 0 with KL ≤ ε),
    and entropy ≤ κ̃ with equality unless ξ = 0. A solve that stops at its
    iteration limit with these met within `tol` (and ∇_θ g ≈ 0, `_matched`) has
    found the solution.
    """
    eps = problem.epsilon
    # complementary slackness η (ε - KL) = 0: KL = ε, or η so small (standardised
    # units) that the slack costs the dual less than tol/10 (η → 0: greedy weights
    # already within the bound, as for a stage whose best samples differ little)
    kl_ok = (kl <= eps + tol) & ((jnp.abs(kl - eps) <= tol) | (eta * (eps - kl) <= 0.1 * tol))
    on = _entropy_on(problem)
    kappa = jnp.where(on, problem.kappa, 0.0)
    ent_ok = ~on | ((ent <= kappa + tol) & ((jnp.abs(ent - kappa) <= tol) | (xi <= 1e-4)))
    return kl_ok & ent_ok


def _matched(grad_theta, phi, mask, tol=1e-3):
    """∇_θ g ≈ 0: the feature-matching constraints (A.7, 2.19, 2.23) hold."""
    scale = 1.0 + jnp.max(jnp.abs(phi * mask[..., None]), initial=0.0)
    return jnp.max(jnp.abs(grad_theta), initial=0.0) <= 10 * tol * scale


def _entropy_on(problem):
    return jnp.isfinite(problem.kappa)


def dual_value(problem: DualProblem, eta, xi, theta, theta_next=None):
    """g(η, ξ, θ) of eq. A.15, or of A.29 with `phi_next` (ξ is ignored when κ̃ = ∞).
    `theta_next` (the next stage's θ, A.26) defaults to θ."""
    on = _entropy_on(problem)
    xi = jnp.where(on, xi, 0.0)
    n = jnp.sum(problem.mask)
    kappa = jnp.where(on, problem.kappa, 0.0)
    lse = logsumexp(_logits(problem, eta, xi, theta, theta_next))
    value = eta * (lse - jnp.log(n)) + eta * problem.epsilon + xi * kappa
    if problem.phi_next is None:
        value = value + theta @ _phi_hat(problem)
    return value


def _standardise(problem: DualProblem):
    """(R - mean) / std over the valid samples; returns (problem, mean, scale, constant).

    Deviations are taken from one valid sample first, so exactly constant returns give
    exactly zero (a float32 mean of N equal values is off by a few ulps, and dividing by
    that std would turn rounding into unit-scale returns). `constant`: no spread, R̃ ≡ 0."""
    m = problem.mask
    n = jnp.sum(m)
    ref = problem.rewards[jnp.argmax(m)]
    dev = jnp.where(m, problem.rewards - ref, 0.0)
    shift = jnp.sum(dev) / n
    mean = ref + shift
    std = jnp.sqrt(jnp.sum(jnp.where(m, dev - shift, 0.0) ** 2) / n)
    constant = std <= 1e-12 * (1.0 + jnp.abs(mean))
    scale = jnp.where(constant, 1.0, std)
    rewards = jnp.where(m, (dev - shift) / scale, 0.0)
    return problem._replace(rewards=rewards), mean, scale, constant


def _minimise_optax(value, stages: int, dv: int, on, maxiter, tol, dtype=jnp.float32, eta0=None):
    """L-BFGS (optax, zoom line search) of value(η (K,), ξ (K,), θ (K, dv)) over
    x = (≈log η, logit(ξ / ξ_max), θ); `on` (K,) says where the entropy term is.

    Stops on the projected gradient in the original variables (η, ξ, θ), so the
    tolerance means the same as for the bounded solver (|∂g/∂η| ≈ |KL - ε|); the
    verdict `converged` takes that gradient from g itself, not through the map.
    Returns ((η, ξ, θ), iterations, converged).
    """
    k = stages

    def unpack(x):
        log_eta = LOG_BOUND * jnp.tanh(x[:k] / LOG_BOUND)  # smooth bound, never a flat region
        return jnp.exp(log_eta), XI_MAX * jax.nn.sigmoid(x[k : 2 * k]), x[2 * k :].reshape(k, dv)

    def f(x):
        return value(*unpack(x))

    def masked(grad):
        return grad.at[k : 2 * k].set(jnp.where(on, grad[k : 2 * k], 0.0))

    def raw_error(x, grad_x):
        """Projected gradient norm in (η, ξ, θ) from the gradient in x (chain rule)."""
        eta, xi, _ = unpack(x)
        d_eta = eta * (1.0 - jnp.tanh(x[:k] / LOG_BOUND) ** 2)
        d_xi = xi * (1.0 - xi / XI_MAX)
        g_eta = grad_x[:k] / jnp.maximum(d_eta, 1e-30)
        g_xi = grad_x[k : 2 * k] / jnp.maximum(d_xi, 1e-30)
        at_bound = ((xi < 1e-6) & (g_xi > 0)) | ((xi > 0.999 * XI_MAX) & (g_xi < 0)) | ~on
        g_xi = jnp.where(at_bound, 0.0, g_xi)
        return jnp.sqrt(jnp.sum(g_eta**2) + jnp.sum(g_xi**2) + jnp.sum(grad_x[2 * k :] ** 2))

    x0 = jnp.zeros((2 * k + k * dv,), dtype).at[k : 2 * k].set(-jnp.log(XI_MAX))  # ξ ≈ 1
    if eta0 is not None:  # η = eta0 through the tanh bound
        x0 = x0.at[:k].set(LOG_BOUND * jnp.arctanh(jnp.clip(jnp.log(eta0) / LOG_BOUND, -0.99, 0.99)))
    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(f)

    def body(carry):
        x, state = carry
        val, grad = value_and_grad(x, state=state)
        grad = masked(grad)
        updates, state = opt.update(grad, state, x, value=val, grad=grad, value_fn=f)
        return optax.apply_updates(x, updates), state

    def cond(carry):
        x, state = carry
        count = otu.tree_get(state, "count")
        err = raw_error(x, masked(otu.tree_get(state, "grad")))
        return (count == 0) | ((count < maxiter) & (err >= tol) & jnp.isfinite(err))

    def true_error(x):
        """The same norm from ∇g at (η, ξ, θ) itself: where tanh or the logistic saturate
        (ξ = 0 or |log η| = LOG_BOUND in float32) the chain rule above reads 0/0 as 0."""
        eta, xi, theta = unpack(x)
        g_eta, g_xi, g_theta = jax.grad(value, argnums=(0, 1, 2))(eta, xi, theta)
        log_eta = jnp.log(eta)
        low, high = log_eta <= 1e-3 - LOG_BOUND, log_eta >= LOG_BOUND - 1e-3
        g_eta = jnp.where((low & (g_eta > 0)) | (high & (g_eta < 0)), 0.0, g_eta)
        at_bound = ((xi < 1e-6) & (g_xi > 0)) | ((xi > 0.999 * XI_MAX) & (g_xi < 0)) | ~on
        g_xi = jnp.where(at_bound, 0.0, g_xi)
        return jnp.sqrt(jnp.sum(g_eta**2) + jnp.sum(g_xi**2) + jnp.sum(g_theta**2))

    x, state = jax.lax.while_loop(cond, body, (x0, opt.init(x0)))
    err = true_error(x)
    return unpack(x), otu.tree_get(state, "count"), jnp.isfinite(err) & (err < ACCEPT * tol)


def _minimise_lbfgsb(value, stages: int, dv: int, on, maxiter, tol, dtype=jnp.float32, eta0=None):
    """jaxopt.LBFGSB of value(η, ξ, θ) on x = (η, ξ, θ) with η ∈ [e^-30, e^30],
    ξ ∈ [0, ξ_max] (ξ pinned to 0 where `on` is False)."""
    k = stages

    def f(x):
        return value(x[:k], x[k : 2 * k], x[2 * k :].reshape(k, dv))

    n = 2 * k + k * dv
    x0 = jnp.zeros((n,), dtype).at[: 2 * k].set(1.0)
    x0 = x0.at[k : 2 * k].set(jnp.where(on, 1.0, 0.0))
    if eta0 is not None:
        x0 = x0.at[:k].set(jnp.clip(eta0, jnp.exp(-LOG_BOUND), jnp.exp(LOG_BOUND)))
    lower = jnp.full((n,), -jnp.inf, dtype).at[:k].set(jnp.exp(-LOG_BOUND)).at[k : 2 * k].set(0.0)
    upper = jnp.full((n,), jnp.inf, dtype).at[:k].set(jnp.exp(LOG_BOUND))
    upper = upper.at[k : 2 * k].set(jnp.where(on, XI_MAX, 0.0))
    import jaxopt  # imported here: it is only needed for this solver

    solver = jaxopt.LBFGSB(fun=f, maxiter=maxiter, tol=tol)
    x, state = solver.run(x0, bounds=(lower, upper))
    return (x[:k], x[k : 2 * k], x[2 * k :].reshape(k, dv)), state.iter_num, state.error < ACCEPT * tol


NEWTON_STEPS = 20  # fixed trip count: every problem of a batch costs the same
LINE_SEARCH = 10  # step sizes 1, 1/2, ..., 2^-9, all evaluated, the best taken


def _minimise_newton(value, stages: int, dv: int, on, maxiter, tol, dtype=jnp.float32, eta0=None):
    """Damped projected Newton of value(η (K,), ξ (K,), θ (K, dv)) over
    x = (log η, ξ, θ) in the box log η ∈ [-LOG_BOUND, LOG_BOUND], ξ ∈ [0, ξ_max],
    with a fixed trip count (`NEWTON_STEPS`; `maxiter` is not used).

    Each step: gradient and Hessian by autodiff; coordinates at a bound whose
    gradient points outwards are held (ξ where `on` is False always); the
    direction solves the free block with the eigenvalues' absolute values,
    floored (a descent direction also where the Hessian in log η is
    indefinite); then all LINE_SEARCH step sizes along the projected path are
    tried and the lowest value kept (none lower, as near the minimum in
    float32: of the steps whose value stays within rounding, the one with the
    smallest projected gradient, if smaller than now; else stay). ξ starts at 0 and is linear, so an inactive
    entropy bound is held at ξ = 0 exactly and an active one converges
    quadratically (a log ξ would creep towards 0 by one unit per step). A
    vmapped batch runs exactly the same work per problem. Converged: the
    projected gradient in (η, ξ, θ) is below ACCEPT·tol, the same test as the
    other minimisers. `eta0` (K,): where η starts (default 1; every minimiser
    takes it). Returns ((η, ξ, θ), steps, converged).
    """
    k = stages
    n = 2 * k + k * dv
    lower = jnp.concatenate([jnp.full((k,), -LOG_BOUND), jnp.zeros((k,)),
                             jnp.full((k * dv,), -jnp.inf)]).astype(dtype)
    upper = jnp.concatenate([jnp.full((k,), LOG_BOUND), jnp.full((k,), XI_MAX),
                             jnp.full((k * dv,), jnp.inf)]).astype(dtype)
    frozen = jnp.concatenate([jnp.zeros((k,), bool), ~on, jnp.zeros((k * dv,), bool)])

    def unpack(x):
        return jnp.exp(x[:k]), jnp.where(on, x[k : 2 * k], 0.0), x[2 * k :].reshape(k, dv)

    def f(x):
        return value(*unpack(x))

    def free_of(x, grad):
        at_low = (x <= lower) & (grad > 0)
        at_high = (x >= upper) & (grad < 0)
        return ~(at_low | at_high | frozen)

    def step(_, x):
        fx, grad = jax.value_and_grad(f)(x)
        hess = jax.hessian(f)(x)
        free = free_of(x, grad)
        both = free[:, None] & free[None, :]
        h = jnp.where(both, hess, jnp.eye(n, dtype=dtype))
        g = jnp.where(free, grad, 0.0)
        lam, vec = jnp.linalg.eigh(0.5 * (h + h.T))
        lam = jnp.maximum(jnp.abs(lam), 1e-6 * jnp.max(jnp.abs(lam)) + 1e-12)
        d = -(vec @ ((vec.T @ g) / lam))
        alphas = 0.5 ** jnp.arange(LINE_SEARCH, dtype=dtype)
        trials = jnp.clip(x[None, :] + alphas[:, None] * d[None, :], lower, upper)
        values = jax.vmap(f)(trials)
        values = jnp.where(jnp.isfinite(values), values, jnp.inf)
        best = jnp.argmin(values)
        ok = jnp.isfinite(fx) & (values[best] < fx) & jnp.all(jnp.isfinite(d))
        # near the minimum float32 cannot see the decrease: among the steps whose value
        # does not rise beyond rounding, take the one with the smallest projected gradient
        grads = jax.vmap(jax.grad(f))(trials)
        grads = jnp.where(jax.vmap(free_of)(trials, grads), grads, 0.0)
        norms = jnp.sum(grads**2, axis=1)
        flat = values <= fx + 1e-6 * (1.0 + jnp.abs(fx))
        norms = jnp.where(flat & jnp.isfinite(norms), norms, jnp.inf)
        least = jnp.argmin(norms)
        closer = (norms[least] < jnp.sum(g**2)) & jnp.all(jnp.isfinite(d))
        return jnp.where(ok, trials[best], jnp.where(closer, trials[least], x))

    def raw_error(x):
        grad = jax.grad(f)(x)
        grad = jnp.where(free_of(x, grad), grad, 0.0)
        g_eta = grad[:k] / jnp.exp(x[:k])  # ∂g/∂η = (∂g/∂log η) / η
        return jnp.sqrt(jnp.sum(g_eta**2) + jnp.sum(grad[k:] ** 2))

    x0 = jnp.zeros((n,), dtype)  # η = 1 (or eta0), ξ = 0, θ = 0
    if eta0 is not None:
        x0 = x0.at[:k].set(jnp.clip(jnp.log(eta0), -LOG_BOUND, LOG_BOUND))
    x = jax.lax.fori_loop(0, NEWTON_STEPS, step, x0)
    err = raw_error(x)
    return unpack(x), jnp.int32(NEWTON_STEPS), jnp.isfinite(err) & (err < ACCEPT * tol)


MINIMISERS = {"optax": _minimise_optax, "lbfgsb": _minimise_lbfgsb, "newton": _minimise_newton}


def _solve_raw(name: str, problem: DualProblem, maxiter, tol, l2=0.0, ratios=False):
    """One episodic/infinite-horizon dual minimised by `name`: ((η, ξ, θ), iterations, converged).
    `l2` adds the ridge (l2/2)‖θ‖² (see `solve`). `ratios` (traced bool, R̃ ≡ 0): η is
    held at 1, so the minimiser finds ξ/η and θ/η, and the result is returned scaled to
    η = e^-LOG_BOUND (see `solve`)."""

    def value(eta, xi, theta):
        eta = jnp.where(ratios, 1.0, eta[0])
        return dual_value(problem, eta, xi[0], theta[0]) + 0.5 * l2 * jnp.sum(theta**2)

    on = _entropy_on(problem)[None]
    (eta, xi, theta), it, conv = MINIMISERS[name](
        value, 1, problem.phi.shape[1], on, maxiter, tol, problem.rewards.dtype
    )
    shrink = jnp.where(ratios, jnp.exp(-LOG_BOUND), 1.0)
    return (jnp.where(ratios, shrink, eta[0]), xi[0] * shrink, theta[0] * shrink), it, conv


def _solve_optax(problem, maxiter, tol, l2=0.0, ratios=False):
    return _solve_raw("optax", problem, maxiter, tol, l2, ratios)


def _solve_lbfgsb(problem, maxiter, tol, l2=0.0, ratios=False):
    return _solve_raw("lbfgsb", problem, maxiter, tol, l2, ratios)


def _solve_newton(problem, maxiter, tol, l2=0.0, ratios=False):
    return _solve_raw("newton", problem, maxiter, tol, l2, ratios)


SOLVERS = {"optax": _solve_optax, "lbfgsb": _solve_lbfgsb, "newton": _solve_newton}


def _bisection_fallback(problem: DualProblem, theta):
    """KL-bounded weights by bisection on η, no entropy bound, θ = 0: (η, θ, KL ok)."""
    rewards = jnp.broadcast_to(problem.rewards[:, None], problem.valid.shape)
    log_eta, _, kl = _bisect_eta(problem, rewards)
    return jnp.exp(log_eta), jnp.zeros_like(theta), kl <= problem.epsilon + 1e-3


def _within_bounds(problem: DualProblem, eta, xi, theta, tol=1e-3):
    """The weights of eq. 2.16 at (η, ξ, θ) are finite, KL ≤ ε and, where the entropy
    term is on, -Σ w log p̃ ≤ κ̃ (both within `tol`)."""
    _, kl, ent, finite = measures(problem, eta, xi, theta)
    ent_ok = ~_entropy_on(problem) | (ent <= problem.kappa + tol)
    return finite & (kl <= problem.epsilon + tol) & ent_ok


def _optimal(problem: DualProblem, eta, xi, theta, l2):
    """The optimality conditions of the dual hold at (η, ξ, θ) (`_constraints_met`,
    `_matched`): a solution, whatever the minimiser's own stopping test said."""
    _, kl, ent, _ = measures(problem, eta, xi, theta)
    grad_theta = jax.grad(dual_value, argnums=3)(problem, eta, xi, theta) + l2 * theta
    return _constraints_met(problem, kl, ent, eta, xi) & _matched(grad_theta, problem.phi, problem.mask)


def solve(
    problem: DualProblem,
    solver: str = "newton",
    maxiter: int = 200,
    tol: float = 1e-5,
    entropy: bool = True,
    l2: float = 0.0,
):
    """Minimise the dual A.15 and return the weights of eq. 2.16 with diagnostics.

    `l2` > 0 adds a ridge (l2/2)‖θ‖² on the value parameters (in standardised
    reward units): the feature-matching constraint is then met up to λθ. With
    successor features and few samples per feature the unregularised dual can
    drift towards η → 0, ‖θ‖ → ∞ (a sample-based model lets V explain the
    returns sample by sample); a small ridge keeps the minimum interior.

    `solver` is static: "newton" (the default: damped projected Newton on
    log η, ξ, θ with a fixed trip count, so a vmapped batch never waits for its
    slowest problem; `_minimise_newton`), "optax" (optax.lbfgs on log η and a
    logistic ξ) or "lbfgsb" (jaxopt.LBFGSB with bounds on η, ξ);
    docs/DUAL_SOLVERS.md compares them (scripts/compare_dual_solvers.py).

    The entropy bound can be infeasible within the KL bound (options that
    overlap almost completely: no reweighting of the samples lowers the
    responsibility entropy enough); the dual is then unbounded below. So κ̃ is
    first raised to what the KL bound allows, κ̃' = max(κ̃, H_min + 0.1 (H_q -
    H_min)) with H_min from `min_entropy` and H_q the entropy under q: the
    update then separates the options as far as it may (`kappa` in the
    solution). Where H_q ≈ H_min (identical options) the bound is void and
    dropped for that update (`kappa` = ∞). Should the solve still fail (also
    without an entropy bound, when value features make it iterative), or ξ sit
    at its bound ξ_max, the update falls back to KL-bounded weights without
    the entropy bound and the feature matching (η by bisection so that KL = ε,
    θ = 0) and `entropy_fallback` says so (with successor features, A.29, the fallback
    minimises the dual without the entropy term instead, keeping the value
    function). `entropy=False` (static) skips the entropy term
    altogether (REPS, κ = ∞); with no value features either, η is the only
    variable and is found by bisection on ∂g/∂η = ε - KL (no iterative solver).

    Exactly constant returns (R̃ ≡ 0) make g - R̄ positively homogeneous in (η, ξ, θ):
    its minimum is the limit η → 0, where only ξ/η and θ/η shape the weights and
    every bounded parametrisation saturates. The minimiser then holds η at 1 and
    finds those ratios: the weights closest in KL to q p̃ that meet the entropy bound
    and the feature matching (every feasible w is optimal; this one changes the
    policy least). They are reported at η = e^-LOG_BOUND with ξ, θ scaled alike, so
    eq. 2.16 regenerates them and g ≈ R̄. Whatever the minimiser says, a solve whose
    weights break KL ≤ ε or the entropy bound does not count as converged.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown dual solver {solver!r}; allowed: {sorted(SOLVERS)}")
    std_problem, _, scale, constant = _standardise(problem)
    run = SOLVERS[solver]
    if not entropy:
        std_problem = std_problem._replace(kappa=jnp.float32(jnp.inf))
    else:
        std_problem = std_problem._replace(kappa=_feasible_kappa(std_problem))
    kappa_used = std_problem.kappa
    if not entropy and problem.phi.shape[1] == 0:
        # only η is free: ∂g/∂η = ε - KL, so the minimum is the root KL = ε
        rewards = jnp.broadcast_to(std_problem.rewards[:, None], std_problem.valid.shape)
        log_eta, _, kl0 = _bisect_eta(std_problem, rewards)
        eta, xi, theta = jnp.exp(log_eta), jnp.float32(0.0), jnp.zeros((0,))
        iterations, converged = jnp.int32(BISECTION_STEPS), kl0 <= std_problem.epsilon + 1e-3
    else:
        (eta, xi, theta), iterations, converged = run(std_problem, maxiter, tol, l2, constant)
        # a minimiser's verdict is only as good as its map: the weights must meet the
        # bounds; and a point meeting the optimality conditions is a solution whatever
        # the minimiser's stopping test said
        converged = converged & _within_bounds(std_problem, eta, xi, theta)
        converged = converged | _optimal(std_problem, eta, xi, theta, l2)
    xi = jnp.where(_entropy_on(std_problem), xi, 0.0)
    fallback = jnp.zeros((), bool)
    if entropy or problem.phi.shape[1] > 0:
        on = _entropy_on(std_problem)
        fallback = ~converged | (on & (xi > 0.99 * XI_MAX))
        if problem.phi_next is not None and entropy:
            # with successor features θ = 0 would make the weights myopic: solve again
            # without the entropy bound (η, θ)
            kl_only = std_problem._replace(kappa=jnp.float32(jnp.inf))
            (eta0, _, theta0), it0, conv0 = run(kl_only, maxiter, tol, l2, constant)
            conv0 = conv0 & _within_bounds(kl_only, eta0, 0.0, theta0)
            iterations = iterations + jnp.where(fallback, it0, 0)
            # ... and if that fails too, the bisection weights below
            conv0 = conv0 | _optimal(kl_only, eta0, 0.0, theta0, l2)
            eta1, theta1, conv1 = _bisection_fallback(std_problem, theta)
            eta0 = jnp.where(conv0, eta0, eta1)
            theta0 = jnp.where(conv0, theta0, theta1)
            conv0 = conv0 | conv1
        else:
            eta0, theta0, conv0 = _bisection_fallback(std_problem, theta)
        eta = jnp.where(fallback, eta0, eta)
        theta = jnp.where(fallback, theta0, theta)
        xi = jnp.where(fallback, 0.0, xi)
        converged = jnp.where(fallback, conv0, converged)
        std_problem = std_problem._replace(
            kappa=jnp.where(fallback, jnp.inf, std_problem.kappa)
        )
    log_w, kl, ent, finite = measures(std_problem, eta, xi, theta)
    grad_theta = jax.grad(dual_value, argnums=3)(std_problem, eta, xi, theta) + l2 * theta
    met = _constraints_met(std_problem, kl, ent, eta, xi)
    converged = converged | (met & _matched(grad_theta, std_problem.phi, std_problem.mask))
    # back to reward units: R = mean + scale R̃ ⇒ η, ξ, θ scale by `scale`
    # (the mean only shifts the normaliser, which cancels in the weights)
    unscaled = std_problem._replace(rewards=problem.rewards)
    value = dual_value(unscaled, eta * scale, xi * scale, theta * scale)
    return DualSolution(
        log_weights=log_w,
        eta=eta * scale,
        xi=xi * scale,
        theta=theta * scale,
        value=value,
        kl=kl,
        entropy=ent,
        iterations=iterations,
        converged=converged & finite,
        kappa=jnp.where(fallback, jnp.inf, kappa_used),
        entropy_fallback=fallback,
    )
