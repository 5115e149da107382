"""NumPy/SciPy episodic HiREPS (Table 2.1), one seed and one iteration at a time.

The reference `scripts/bench_episodic.py` times against `hireps_jax.hireps.HiREPS`:
the same algorithm, in float64, for the settings the benchmark uses (no context,
constant gating, no value features, reuse = 1, soft responsibilities; REPS is
O = 1 with the entropy bound off). One update (`Reference.update`):

  E-step   log p̃(o|a_i) = log π(o) + log N(a_i | μ_o, Σ_o) - log Σ_o' (…), over the
           active options (Table 2.1); κ̃ = κ E_q[H(p̃)] (eq. 2.10, entropy
           "relative") or κ̃ = κ ("absolute", eq. 2.11);
  dual     on standardised returns R̃ (as `hireps_jax.dual.solve`), A.15 without θ:
             g(η, ξ) = η log 1/N Σ_{i,o} p̃_{io}^{1+ξ/η} exp(R̃_i/η) + ηε + ξκ̃,
           κ̃ first raised to what the KL bound allows (H_min by bisection on η,
           `min_entropy`), minimised by scipy L-BFGS-B over (log η, ξ) with the
           analytic gradient
             ∂g/∂η = log 1/N Σ exp(z) + ε - Σ w (ξ log p̃ + R̃)/η,   ∂g/∂ξ = κ̃ + Σ w log p̃,
           |log η| ≤ 30, ξ ∈ [0, ξ_max]; an unconverged solve or ξ at ξ_max
           falls back to KL-bounded weights without the entropy bound (bisection);
  weights  w_{io} ∝ p̃_{io}^{1+ξ/η} exp(R̃_i/η) (eq. 2.16);
  M-step   π(o) ∝ Σ_i w_{io} (closed-form ML of a constant gating); μ_o, Σ_o the
           weighted ML fit of eq. 2.7 with column o of w, Σ blended with the old one
           by the Kish sample size and floored (`hireps_jax.policies.gaussian`);
  pruning  options with π(o) < prune_threshold are deactivated (§2.8.1).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import minimize

from hireps_jax import dual as jdual
from hireps_jax.hireps import HiREPS
from hireps_jax.policies.gaussian import REL_FLOOR


@dataclasses.dataclass
class Policy:
    log_gate: np.ndarray  # (O,) log π(o), -inf where inactive
    mean: np.ndarray  # (O, D)
    cov: np.ndarray  # (O, D, D)
    active: np.ndarray  # (O,) bool


@dataclasses.dataclass
class Solution:
    eta: float  # in reward units
    xi: float
    kappa: float  # the bound used (inf: off or dropped)
    log_weights: np.ndarray  # (N, O), normalised over all pairs; -inf where not valid
    fallback: bool


def _lse(z):
    m = z.max()
    return m + np.log(np.exp(z - m).sum())


@dataclasses.dataclass(frozen=True)
class Reference:
    """HiREPS hyperparameters and static settings, read from a `HiREPS` learner."""

    n_options: int
    entropy: str
    epsilon: float
    kappa: float
    cov_prior: float
    cov_floor: float
    prune_threshold: float
    min_options: int
    tol: float
    maxiter: int

    @classmethod
    def from_learner(cls, learner: HiREPS, hp: dict) -> "Reference":
        unsupported = {
            "context_dim": learner.context_dim != 0,
            "reuse": learner.reuse != 1,
            "assignment": learner.assignment != "soft",
            "value_features": bool(learner.value_features.parts),
            "gating_features": not learner.policy.constant_gating,
            "fixed_gating": learner.fixed_gating,
            "min_samples_per_option": learner.min_samples_per_option != 0,
            "value_l2": learner.value_l2 != 0.0,
        }
        bad = [k for k, v in unsupported.items() if v]
        if bad:
            raise ValueError(f"the NumPy reference does not cover these settings: {bad}")
        return cls(learner.n_options, learner.entropy, float(hp["epsilon"]), float(hp["kappa"]),
                   learner.cov_prior, learner.cov_floor, learner.prune_threshold,
                   learner.min_options, learner.solver_tol, learner.solver_maxiter)

    # --- E-step --------------------------------------------------------------------

    def responsibilities(self, policy: Policy, chol, actions):
        """log p̃(o|a_i) (N, O), 0 where not valid, and valid (N, O)."""
        n = actions.shape[0]
        if self.n_options == 1:
            return np.zeros((n, 1)), np.ones((n, 1), bool)
        diff = (actions[None, :, :] - policy.mean[:, None, :]).transpose(0, 2, 1)
        z = np.linalg.solve(chol, diff)  # (O, D, N)
        d = actions.shape[1]
        half_logdet = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        lpa = -0.5 * (z**2).sum(axis=1) - half_logdet[:, None] - 0.5 * d * np.log(2 * np.pi)
        lj = np.where(policy.active[None, :], policy.log_gate[None, :] + lpa.T, -np.inf)
        m = lj.max(axis=1, keepdims=True)
        log_resp = lj - (m + np.log(np.exp(lj - m).sum(axis=1, keepdims=True)))
        valid = policy.active[None, :] & np.isfinite(log_resp)
        return np.where(valid, log_resp, 0.0), valid

    def absolute_kappa(self, log_resp, valid):
        if self.entropy == "off":
            return np.inf
        if self.entropy == "absolute":
            return self.kappa
        ent = -np.where(valid, np.exp(log_resp) * log_resp, 0.0).sum(axis=1)
        return self.kappa * ent.mean()

    # --- dual ----------------------------------------------------------------------

    def _bisect(self, lp, gain, log_n):
        """w ∝ p̃ exp(gain/η) with KL(w || q p̃) = ε by bisection on log η ∈ [-12, 12]
        (`hireps_jax.dual._bisect_eta`); lp, gain over the valid pairs.
        Returns (log η, log w)."""
        gain = gain - gain.max()

        def weights(log_eta):
            z = lp + gain * np.exp(-log_eta)
            log_w = z - _lse(z)
            return log_w, np.dot(np.exp(log_w), log_w + log_n - lp)

        lo, hi = -12.0, 12.0
        for _ in range(jdual.BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            if weights(mid)[1] > self.epsilon:
                lo = mid
            else:
                hi = mid
        return hi, weights(hi)[0]

    def _feasible_kappa(self, lp, kappa, log_n):
        """κ̃ raised to H_min + 0.1 (H_q - H_min) if below it; inf where void."""
        if not np.isfinite(kappa):
            return np.inf
        h_q = -np.dot(np.exp(lp), lp) / np.exp(log_n)
        _, log_w = self._bisect(lp, lp, log_n)
        h_min = -np.dot(np.exp(log_w), lp)
        room = h_q - h_min
        if room <= 1e-4 * (1.0 + h_q):
            return np.inf
        return max(kappa, h_min + 0.1 * max(room, 0.0))

    def solve(self, rewards, log_resp, valid, kappa) -> Solution:
        """Minimise the dual A.15 (θ absent) by L-BFGS-B; the weights of eq. 2.16."""
        n = rewards.shape[0]
        log_n = np.log(n)
        mean, std = rewards.mean(), rewards.std()
        scale = std if std > 1e-12 * (1.0 + abs(mean)) else 1.0
        r = np.broadcast_to(((rewards - mean) / scale)[:, None], valid.shape)[valid]
        lp = log_resp[valid]
        eps = self.epsilon
        kappa = self._feasible_kappa(lp, kappa, log_n)
        on = np.isfinite(kappa)

        def g(x):
            """g and its gradient in (η, ξ) at x = (log η, ξ)."""
            eta, xi = np.exp(x[0]), (x[1] if on else 0.0)
            z = (1.0 + xi / eta) * lp + r / eta
            lse = _lse(z)
            w = np.exp(z - lse)
            value = eta * (lse - log_n + eps) + (xi * kappa if on else 0.0)
            d_eta = lse - log_n + eps - np.dot(w, xi * lp + r) / eta
            grad = [d_eta, kappa + np.dot(w, lp)] if on else [d_eta]
            return value, np.array(grad)

        def g_log(x):  # the minimiser works on log η, as the JAX solvers do
            value, grad = g(x)
            return value, grad * np.array([np.exp(x[0]), 1.0][: len(x)])

        bounds = [(-jdual.LOG_BOUND, jdual.LOG_BOUND)] + ([(0.0, jdual.XI_MAX)] if on else [])
        x0 = np.array([0.0, 1.0][: len(bounds)])  # η = 1, ξ = 1
        res = minimize(g_log, x0=x0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options=dict(maxiter=self.maxiter, gtol=self.tol, ftol=1e-12))
        eta, xi = np.exp(res.x[0]), (res.x[1] if on else 0.0)
        grad = g(res.x)[1]
        if on and ((xi < 1e-6 and grad[1] > 0) or (xi > 0.999 * jdual.XI_MAX and grad[1] < 0)):
            grad = grad[:1]  # ξ held at its bound: projected gradient
        # converged: the projected gradient in (η, ξ) below ACCEPT·tol (as `hireps_jax.dual`)
        converged = np.sqrt(np.sum(grad**2)) < jdual.ACCEPT * self.tol
        fallback = self.entropy != "off" and (not converged or (on and xi > 0.99 * jdual.XI_MAX))
        if fallback:
            log_eta, _ = self._bisect(lp, r, log_n)
            eta, xi, kappa = np.exp(log_eta), 0.0, np.inf
        z = (1.0 + xi / eta) * lp + r / eta
        log_w = np.full(valid.shape, -np.inf)
        log_w[valid] = z - _lse(z)
        return Solution(eta * scale, xi * scale, kappa, log_w, fallback)

    # --- M-step --------------------------------------------------------------------

    def fit(self, policy: Policy, actions, weights) -> Policy:
        """Constant gating π(o) ∝ Σ_i w_io, sub-policies by weighted ML (eq. 2.7)."""
        weights = np.where(policy.active[None, :], weights, 0.0)
        mass = weights.sum(axis=0)
        gate = np.log(np.maximum(mass / max(mass.sum(), 1e-30), 1e-30))
        log_gate = np.where(policy.active, gate, 0.0)
        log_gate = np.where(policy.active, log_gate - _lse(log_gate[policy.active]), -np.inf)
        usable = mass > 1e-30
        w = (weights / np.where(usable, mass, 1.0)).T  # (O, N), columns normalised
        mean = w @ actions
        resid = actions[None, :, :] - mean[:, None, :]  # (O, N, D)
        cov_ml = (resid * w[:, :, None]).transpose(0, 2, 1) @ resid
        n_eff = 1.0 / np.maximum((w**2).sum(axis=1), 1e-30)[:, None, None]
        cov = (n_eff * cov_ml + self.cov_prior * policy.cov) / (n_eff + self.cov_prior)
        d = actions.shape[1]
        floor = self.cov_floor + REL_FLOOR * np.trace(cov, axis1=1, axis2=2) / d
        cov = 0.5 * (cov + cov.transpose(0, 2, 1)) + floor[:, None, None] * np.eye(d)
        mean = np.where(usable[:, None], mean, policy.mean)
        cov = np.where(usable[:, None, None], cov, policy.cov)
        return Policy(log_gate, mean, cov, policy.active)

    def prune(self, policy: Policy) -> Policy:
        if self.n_options == 1:
            return policy
        prior = np.where(policy.active, np.exp(policy.log_gate), -1.0)
        rank = np.argsort(np.argsort(-prior, kind="stable"), kind="stable")
        active = policy.active & ((prior >= self.prune_threshold) | (rank < self.min_options))
        log_gate = policy.log_gate
        if not np.array_equal(active, policy.active):
            log_gate = np.where(active, log_gate - _lse(log_gate[active]), -np.inf)
        return Policy(log_gate, policy.mean, policy.cov, active)

    def update(self, policy: Policy, actions, rewards, chol=None):
        """E-step, dual, M-step and pruning on one iteration's samples:
        (new policy, dual solution). `chol`: Cholesky factors of policy.cov."""
        chol = np.linalg.cholesky(policy.cov) if chol is None else chol
        log_resp, valid = self.responsibilities(policy, chol, actions)
        sol = self.solve(rewards, log_resp, valid, self.absolute_kappa(log_resp, valid))
        weights = np.where(valid, np.exp(sol.log_weights), 0.0)
        return self.prune(self.fit(policy, actions, weights)), sol

    # --- learning on the quadratic bandit -----------------------------------------

    def learn(self, target, low, high, samples, iterations, rng, init_std, init_mean_std):
        """`iterations` updates on r(a) = -|clip(a) - a*|², actions sampled o ~ π(o),
        a ~ N(μ_o, Σ_o); returns the last iteration's return of the mean action of the
        most probable option."""
        o, d = self.n_options, target.shape[0]
        policy = Policy(np.full(o, -np.log(o)), init_mean_std * rng.standard_normal((o, d)),
                        np.broadcast_to(init_std**2 * np.eye(d), (o, d, d)).copy(),
                        np.ones(o, bool))
        reward_eval = None
        for _ in range(iterations):
            chol = np.linalg.cholesky(policy.cov)
            opts = (rng.choice(o, size=samples, p=np.exp(policy.log_gate)) if o > 1
                    else np.zeros(samples, int))
            noise = rng.standard_normal((samples, d))
            actions = policy.mean[opts] + np.einsum("nij,nj->ni", chol[opts], noise)
            rewards = -np.sum((np.clip(actions, low, high) - target) ** 2, axis=1)
            policy, _ = self.update(policy, actions, rewards, chol)
            best = np.argmax(policy.log_gate)
            reward_eval = -np.sum((np.clip(policy.mean[best], low, high) - target) ** 2)
        return reward_eval
