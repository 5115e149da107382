"""State feature maps (§2.8.2).

Each feature map is a frozen dataclass with a static `size(input_dim)` and a
pure `__call__(s) -> phi(s)` on one state of shape (input_dim,). Maps compose
with `Concat`. All are jittable and vmappable; the output size is known before
tracing, so policies and duals can allocate fixed-shape parameters.

- `Constant`: [1].
- `Linear`: s.
- `Squared`: all linear and squared terms with cross terms, the gating features
  of §2.8.2, e.g. [s1, s2, s1², s2², s1 s2] (a constant is added with `Constant`).
- `Fourier`: the Fourier basis of Konidaris et al. (2011) of order n on states
  rescaled to [0, 1]: cos(π cᵀ s̄) for all integer c ∈ {0..n}^d, c ≠ 0.
- `RBF`: squared-exponential kernel features on a reference set s_i with
  diagonal bandwidth Λ: exp(-½ (s - s_i)ᵀ Λ⁻¹ (s - s_i)).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Sequence

import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Constant:
    def size(self, input_dim: int) -> int:
        del input_dim
        return 1

    def __call__(self, s):
        return jnp.ones((1,), dtype=jnp.result_type(s, jnp.float32))


@dataclasses.dataclass(frozen=True)
class Linear:
    def size(self, input_dim: int) -> int:
        return input_dim

    def __call__(self, s):
        return s


@dataclasses.dataclass(frozen=True)
class Squared:
    """Linear terms, squares and pairwise products (no constant)."""

    def size(self, input_dim: int) -> int:
        return input_dim + input_dim * (input_dim + 1) // 2

    def __call__(self, s):
        d = s.shape[-1]
        rows, cols = np.triu_indices(d)
        # order: squares first, then cross terms (s1², s2², s1 s2 for d=2)
        order = np.argsort(rows != cols, kind="stable")
        quad = (s[rows] * s[cols])[order]
        return jnp.concatenate([s, quad])


@dataclasses.dataclass(frozen=True)
class Fourier:
    """Konidaris et al. (2011) Fourier basis; `low`/`high` rescale s to [0, 1]."""

    order: int
    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self):
        if self.order < 1:
            raise ValueError(f"Fourier.order must be >= 1, got {self.order}")
        if len(self.low) != len(self.high):
            raise ValueError("Fourier.low and Fourier.high must have the same length")

    def coefficients(self) -> np.ndarray:
        d = len(self.low)
        c = np.array(list(itertools.product(range(self.order + 1), repeat=d)), dtype=np.float32)
        return c[1:]  # drop c = 0, the constant

    def size(self, input_dim: int) -> int:
        _check_dim(self, input_dim, len(self.low))
        return (self.order + 1) ** input_dim - 1

    def __call__(self, s):
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        unit = (s - low) / (high - low)
        return jnp.cos(jnp.pi * jnp.asarray(self.coefficients()) @ unit)


@dataclasses.dataclass(frozen=True)
class RBF:
    """Squared-exponential kernel features on `centers` (tuple of tuples)."""

    centers: tuple[tuple[float, ...], ...]
    bandwidth: tuple[float, ...]  # diagonal of Λ (squared length scales)

    def __post_init__(self):
        if any(len(c) != len(self.bandwidth) for c in self.centers):
            raise ValueError("RBF: every center must have len(bandwidth) entries")
        if any(b <= 0 for b in self.bandwidth):
            raise ValueError("RBF.bandwidth entries must be > 0")

    def size(self, input_dim: int) -> int:
        _check_dim(self, input_dim, len(self.bandwidth))
        return len(self.centers)

    def __call__(self, s):
        diff = s[None, :] - jnp.asarray(self.centers)
        return jnp.exp(-0.5 * jnp.sum(diff**2 / jnp.asarray(self.bandwidth), axis=-1))


@dataclasses.dataclass(frozen=True)
class Concat:
    """Concatenation of feature maps, e.g. Concat((Constant(), Squared()))."""

    parts: tuple

    def size(self, input_dim: int) -> int:
        return sum(p.size(input_dim) for p in self.parts)

    def __call__(self, s):
        if not self.parts:
            return jnp.zeros((0,), dtype=jnp.result_type(s, jnp.float32))
        return jnp.concatenate([p(s) for p in self.parts])


def _check_dim(feature, input_dim: int, expected: int) -> None:
    if input_dim != expected:
        raise ValueError(
            f"{type(feature).__name__} is defined for {expected}-D states, got {input_dim}-D"
        )


_KINDS = {"constant": Constant, "linear": Linear, "squared": Squared, "fourier": Fourier, "rbf": RBF}


def build(specs: Sequence[dict]) -> Concat:
    """Build a feature map from config entries like {"type": "fourier", "order": 5, ...}."""
    parts = []
    for spec in specs:
        spec = dict(spec)
        kind = spec.pop("type", None)
        if kind not in _KINDS:
            raise ValueError(f"unknown feature type {kind!r}; allowed: {sorted(_KINDS)}")
        for key in ("low", "high", "bandwidth"):
            if key in spec:
                spec[key] = tuple(float(x) for x in spec[key])
        if "centers" in spec:
            spec["centers"] = tuple(tuple(float(x) for x in c) for c in spec["centers"])
        parts.append(_KINDS[kind](**spec))
    return Concat(tuple(parts))
