"""CMA-ES and natural evolution strategies (xNES, SNES) as learners, via evosax.

These are black-box baselines of §2.9.2: CMA-ES (Hansen et al., 2003) and NES
(Wierstra et al., 2014). Each keeps one Gaussian search distribution over the
action vector and ignores the context. A single adapter, `EvosaxLearner`, wraps
evosax 0.3.2's distribution-based algorithms and relies on these facts about it:

* evosax minimises fitness, so `tell` passes `-rewards`.
* The initial mean is an argument of `es.init(key, mean, params)` (here the
  static `init_mean`); the initial step size is `params.std_init` (here the
  traced hyperparameter `init_std`). Params are a flax struct, so traced values
  go in with `params.replace(...)`.
* The population size is fixed when the algorithm is built and must equal the
  number N of samples per iteration; a mismatch raises `ValueError`.
* `es.ask` returns an updated state (CMA-ES refreshes the eigendecomposition of
  C, xNES stores the standard-normal draws z) that `es.tell` needs. The learner
  state is the evosax state, and the state returned by `es.ask` travels from
  `ask` to `tell` as `aux`.

evosax 0.3.2's xNES deviates from Wierstra et al. (2014, Alg. 5) in two ways:
it starts with sigma = std_init and B = std_init * I, so the first samples
have standard deviation std_init**2, and it updates B with an elementwise
`exp` rather than the matrix exponential, which keeps B diagonal (no
correlations are ever learned). `_XNES` restores the published algorithm:
B_0 = I and B <- B expm(eta_B / 2 * G_B).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
from evosax.algorithms import CMA_ES, SNES, xNES

DEFAULT_INIT_STD = 0.5


class _XNES(xNES):
    """xNES as in Wierstra et al. (2014), Alg. 5, in evosax's row convention.

    Samples are x = mean + sigma * z @ B, i.e. A = sigma * B.T in the paper's
    column notation, so its B <- B expm(.) becomes B <- expm(.) @ B here.
    """

    def _init(self, key, params):
        return super()._init(key, params).replace(B=jnp.eye(self.num_dims))

    def _tell(self, key, population, fitness, state, params):
        u, z, eye = fitness, state.z, jnp.eye(self.num_dims)  # u: shaped utilities
        grad_mean = -state.std * (u @ z) @ state.B  # optax minimises: minus the ascent step
        updates, opt_state = self.optimizer.update(grad_mean, state.opt_state, state.mean)
        grad_M = jnp.einsum("i,ij,ik->jk", u, z, z) - jnp.sum(u) * eye
        grad_std = jnp.trace(grad_M) / self.num_dims
        grad_B = grad_M - grad_std * eye
        return state.replace(
            mean=optax.apply_updates(state.mean, updates),
            std=state.std * jnp.exp(0.5 * state.lr_std * grad_std),
            B=_expm_symmetric(0.5 * params.lr_B * grad_B) @ state.B,
            opt_state=opt_state,
        )


def _expm_symmetric(m):
    """Matrix exponential of a symmetric matrix through its eigendecomposition."""
    eigval, eigvec = jnp.linalg.eigh(m)
    return (eigvec * jnp.exp(eigval)) @ eigvec.T


# algorithm name -> (evosax class, per-dimension std of the sampling distribution)
_ALGORITHMS = {
    "cma_es": (CMA_ES, lambda s: s.std * jnp.sqrt(jnp.diag(s.C))),
    "xnes": (_XNES, lambda s: s.std * jnp.linalg.norm(s.B, axis=0)),
    "snes": (SNES, lambda s: s.std),
}


@dataclasses.dataclass(frozen=True)
class EvosaxLearner:
    """A context-free evolution strategy from evosax as a `Learner`.

    Attributes:
      algorithm: "cma_es", "xnes" or "snes".
      action_dim: size of the action vector being optimised.
      population_size: samples per iteration; must equal the runner's N.
      init_mean: initial mean, a tuple of length action_dim (empty: zeros).

    Hyperparameters (`hp`): `init_std`, the initial step size sigma_0.

    `info` from `tell`: `std` (action_dim,), the marginal standard deviations
    of the search distribution after the update, and `step_size`, their root
    mean square.
    """

    algorithm: str
    action_dim: int
    population_size: int
    init_mean: tuple[float, ...] = ()

    def __post_init__(self):
        if self.algorithm not in _ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; choose from {sorted(_ALGORITHMS)}")
        if self.population_size < 2:
            raise ValueError(f"population_size must be >= 2, got {self.population_size}")
        if self.init_mean and len(self.init_mean) != self.action_dim:
            raise ValueError(f"init_mean has length {len(self.init_mean)}, action_dim is {self.action_dim}")

    @functools.cached_property
    def _es(self):
        # Built eagerly even when first touched inside a trace: evosax keeps arrays
        # computed in its constructor.
        with jax.ensure_compile_time_eval():
            cls = _ALGORITHMS[self.algorithm][0]
            return cls(self.population_size, np.zeros(self.action_dim, np.float32))

    def _params(self, hp):
        return self._es.default_params.replace(std_init=jnp.asarray(hp["init_std"], float))

    def _check_samples(self, n: int) -> None:
        if n != self.population_size:
            raise ValueError(
                f"{self.algorithm} was built with population_size={self.population_size} "
                f"but got {n} samples per iteration; build it with population_size={n}"
            )

    def hyperparameters(self) -> dict[str, float]:
        return {"init_std": DEFAULT_INIT_STD}

    def init(self, key, hp):
        mean = jnp.asarray(self.init_mean or (0.0,) * self.action_dim, float)
        return self._es.init(key, mean, self._params(hp))

    def ask(self, key, state, contexts, hp):
        self._check_samples(contexts.shape[0])
        actions, sampled_state = self._es.ask(key, state, self._params(hp))
        return actions, sampled_state

    def tell(self, state, contexts, actions, aux, rewards, hp):
        """Update from the sampling-time state `aux`, which supersedes `state`."""
        del state, contexts
        self._check_samples(rewards.shape[0])
        # The key is unused by these algorithms (only evosax metrics receive it).
        new_state, _ = self._es.tell(jax.random.key(0), actions, -rewards, aux, self._params(hp))
        std = _ALGORITHMS[self.algorithm][1](new_state)
        return new_state, {"step_size": jnp.sqrt(jnp.mean(std**2)), "std": std}

    def mean_action(self, state, contexts):
        return jnp.broadcast_to(state.mean, (contexts.shape[0], self.action_dim))
