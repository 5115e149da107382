"""A constant gating from K-means clusters of the state space (§2.9.4, Fig 2.17).

The thesis compares the learned gating with one fixed beforehand by K-means on
states drawn uniformly in a box. Nearest-centroid assignment is a soft-max
gating on the features [1, s]: with D = diag(1/scale),

    -‖D(s - c_o)‖² = -sᵀD²s + 2 c_oᵀD² s - c_oᵀD²c_o,

and the first term is common to all options, so the logits
β_o = [-c_oᵀD²c_o, 2 D² c_o] / τ give π(o|s) → 1 for the nearest centroid as
τ → 0. Clustering runs on box-normalised states (scale = the box width), so
angle and velocity count alike.
"""

from __future__ import annotations

import numpy as np


def kmeans(points: np.ndarray, k: int, iters: int = 100, seed: int = 0) -> np.ndarray:
    """Lloyd's algorithm with k-means++ seeding; returns (k, d) centroids."""
    rng = np.random.default_rng(seed)
    centres = [points[rng.integers(len(points))]]
    for _ in range(1, k):
        d2 = np.min(((points[:, None] - np.asarray(centres)[None]) ** 2).sum(-1), axis=1)
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())])
    centres = np.asarray(centres)
    for _ in range(iters):
        label = np.argmin(((points[:, None] - centres[None]) ** 2).sum(-1), axis=1)
        new = np.stack([points[label == j].mean(0) if np.any(label == j) else centres[j] for j in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    return centres


def box_gating(low, high, k: int, n_points: int = 1000, temperature: float = 1e-3, seed: int = 0):
    """Gating parameters (k, 1 + d) on features [1, s] from K-means of `n_points`
    states uniform in [low, high]; as nested tuples (static learner settings)."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    rng = np.random.default_rng(seed)
    unit = rng.uniform(size=(n_points, len(low)))
    centres = kmeans(unit, k, seed=seed)  # in box-normalised coordinates
    scale = high - low
    c = low + centres * scale  # back to state units
    d2 = 1.0 / scale**2
    beta = np.concatenate([-(c**2 * d2).sum(1, keepdims=True), 2 * c * d2], axis=1) / temperature
    return tuple(tuple(float(x) for x in row) for row in beta)
