"""The hierarchical policy π(a|s) = Σ_o π(o|s) π(a|s,o) (eq. 2.9, §2.8.1).

Soft-max gating on gating features φ_G(s), linear-Gaussian sub-policies on the
raw context s, or on policy features φ_P(s) (`policy_features`; the flat
non-linear policy of Fig 2.18 is one option on φ_P = φ_G). Pruned options stay
in the arrays under the `active` mask.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax import features as F
from hireps_jax.policies import gating, gaussian


class PolicyParams(NamedTuple):
    gating: jax.Array  # (O, dg) β_G
    mean: jax.Array  # (O, da) μ_o
    gain: jax.Array  # (O, da, ds) F_o
    cov: jax.Array  # (O, da, da) Σ_o
    active: jax.Array  # (O,) bool


@dataclasses.dataclass(frozen=True)
class HierarchicalPolicy:
    n_options: int
    action_dim: int
    context_dim: int
    gating_features: F.Concat = F.Concat((F.Constant(),))
    policy_features: F.Concat | None = None  # None: the raw context s

    @property
    def input_dim(self) -> int:
        """Size of the sub-policies' input, s or φ_P(s)."""
        if self.policy_features is None:
            return self.context_dim
        return self.policy_features.size(self.context_dim)

    def policy_inputs(self, contexts):
        """(N, ds) contexts -> (N, input_dim) sub-policy inputs."""
        if self.policy_features is None:
            return contexts
        return jax.vmap(self.policy_features)(contexts)

    @property
    def gating_dim(self) -> int:
        return self.gating_features.size(self.context_dim)

    @property
    def constant_gating(self) -> bool:
        return self.gating_features == F.Concat((F.Constant(),))

    def init(self, key, init_mean, init_mean_std, init_std) -> PolicyParams:
        """Options N(μ_o, init_std² I) with μ_o ~ N(init_mean, init_mean_std² I) (§2.9.2)."""
        o, da, ds = self.n_options, self.action_dim, self.input_dim
        init_mean = jnp.broadcast_to(jnp.asarray(init_mean, jnp.float32), (da,))
        means = init_mean + init_mean_std * jax.random.normal(key, (o, da))
        cov = jnp.broadcast_to(jnp.asarray(init_std, jnp.float32) ** 2 * jnp.eye(da), (o, da, da))
        return PolicyParams(
            gating=jnp.zeros((o, self.gating_dim)),
            mean=means,
            gain=jnp.zeros((o, da, ds)),
            cov=cov,
            active=jnp.ones((o,), bool),
        )

    def gating_phi(self, contexts):
        return jax.vmap(self.gating_features)(contexts)

    def log_gating(self, params: PolicyParams, contexts):
        """log π(o|s_i) -> (N, O)."""
        phi = self.gating_phi(contexts)
        return jax.vmap(gating.log_probs, in_axes=(None, 0, None))(params.gating, phi, params.active)

    def log_joint(self, params: PolicyParams, contexts, actions):
        """log π(o|s_i) + log π(a_i|s_i,o) -> (N, O); -inf for inactive options."""
        lpa = jax.vmap(gaussian.logpdf_batch, in_axes=(0, 0, 0, None, None), out_axes=1)(
            params.mean, params.gain, params.cov, self.policy_inputs(contexts), actions
        )
        return self.log_gating(params, contexts) + lpa

    def log_responsibilities(self, params: PolicyParams, contexts, actions):
        """log p(o|s_i,a_i) (Table 2.1, E-step) -> (N, O), rows normalised over active options."""
        lj = self.log_joint(params, contexts, actions)
        return lj - jax.scipy.special.logsumexp(lj, axis=1, keepdims=True)

    def sample(self, key, params: PolicyParams, contexts, forced=None):
        """Sample o ~ π(o|s) then a ~ π(a|s,o) for each context.

        `forced` (N,) int: where >= 0 and that option is active, use it instead of
        the gating draw (the minimum number of samples per option of §2.8.1).
        Returns (actions (N, da), options (N,)).
        """
        k_o, k_a = jax.random.split(key)
        n = contexts.shape[0]
        options = jax.random.categorical(k_o, self.log_gating(params, contexts), axis=-1)
        if forced is not None:
            use = (forced >= 0) & params.active[jnp.clip(forced, 0)]
            options = jnp.where(use, forced, options)
        chol = jnp.linalg.cholesky(params.cov)  # once per option, not per sample
        noise = jax.random.normal(k_a, (n, self.action_dim))
        inputs = self.policy_inputs(contexts)
        if self.n_options == 1:  # one option: plain matrix products, no per-sample gathers
            means = params.mean[0] + inputs @ params.gain[0].T
            return means + noise @ chol[0].T, options
        means = params.mean[options] + jnp.einsum("nij,nj->ni", params.gain[options], inputs)
        actions = means + jnp.einsum("nij,nj->ni", chol[options], noise)
        return actions, options

    def mean_action(self, params: PolicyParams, contexts):
        """Exploration-free action: the mean of the most probable option per context."""
        best = jnp.argmax(self.log_gating(params, contexts), axis=-1)
        inputs = self.policy_inputs(contexts)
        return jax.vmap(lambda o, s: gaussian.mean(params.mean[o], params.gain[o], s))(best, inputs)
