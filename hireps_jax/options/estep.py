"""E-step of the option HMM (§3.2.2, eqs. 3.6-3.12), log-space in and out.

Latent per step t (0-based here, 1-based in the thesis): the active option o_t and the
termination event b_t that preceded it. Conventions:

- b_0 = 1 is forced: o_0 ~ π(o|s_0).
- For t ≥ 1, p(b_t = 1 | s_t, o_{t-1}) = β_{o_{t-1}}(s_t): the termination of the
  PREVIOUS option evaluated in the NEW state (as eq. 3.13 writes it). If b_t = 0 then
  o_t = o_{t-1}; if b_t = 1 then o_t ~ π(o|s_t), re-drawing the same option allowed
  (eq. 3.1).
- Emission: π(a_t|s_t, o_t).

Inputs of one sequence, all [T, O] except the mask:
  log_term[t, o]   = log β_o(s_t) for previous option o (row 0 ignored),
  log_noterm[t, o] = log(1 - β_o(s_t)) (optional: `log1mexp(log_term)` if not given;
                     pass it, e.g. as log_sigmoid(-logit), to keep hard zeros/ones exact),
  log_act[t, o]    = log π(o|s_t),
  log_lik[t, o]    = log π(a_t|s_t, o),
  mask[t]          = True on the valid prefix of a padded sequence.

The transition from (o_{t-1}, b_{t-1}) depends on o_{t-1} only, so the backward message
β_t(o_t, b_t) of eq. 3.11 depends on o_t only and both recursions (3.10, 3.12) cost
O(O) per step: no (2O × 2O) matrix is built. Inputs and outputs are logs; the
recursions run on messages normalised at every step, with each step's emissions
shifted by their maximum over the options and the normaliser kept as a log (the scaled
forward-backward: c_t = log p(a_t | a_{0:t-1}, s_{0:t}) sums to the log-likelihood), so
log-likelihood terms of -1e3 or probabilities below 1e-300 lose nothing and the loops
hold no log or exp. Only a factor smaller than
the dtype's range relative to the largest one of its step (1e-308 in float64, 1e-38 in
float32) counts as zero.

Outputs (`Posterior`), zero at padded steps:
  gamma[t, o, b]   = p(o_t = o, b_t = b | τ) (eq. 3.7; b index 1 = terminated),
  occupancy[t, o]  = p(o_t = o | τ) = Σ_b γ_t(o, b), the sub-policy weights w_A (eq. 3.16),
  term_joint[t, o] = p(o_t = o, b_{t+1} = 1 | τ) = Σ ξ_t(o, ·, ·, 1) (eq. 3.9); zero at
                     the last valid step,
  w_B, t_B [T, O]  = eq. 3.14 in the thesis' indexing: row t is option o_t, whose
                     termination b_{t+1} is decided in state s_{t+1}; w_B = occupancy
                     with the last valid step zeroed, t_B = term_joint / occupancy,
  w_O [T], t_O [T, O] = eq. 3.15: w_O = p(b_t = 1 | τ) (1 at t = 0), t_O = p(o_t | b_t = 1, τ).
A sequence whose actions are impossible (some c_t = -inf) gets log_likelihood -inf and
all-zero posteriors, so it drops out of an M-step instead of spreading NaN;
`first_impossible_step` says where. Nothing is normalised at such a step, so every later
valid c_t is -inf as well (step_log_evidence keeps 0 at padded steps).

`dense_forward_backward` is the plain 2O-state HMM (state k = b·O + o) with the full
transition matrix per step: the reference the tests check `forward_backward` against.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp


def unroll(n_options: int) -> int:
    """Time steps per loop trip of the scans. On the 2-core CPU (scripts/bench_hmm.py)
    4 trips cost less loop overhead from 20 options on, but made the O = 4 E-step of one
    sequence 2.2× slower than 1 (T = 100 and 500, float32)."""
    return 1 if n_options <= 8 else 4


class Posterior(NamedTuple):
    log_likelihood: jax.Array  # () log p(a_{0:T-1} | s_{0:T-1}); -inf if impossible
    step_log_evidence: jax.Array  # [T] c_t = log p(a_t | a_{<t}); 0 if padded, -inf once impossible
    gamma: jax.Array  # [T, O, 2] p(o_t, b_t | τ)
    occupancy: jax.Array  # [T, O] p(o_t | τ)
    term_joint: jax.Array  # [T, O] p(o_t, b_{t+1} = 1 | τ)
    w_B: jax.Array  # [T, O] eq. 3.14 weights
    t_B: jax.Array  # [T, O] eq. 3.14 targets
    w_O: jax.Array  # [T] eq. 3.15 weights
    t_O: jax.Array  # [T, O] eq. 3.15 targets


def log1mexp(x):
    """log(1 - exp(x)) for x ≤ 0, accurate near 0 and at -inf (Mächler 2012)."""
    x = jnp.minimum(x, 0.0)
    near = x > -0.6931471805599453
    safe_near = jnp.where(near, x, -1.0)
    safe_far = jnp.where(near, -1.0, x)
    return jnp.where(near, jnp.log(-jnp.expm1(safe_near)), jnp.log1p(-jnp.exp(safe_far)))


def mask_padding(x, mask):
    """x [..., T, ...] with padded steps (mask False) set to 0, so NaN padding is harmless."""
    m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
    return jnp.where(m, x, jnp.zeros((), x.dtype))


def _safe_sub(a, c):
    """a - c, with c = -inf treated as 0 (an impossible step normalises nothing)."""
    return a - jnp.where(jnp.isfinite(c), c, 0.0)


def _prepare(log_term, log_act, log_lik, mask, log_noterm):
    """Sanitise padded steps and force b_0 = 1."""
    log_term, log_act, log_lik = map(jnp.asarray, (log_term, log_act, log_lik))
    dtype = jnp.result_type(log_term, log_act, log_lik, jnp.float32)
    log_term, log_act, log_lik = (x.astype(dtype) for x in (log_term, log_act, log_lik))
    log_noterm = log1mexp(log_term) if log_noterm is None else jnp.asarray(log_noterm, dtype)
    mask = jnp.asarray(mask, bool)
    valid = mask[:, None]
    zero = jnp.zeros((), dtype)
    first = (jnp.arange(mask.shape[0]) == 0)[:, None]
    log_term = jnp.where(valid & ~first, log_term, zero)
    log_noterm = jnp.where(valid & ~first, log_noterm, -jnp.inf)
    log_act = jnp.where(valid, log_act, zero)
    log_lik = jnp.where(valid, log_lik, zero)
    return log_term, log_noterm, log_act, log_lik, mask


def _scaled_inputs(log_term, log_noterm, log_act, log_lik, valid):
    """Per-step factors in probability space, the emissions shifted by their maximum
    ℓ_t = max_o log π(a_t|s_t, o) (0 where no option explains a_t), so each lies in [0, 1]
    and log-likelihoods of -1e3 cost nothing: (β, 1 - β, π(o|s) L, (1 - β) L, ℓ) with
    L = exp(log_lik - ℓ_t)."""
    shift = jnp.max(log_lik, axis=-1)
    shift = jnp.where(jnp.isfinite(shift) & valid, shift, 0.0)
    log_lik = log_lik - shift[:, None]
    return jnp.exp(log_term), jnp.exp(log_noterm), jnp.exp(log_act + log_lik), jnp.exp(log_noterm + log_lik), shift


def forward_backward(log_term, log_act, log_lik, mask, log_noterm=None) -> Posterior:
    """Structured forward-backward of one sequence, O(T·O) (eqs. 3.8-3.12).

    Args are [T, O] log arrays and a [T] bool mask as in the module docstring; vmap over
    sequences (and seeds) for batches. The recursions run on per-step normalised
    probabilities (the scaled forward-backward): the messages sum to one at every step,
    the emissions are shifted by their per-step maximum (`_scaled_inputs`), and each
    step's normaliser is kept as a log, c_t = log z_t + ℓ_t, so nothing over- or
    underflows that the log-space recursion would keep (a factor below the dtype's
    smallest number relative to the step's largest one counts as zero: 1e-308 in
    float64, 1e-38 in float32), without a log or exp inside the loop.
    """
    log_term, log_noterm, log_act, log_lik, mask = _prepare(
        log_term, log_act, log_lik, mask, log_noterm
    )
    T, O = log_lik.shape
    dtype = log_lik.dtype
    is_first = jnp.arange(T) == 0
    term, _, new, stay, shift = _scaled_inputs(log_term, log_noterm, log_act, log_lik, mask)

    # forward (3.10): carry the normalised marginal α̂_{t-1}(o) = Σ_b α̂_{t-1}(o, b); the
    # loop keeps only it and z_t, α̂_t(o, b) is rebuilt from them after the loop
    def fwd(prev_m, x):
        bt, new_t, stay_t, valid, first = x
        into = jnp.where(first, 1.0, jnp.sum(prev_m * bt))  # Σ_p α̂(p) β_p(s_t)
        u = prev_m * stay_t + into * new_t  # Σ_b: b_t = 0 (the option goes on) + b_t = 1 (new)
        z = jnp.sum(u)
        m = jnp.where(valid, u / jnp.where(z > 0, z, 1.0), prev_m)  # z = 0: impossible step
        return m, (jnp.where(valid, z, 1.0), m)

    init = jnp.full((O,), 1.0 / O, dtype)  # unused at t = 0
    _, (z, marg) = jax.lax.scan(fwd, init, (term, new, stay, mask, is_first), unroll=unroll(O))
    prev = jnp.concatenate([init[None], marg[:-1]], axis=0)  # α̂_{t-1}
    into = jnp.where(is_first[:, None], 1.0, jnp.sum(prev * term, axis=-1, keepdims=True))

    # backward (3.12): β̂_{t-1}(p) from step t, β̂ = 1 at and after the last valid step
    def bwd(beta_next, x):
        bt, new_t, stay_t, valid, zt = x
        into = jnp.sum(new_t * beta_next)  # Σ_o π(o|s_t) π(a_t|s_t,o) β̂_t(o)
        beta = (bt * into + stay_t * beta_next) / jnp.where(zt > 0, zt, 1.0)
        return jnp.where(valid, beta, jnp.ones_like(beta)), beta_next  # emits β̂_t

    _, beta = jax.lax.scan(bwd, jnp.ones((O,), dtype), (term, new, stay, mask, z), reverse=True,
                           unroll=unroll(O))

    # γ_t(o, b) = α̂_t(o, b) β̂_t(o), α̂_t rebuilt from α̂_{t-1} and z_t; b = 0 and b = 1 apart
    scaled_beta = beta / jnp.where(z > 0, z, 1.0)[:, None]
    gamma_stay, gamma_new = prev * stay * scaled_beta, into * new * scaled_beta
    # p(o_t = p | b_{t+1} = 1, τ) ∝ α̂_t(p) β_p(s_{t+1}): ξ_t factorises given b_{t+1} = 1
    nxt_term = jnp.concatenate([term[1:], jnp.ones((1, O), dtype)], axis=0)
    split = marg * nxt_term
    total = jnp.sum(split, axis=-1, keepdims=True)
    split = split / jnp.where(total > 0, total, 1.0)
    c = jnp.where(mask, jnp.log(z) + shift, 0.0)
    return _finish(gamma_stay, gamma_new, split, jnp.sum(c), c, mask, split_given_term=True)


def _finish(gamma_stay, gamma_new, tj, log_ll, c, mask, split_given_term=False) -> Posterior:
    """Posteriors, eq. 3.14/3.15 weights and targets from γ_t(o, b) ([T, O] for b = 0 and
    b = 1, kept apart until the end: a trailing axis of 2 vectorises badly) and the
    term_joint factor."""
    dtype = gamma_stay.dtype
    total = jnp.sum(gamma_stay + gamma_new, axis=1, keepdims=True)  # α̂·β̂ = γ up to rounding
    possible = jnp.isfinite(log_ll)
    valid = (mask & possible)[:, None]
    scale = jnp.where(valid, 1.0 / jnp.where(total > 0, total, 1.0), 0.0)
    gamma_stay, gamma_new = gamma_stay * scale, gamma_new * scale
    occupancy = gamma_stay + gamma_new
    w_O = jnp.sum(gamma_new, axis=-1)
    t_O = jnp.where(w_O[:, None] > 0, gamma_new / jnp.where(w_O > 0, w_O, 1.0)[:, None], 0.0)
    has_next = valid & jnp.concatenate([mask[1:], jnp.zeros((1,), bool)])[:, None]
    if split_given_term:  # tj holds p(o_t | b_{t+1} = 1, τ): times p(b_{t+1} = 1 | τ)
        w_next = jnp.concatenate([w_O[1:], jnp.zeros((1,), dtype)])
        term_joint = tj * w_next[:, None]
    else:
        term_joint = tj
    term_joint = jnp.where(has_next, term_joint, 0.0)
    w_B = jnp.where(has_next, occupancy, 0.0)
    t_B = jnp.where(w_B > 0, term_joint / jnp.where(w_B > 0, w_B, 1.0), 0.0)
    t_B = jnp.clip(t_B, 0.0, 1.0)
    return Posterior(
        log_likelihood=jnp.where(possible, log_ll, -jnp.inf),
        step_log_evidence=c,
        gamma=jnp.stack([gamma_stay, gamma_new], axis=-1),
        occupancy=occupancy,
        term_joint=term_joint,
        w_B=w_B,
        t_B=t_B,
        w_O=w_O,
        t_O=t_O,
    )


def first_impossible_step(log_term, log_act, log_lik, mask, log_noterm=None):
    """First valid step whose action has probability 0 given the past (c_t = -inf), or -1."""
    c = forward_backward(log_term, log_act, log_lik, mask, log_noterm).step_log_evidence
    bad = jnp.isneginf(c) & jnp.asarray(mask, bool)
    return jnp.where(jnp.any(bad), jnp.argmax(bad), -1)


def dense_transitions(log_term, log_noterm, log_act):
    """log p(o_t, b_t | o_{t-1}, b_{t-1}, s_t) of one step as a (2O × 2O) matrix, k = b·O + o."""
    O = log_act.shape[-1]
    eye = jnp.eye(O, dtype=bool)
    stay = jnp.where(eye, log_noterm[:, None], -jnp.inf)  # [p, o]
    switch = log_term[:, None] + log_act[None, :]  # [p, o]
    from_p = jnp.concatenate([stay, switch], axis=1)  # [p, (b, o)]
    return jnp.concatenate([from_p, from_p], axis=0)  # the previous b does not matter


def dense_forward_backward(log_term, log_act, log_lik, mask, log_noterm=None) -> Posterior:
    """Plain 2O-state HMM forward-backward in log space, building the full transition
    matrix per step (O(T·O²)): the reference for `forward_backward`."""
    log_term, log_noterm, log_act, log_lik, mask = _prepare(
        log_term, log_act, log_lik, mask, log_noterm
    )
    T, O = log_lik.shape
    dtype = log_lik.dtype
    trans = jax.vmap(dense_transitions)(log_term, log_noterm, log_act)  # [T, 2O, 2O]
    emit = jnp.concatenate([log_lik, log_lik], axis=1)  # [T, 2O]
    start = jnp.concatenate([jnp.full((O,), -jnp.inf, dtype), log_act[0]])

    def fwd(prev, x):
        A, e, valid, first = x
        pred = jnp.where(first, start, logsumexp(prev[:, None] + A, axis=0))
        joint = pred + e
        c = logsumexp(joint)
        alpha = _safe_sub(joint, c)
        return jnp.where(valid, alpha, prev), (alpha, jnp.where(valid, c, 0.0))

    xs = (trans, emit, mask, jnp.arange(T) == 0)
    _, (log_alpha, c) = jax.lax.scan(fwd, start, xs)

    def bwd(beta_next, x):
        A, e, valid, ct = x  # step t's data: gives β̂_{t-1}
        beta = _safe_sub(logsumexp(A + (e + beta_next)[None, :], axis=1), ct)
        return jnp.where(valid, beta, jnp.zeros_like(beta)), beta_next

    _, log_beta = jax.lax.scan(bwd, jnp.zeros((2 * O,), dtype), (trans, emit, mask, c), reverse=True)
    log_gamma = (log_alpha + log_beta).reshape(T, 2, O).transpose(0, 2, 1)
    # ξ_t over (o_t, b_t) × (o_{t+1}, b_{t+1}), summed to p(o_t, b_{t+1} = 1 | τ)
    nxt = lambda x: jnp.concatenate([x[1:], x[-1:]], axis=0)  # noqa: E731
    xi = (
        log_alpha[:, :, None]
        + nxt(trans)
        + (nxt(emit) + nxt(log_beta))[:, None, :]
        - jnp.where(jnp.isfinite(nxt(c)), nxt(c), 0.0)[:, None, None]
    )
    xi = xi.reshape(T, 2, O, 2, O)
    log_tj = logsumexp(xi[:, :, :, 1, :], axis=(1, 3))
    gamma = jnp.exp(log_gamma)
    return _finish(gamma[..., 0], gamma[..., 1], jnp.exp(log_tj), jnp.sum(c), c, mask)
