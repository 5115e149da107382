"""Gaussian-process reward model of active reward learning (§4.2.1).

Ratings are modelled as R̃(o) = R(o) + η, η ~ N(0, β), with R ~ GP(m, k) and the
squared-exponential kernel k(o, o') = θ0² exp(-½ Σ_d (o_d - o'_d)² / θ1_d²): one
length scale for all outcome dimensions (isotropic, the thesis) or one per dimension
(ARD). The mean m is a constant: fitted with the hyperparameters by the marginal
likelihood ("constant", the default), the mean of the ratings ("centred") or 0 (the
thesis' "zero mean prior"; on raw ratings of the scale of §4.6, around 1000, a
zero-mean GP explains the offset by noise and overestimates β several-fold, see the
tests).

Predictive distribution of a rating at o+ (the thesis' equations):
    μ(o+) = m + kᵀ K⁻¹ (R - m),      K = k(D, D) + β I,
    σ²(o+) = k(o+, o+) - kᵀ K⁻¹ k + β,
so β is inside σ² (`predict(..., noise=True)`, the default everywhere in `arl`): σ is
the uncertainty of the next rating, σ ≥ √β, and σ/√β > λ (§4.3.1) and the EPD noise
correction σ - √β (§4.4.1) read it that way. `noise=False` gives the latent R.

Data are fixed-size and padded (`GPData`: outcomes [n, d], ratings [n], mask [n]): a
padded row is decoupled (zero covariance, unit diagonal, zero residual), so it changes
no prediction and adds nothing to the log marginal likelihood, and the fit and the
predictions vmap over seeds whose rated sets have different sizes.

Hyperparameters live in log space (`GPParams`) and are fitted on the negative log
marginal likelihood by optax L-BFGS or by a damped Newton method on its analytic
Hessian, a fixed number of steps from `restarts` random starts vmapped at once
(default 20 for ARD, 5 isotropic), the best finite one kept (`fit`).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

MEANS = ("constant", "centred", "zero")
SOLVERS = {"lbfgs": 30, "newton": 10}  # hyperparameter solvers and their default steps
JITTER = 1e-6  # added to the diagonal, relative to θ0²
JITTER_STEPS = 4  # escalation: JITTER × 100^k, k = 0..3 (up to 1e0 θ0²), while not PD
# log-space box of the fit (after standardising the data): keeps L-BFGS away from
# the degenerate optima (β → 0 interpolation, length scales → 0 or ∞)
LOG_LENGTH = (math.log(1e-2), math.log(1e2))
LOG_SIGNAL = (math.log(1e-2), math.log(1e2))
LOG_NOISE = (math.log(1e-6), math.log(1e1))
LINESEARCH_STEPS = 8  # per L-BFGS step: bounds the cost of a fit (a zoom search can run long)


class GPData(NamedTuple):
    """Rated outcomes, padded to a fixed size; `mask` marks the rated rows."""

    x: jax.Array  # [n, d]
    y: jax.Array  # [n]
    mask: jax.Array  # [n] bool


class GPParams(NamedTuple):
    """θ = {θ0, θ1, β} in log space, and the constant mean m."""

    log_signal: jax.Array  # () log θ0
    log_lengths: jax.Array  # [1] isotropic or [d] ARD: log θ1
    log_noise: jax.Array  # () log β (a variance)
    mean: jax.Array  # () m

    @property
    def noise(self):
        return jnp.exp(self.log_noise)


class GPPosterior(NamedTuple):
    """The GP conditioned on `data`: the Cholesky factor of K and K⁻¹(R - m)."""

    params: GPParams
    data: GPData
    chol: jax.Array  # [n, n]
    alpha: jax.Array  # [n]


def empty(n: int, d: int, dtype=jnp.float32) -> GPData:
    """Room for n ratings of d-dimensional outcomes, none rated yet."""
    return GPData(jnp.zeros((n, d), dtype), jnp.zeros((n,), dtype), jnp.zeros((n,), bool))


def add(data: GPData, x, y) -> GPData:
    """`data` with (x, y) in its first free row (unchanged if it is full)."""
    i = jnp.argmin(data.mask)
    free = ~data.mask[i]
    return GPData(
        data.x.at[i].set(jnp.where(free, x, data.x[i])),
        data.y.at[i].set(jnp.where(free, y, data.y[i])),
        data.mask.at[i].set(True),
    )


def latest(data: GPData, m: int) -> GPData:
    """The last m rated rows (rows fill in order, `add`), padded: a fixed-size window."""
    order = jnp.argsort(-jnp.where(data.mask, jnp.arange(data.mask.shape[0]), -1))[:m]
    return GPData(data.x[order], data.y[order], data.mask[order])


def kernel(params: GPParams, a, b):
    """k(a_i, b_j) [n, m] of the squared-exponential kernel (ARD if several lengths)."""
    ls = jnp.exp(params.log_lengths)
    a, b = a / ls, b / ls
    # ‖a - b‖² by a matrix product: no [n, m, d] difference array (slow on the CPU)
    d2 = jnp.sum(a * a, -1)[:, None] + jnp.sum(b * b, -1)[None, :] - 2.0 * a @ b.T
    return jnp.exp(2.0 * params.log_signal) * jnp.exp(-0.5 * jnp.maximum(d2, 0.0))


def _gram(params: GPParams, data: GPData):
    """K + β I over the rated rows (identity on padding), without the jitter."""
    m = data.mask
    k = kernel(params, data.x, data.x)
    k = jnp.where(m[:, None] & m[None, :], k, 0.0)
    return k + jnp.diag(jnp.where(m, params.noise, 1.0))


@jax.custom_vjp
def jittered_cholesky(a, unit):
    """Lower Cholesky factor of a + diag(unit) j with the smallest j = JITTER · 100^k
    (k < JITTER_STEPS) that factorises; NaN if none does (`factor_ok` says which).
    `unit` [n]: each row's jitter scale (θ0² on rated rows, 0 on padding).

    The escalation is a while loop that runs no step when the first jitter works, so
    a well-conditioned matrix costs one factorisation; the gradient is the adjoint of
    the Cholesky factorisation at the jitter used (the jitter is a constant)."""
    return _escalate(a, unit)[0]


def _escalate(a, unit):
    def chol(k):
        return jnp.linalg.cholesky(a + jnp.diag(unit * (JITTER * 100.0**k)))

    def failing(state):
        k, c = state
        return (k < JITTER_STEPS - 1) & ~jnp.all(jnp.isfinite(c))

    k, c = jax.lax.while_loop(failing, lambda s: (s[0] + 1, chol(s[0] + 1)), (0, chol(0)))
    return c, k


def _jittered_fwd(a, unit):
    c, k = _escalate(a, unit)
    return c, (c, k)


def _jittered_bwd(res, g):
    """Ā = ½ (S + Sᵀ), S = L⁻ᵀ Φ(Lᵀ L̄) L⁻¹ with Φ the lower triangle, diagonal halved
    (the adjoint of A = L Lᵀ for symmetric A, as jax.numpy's own Cholesky rule); the
    jitter scales get diag(Ā) times the jitter used."""
    c, k = res
    phi = jnp.tril(c.T @ g)
    phi = phi - 0.5 * jnp.diag(jnp.diagonal(phi))
    tri = jax.scipy.linalg.solve_triangular
    s = tri(c, tri(c, phi.T, lower=True, trans=1).T, lower=True, trans=1)  # L⁻ᵀ Φ L⁻¹
    a_bar = 0.5 * (s + s.T)
    return a_bar, jnp.diagonal(a_bar) * (JITTER * 100.0**k)


jittered_cholesky.defvjp(_jittered_fwd, _jittered_bwd)


def factor_ok(post: "GPPosterior"):
    """The Gram matrix of `post` factorised with one of the escalated jitters."""
    return jnp.all(jnp.isfinite(post.chol))


def condition(params: GPParams, data: GPData) -> GPPosterior:
    unit = jnp.where(data.mask, jnp.exp(2.0 * params.log_signal), 0.0)
    chol = jittered_cholesky(_gram(params, data), unit.astype(data.y.dtype))
    resid = jnp.where(data.mask, data.y - params.mean, 0.0)
    alpha = jax.scipy.linalg.cho_solve((chol, True), resid)
    return GPPosterior(params, data, chol, alpha)


def predict(post: GPPosterior, xs, noise: bool = True):
    """Predictive mean and variance [m] at outcomes xs [m, d]; `noise`: β inside σ²."""
    p, data = post.params, post.data
    ks = jnp.where(data.mask[:, None], kernel(p, data.x, xs), 0.0)  # [n, m]
    mean = p.mean + ks.T @ post.alpha
    v = jax.scipy.linalg.solve_triangular(post.chol, ks, lower=True)
    var = jnp.exp(2.0 * p.log_signal) - jnp.sum(v * v, axis=0)
    var = jnp.maximum(var, 0.0) + (p.noise if noise else 0.0)
    return mean, var


def posterior_cov(post: GPPosterior, a, b):
    """Posterior covariance of the latent R between outcomes a [m, d] and b [k, d]."""
    p, data = post.params, post.data
    ka = jnp.where(data.mask[:, None], kernel(p, data.x, a), 0.0)
    kb = jnp.where(data.mask[:, None], kernel(p, data.x, b), 0.0)
    va = jax.scipy.linalg.solve_triangular(post.chol, ka, lower=True)
    vb = jax.scipy.linalg.solve_triangular(post.chol, kb, lower=True)
    return kernel(p, a, b) - va.T @ vb


def log_marginal_likelihood(params: GPParams, data: GPData):
    """log p(R | D, θ) over the rated rows (Rasmussen & Williams eq. 2.30)."""
    post = condition(params, data)
    resid = jnp.where(data.mask, data.y - params.mean, 0.0)
    n = jnp.sum(data.mask)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(post.chol)))  # padded rows add log 1
    return -0.5 * resid @ post.alpha - 0.5 * logdet - 0.5 * n * jnp.log(2.0 * jnp.pi)


def _clip(p: GPParams) -> GPParams:
    return p._replace(
        log_signal=jnp.clip(p.log_signal, *LOG_SIGNAL),
        log_lengths=jnp.clip(p.log_lengths, *LOG_LENGTH),
        log_noise=jnp.clip(p.log_noise, *LOG_NOISE),
    )


def _scales(data: GPData):
    """Mean and std of the ratings and std of each outcome dimension (masked)."""
    n = jnp.maximum(jnp.sum(data.mask), 1)
    w = data.mask.astype(data.y.dtype)
    ym = jnp.sum(w * data.y) / n
    ys = jnp.sqrt(jnp.sum(w * (data.y - ym) ** 2) / n)
    xm = jnp.sum(w[:, None] * data.x, axis=0) / n
    xs = jnp.sqrt(jnp.sum(w[:, None] * (data.x - xm) ** 2, axis=0) / n)
    return ym, jnp.where(ys > 0, ys, 1.0), jnp.where(xs > 0, xs, 1.0)


def fit(key, data: GPData, ard: bool = False, mean: str = "constant", restarts: int | None = None,
        steps: int | None = None, start: GPParams | None = None, solver: str = "lbfgs") -> GPParams:
    """Hyperparameters maximising the log marginal likelihood (§4.2.1).

    The data are standardised (ratings by their mean and std, each outcome dimension by
    its std with ARD, all by their geometric mean otherwise) and the search runs in that
    frame within the `LOG_*` box: `restarts` starts (default 20 with ARD, 5 isotropic)
    drawn around θ0 = 1, θ1 = 1, β = 0.1 (the first one `start`, e.g. the previous fit,
    when given), each `steps` iterations of `solver`, vmapped; the best finite optimum is
    mapped back. Solvers: "lbfgs" (optax L-BFGS with a zoom line search, 30 steps by
    default) or "newton" (`_newton_run`: damped Newton on the analytic gradient and
    Hessian, 10 steps by default; the same optima at a fraction of the factorisations,
    `scripts/bench_gp.py`). Cost: every evaluation factorises the full padded [n, n]
    matrix, so keep n (`empty`) near the ratings expected.
    `mean`: "constant" (m fitted), "centred" (m = mean rating) or "zero".
    """
    if mean not in MEANS:
        raise ValueError(f"GP mean must be one of {MEANS}, got {mean!r}")
    if solver not in SOLVERS:
        raise ValueError(f"GP solver must be one of {SOLVERS}, got {solver!r}")
    restarts = restarts or (20 if ard else 5)
    steps = steps or SOLVERS[solver]
    ym, ys, xs = _scales(data)
    if not ard:  # one scale for all dimensions keeps an isotropic kernel isotropic
        xs = jnp.full_like(xs, jnp.exp(jnp.mean(jnp.log(xs))))
    centre = ym if mean != "zero" else 0.0
    z = GPData(data.x / xs, (data.y - centre) / ys, data.mask)
    d = data.x.shape[1]
    nl = d if ard else 1
    size = 3 + nl  # log θ0, log θ1 [nl], log β, m

    def unpack(v):
        return _clip(GPParams(v[0], v[1:1 + nl], v[1 + nl], v[2 + nl] if mean == "constant" else jnp.zeros((), v.dtype)))

    def loss(v):
        return -log_marginal_likelihood(unpack(v), z)

    if solver == "newton":
        run = functools.partial(_newton_run, z=z, d2=_sq_dists(z.x, ard), fit_mean=mean == "constant", steps=steps)
    else:
        run = functools.partial(_lbfgs_run, loss=loss, steps=steps)
    base = jnp.concatenate([jnp.zeros(1 + nl), jnp.array([jnp.log(0.1), 0.0])])
    starts = base + jax.random.normal(key, (restarts, size)) * jnp.concatenate(
        [jnp.full(1 + nl, 0.7), jnp.array([1.0, 0.3])])
    first = base
    if start is not None:  # the given parameters in the standardised frame
        s0 = _clip(start)
        first = jnp.concatenate([
            jnp.reshape(s0.log_signal - jnp.log(ys), (1,)),
            jnp.broadcast_to(s0.log_lengths - jnp.log(xs[:nl]), (nl,)),
            jnp.reshape(s0.log_noise - 2.0 * jnp.log(ys), (1,)),
            jnp.reshape((s0.mean - centre) / ys, (1,)),
        ])
    starts = starts.at[0].set(first).astype(data.y.dtype)
    if mean != "constant":
        starts = starts.at[:, -1].set(0.0)
    vs, losses = jax.vmap(run)(starts)
    losses = jnp.where(jnp.isfinite(losses), losses, jnp.inf)
    p = unpack(vs[jnp.argmin(losses)])
    return GPParams(
        log_signal=p.log_signal + jnp.log(ys),
        log_lengths=p.log_lengths + (jnp.log(xs) if ard else jnp.log(xs[:1])),
        log_noise=p.log_noise + 2.0 * jnp.log(ys),
        mean=centre + ys * p.mean,
    )


def _lbfgs_run(v0, loss, steps):
    """`steps` optax L-BFGS steps on `loss` from v0: (v, loss(v))."""
    opt = optax.lbfgs(linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=LINESEARCH_STEPS))
    value_and_grad = optax.value_and_grad_from_state(loss)

    def step(carry, _):
        v, state = carry
        value, grad = value_and_grad(v, state=state)
        updates, state = opt.update(grad, state, v, value=value, grad=grad, value_fn=loss)
        return (optax.apply_updates(v, updates), state), None

    (v, _), _ = jax.lax.scan(step, (v0, opt.init(v0)), None, length=steps)
    return v, loss(v)


def _sq_dists(x, ard: bool):
    """[nl, n, n] squared differences of the rows of x per dimension (ARD) or summed (nl = 1)."""
    if ard:
        return (x.T[:, :, None] - x.T[:, None, :]) ** 2
    sq = jnp.sum(x * x, -1)
    return jnp.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0)[None]


def _box(nl: int, dtype):
    """Lower and upper bounds of v = (log θ0, log θ1 [nl], log β, m): the `LOG_*` box."""
    inf = jnp.inf
    lo = jnp.array([LOG_SIGNAL[0]] + [LOG_LENGTH[0]] * nl + [LOG_NOISE[0], -inf], dtype)
    hi = jnp.array([LOG_SIGNAL[1]] + [LOG_LENGTH[1]] * nl + [LOG_NOISE[1], inf], dtype)
    return lo, hi


def newton_terms(v, z: GPData, d2, fit_mean: bool = True):
    """f = -log p(z | θ) at v = (log θ0, log θ1 [nl], log β, m), its gradient and its
    Hessian, analytically (Rasmussen & Williams §5.4.1 and its second derivative):

        ∂f/∂θi = -½ αᵀ Dᵢ α + ½ tr(K⁻¹ Dᵢ),      α = K⁻¹ (z - m),  Dᵢ = ∂K/∂θi,
        ∂²f/∂θi∂θj = (Dᵢα)ᵀ K⁻¹ Dⱼ α - ½ tr(K⁻¹Dᵢ K⁻¹Dⱼ) - ½ αᵀ Dᵢⱼ α + ½ tr(K⁻¹ Dᵢⱼ),
        ∂f/∂m = -1ᵀα,  ∂²f/∂m² = 1ᵀK⁻¹1,  ∂²f/∂m∂θi = 1ᵀK⁻¹Dᵢα,

    with Dᵢ of the squared-exponential kernel in log space (K_f = θ0² E, E = exp(-½ Σ rₖ),
    rₖ = dₖ²/θ1ₖ²): 2K_f, K_f rₖ and βI. Also returns the Fisher information
    (½ tr(K⁻¹Dᵢ K⁻¹Dⱼ), 1ᵀK⁻¹1 for m), positive definite where the Hessian is not. The
    jitter of `jittered_cholesky` belongs to K_f (it scales with θ0²), as in
    `log_marginal_likelihood`'s gradient. `d2`: `_sq_dists` of z.x. Without `fit_mean`
    m is held (zero gradient, unit curvature)."""
    nl = d2.shape[0]
    p = _clip(GPParams(v[0], v[1:1 + nl], v[1 + nl], v[2 + nl]))
    mask, dt = z.mask, z.y.dtype
    mf = mask.astype(dt)
    n = mask.shape[0]
    pair = mask[:, None] & mask[None, :]
    s2, beta = jnp.exp(2.0 * p.log_signal), p.noise
    r = d2 / jnp.exp(2.0 * p.log_lengths)[:, None, None]
    e = jnp.where(pair, jnp.exp(-0.5 * jnp.sum(r, 0)), 0.0)
    chol, k = _escalate(s2 * e + jnp.diag(jnp.where(mask, beta, 1.0)), s2 * mf)
    kf = s2 * (e + jnp.diag(mf * (JITTER * 100.0**k)))
    li = jax.scipy.linalg.solve_triangular(chol, jnp.eye(n, dtype=dt), lower=True)
    ki = li.T @ li
    resid = jnp.where(mask, z.y - p.mean, 0.0)
    a = ki @ resid
    f = 0.5 * resid @ a + jnp.sum(jnp.log(jnp.diagonal(chol))) + 0.5 * jnp.sum(mf) * jnp.log(2.0 * jnp.pi)
    dk = [2.0 * kf] + [kf * r[j] for j in range(nl)]  # kernel derivatives; the noise's is β diag(mask)
    w = [ki @ di for di in dk] + [ki * (beta * mf)[None, :]]  # K⁻¹ Dᵢ
    da = [di @ a for di in dk] + [beta * mf * a]
    wa = [wi @ a for wi in w]
    m = 2 + nl  # kernel and noise parameters; then m
    grad = [-0.5 * a @ da[i] + 0.5 * jnp.trace(w[i]) for i in range(m)] + [-jnp.sum(a) * fit_mean]
    second = {(0, 0): 2.0 * dk[0], (1 + nl, 1 + nl): jnp.diag(beta * mf)}
    for j in range(nl):
        second[(0, 1 + j)] = 2.0 * dk[1 + j]
        for i in range(j, nl):
            second[(1 + j, 1 + i)] = dk[1 + j] * r[i] - (2.0 * dk[1 + j] if i == j else 0.0)
    hess = jnp.zeros((m + 1, m + 1), dt)
    fisher = jnp.zeros((m + 1, m + 1), dt)
    for i in range(m):
        for j in range(i, m):
            tr = 0.5 * jnp.sum(w[i] * w[j].T)
            h = da[i] @ wa[j] - tr
            if (i, j) in second:
                h = h - 0.5 * a @ (second[(i, j)] @ a) + 0.5 * jnp.sum(ki * second[(i, j)])
            hess = hess.at[i, j].set(h).at[j, i].set(h)
            fisher = fisher.at[i, j].set(tr).at[j, i].set(tr)
        hm = jnp.sum(wa[i]) * fit_mean
        hess = hess.at[i, m].set(hm).at[m, i].set(hm)
    curv = jnp.where(fit_mean, jnp.sum(jnp.where(pair, ki, 0.0)), 1.0)
    hess, fisher = hess.at[m, m].set(curv), fisher.at[m, m].set(curv)
    return f, jnp.stack(grad), hess, fisher


def _newton_run(v0, z: GPData, d2, fit_mean: bool, steps: int):
    """`steps` damped Newton iterations on -log p(z | θ) from v0, projected on the box:
    the step solves (M + λ diag M) δ = -g with M the Hessian where it is positive
    definite, else the Fisher information; a step is kept if it does not raise f (then
    λ × 0.3), else the iterate stays and λ × 10 (Levenberg-Marquardt). Each iteration
    evaluates `newton_terms` once, at the proposed point. Returns (v, f(v))."""
    lo, hi = _box(d2.shape[0], v0.dtype)
    eye = jnp.eye(v0.shape[0], dtype=v0.dtype)

    def terms(v):
        f, g, h, fisher = newton_terms(v, z, d2, fit_mean)
        pd = jnp.all(jnp.linalg.eigvalsh(h) > 0)
        return f, g, jnp.where(pd, h, fisher)

    def propose(v, g, mat, lam):
        damped = mat + lam * jnp.diag(jnp.diagonal(mat)) + 1e-9 * eye
        return jnp.clip(v - jnp.linalg.solve(damped, g), lo, hi)

    def step(carry, _):
        best, trial, lam = carry
        f, g, mat = terms(trial)
        keep = jnp.isfinite(f) & (f <= best[1])
        best = jax.tree.map(lambda new, old: jnp.where(keep, new, old), (trial, f, g, mat), best)
        lam = jnp.where(keep, lam * 0.3, lam * 10.0)
        return (best, propose(best[0], best[2], best[3], lam), lam), None

    v0 = jnp.clip(v0, lo, hi)
    f0, g0, m0 = terms(v0)
    lam0 = jnp.asarray(0.1, v0.dtype)
    best = (v0, jnp.where(jnp.isfinite(f0), f0, jnp.inf), g0, m0)
    (best, _, _), _ = jax.lax.scan(step, (best, propose(v0, g0, m0, lam0), lam0), None, length=steps)
    return best[0], best[1]


def refit(key, data: GPData, params: GPParams, min_ratings: int, window: int, ard: bool = False,
          mean: str = "constant", restarts: int | None = None, steps: int | None = None, new=True,
          solver: str = "lbfgs") -> GPParams:
    """Hyperparameters after new ratings (Table 4.1, step 3): `fit` to the latest `window`
    ratings from `params` once `min_ratings` are in (and `new` ratings came); until then
    `params` with the mean rating as m (a zero mean under ratings near 1000 would make a
    rated outcome the maximiser of every acquisition function)."""
    n = jnp.sum(data.mask)
    centred = jnp.sum(jnp.where(data.mask, data.y, 0.0)) / jnp.maximum(n, 1)
    kept = params._replace(mean=jnp.where(n >= min_ratings, params.mean, centred))
    return jax.lax.cond(new & (n >= min_ratings),
                        lambda: fit(key, latest(data, window), ard, mean, restarts, steps, kept, solver),
                        lambda: kept)


def summary(params: GPParams) -> dict:
    """The hyperparameters as metrics: √β, θ0, mean θ1, m."""
    return {"gp_noise_sd": jnp.sqrt(params.noise), "gp_signal": jnp.exp(params.log_signal),
            "gp_length": jnp.mean(jnp.exp(params.log_lengths)), "gp_mean": params.mean}
