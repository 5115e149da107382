"""The learner protocol every policy-search algorithm here implements.

A learner is a frozen dataclass holding only static structure (dimensions,
number of options, solver settings). Numeric hyperparameters that sweeps batch
over (epsilon, kappa, initial variances, ...) arrive as a flat dict of scalars,
`hp`, so the runner can `vmap` over them. The evolving search distribution is an
explicit state pytree:

    state          = learner.init(key, hp)
    actions, aux   = learner.ask(key, state, contexts, hp)        # (N, da), pytree
    state, info    = learner.tell(state, contexts, actions, aux, rewards, hp)
    mean_actions   = learner.mean_action(state, contexts)          # exploration-free

`info` is a dict of scalars/arrays (diagnostics) returned every update; the
runner stacks it over iterations. `hyperparameters()` lists the names and
default values of the traced hyperparameters the learner reads from `hp`.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax

State = Any
Info = dict[str, jax.Array]


class Learner(Protocol):
    def hyperparameters(self) -> dict[str, float]: ...

    def init(self, key: jax.Array, hp: dict[str, jax.Array]) -> State: ...

    def ask(
        self, key: jax.Array, state: State, contexts: jax.Array, hp: dict[str, jax.Array]
    ) -> tuple[jax.Array, Any]: ...

    def tell(
        self,
        state: State,
        contexts: jax.Array,
        actions: jax.Array,
        aux: Any,
        rewards: jax.Array,
        hp: dict[str, jax.Array],
    ) -> tuple[State, Info]: ...

    def mean_action(self, state: State, contexts: jax.Array) -> jax.Array: ...
