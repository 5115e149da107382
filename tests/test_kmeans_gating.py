"""Constant K-means gating (Fig 2.17): the soft-max gating built from the
centroids assigns every state to its nearest centroid (box-normalised distance),
and K-means itself lowers its objective relative to its seeding."""

import jax
import jax.numpy as jnp
import numpy as np

from hireps_jax import features as F
from hireps_jax.policies import gating
from hireps_jax.policies.kmeans import box_gating, kmeans


def test_gating_picks_the_nearest_centroid():
    low, high = (-np.pi, -50.0), (np.pi, 50.0)
    beta = np.asarray(box_gating(low, high, k=7, n_points=500, seed=1))
    rng = np.random.default_rng(0)
    states = rng.uniform(low, high, size=(300, 2))
    phi = jax.vmap(F.Concat((F.Constant(), F.Linear())))(jnp.asarray(states, jnp.float32))
    log_p = jax.vmap(gating.log_probs, (None, 0, None))(jnp.asarray(beta, jnp.float32), phi,
                                                         jnp.ones(7, bool))
    # recover the centroids from β = [-cᵀD²c, 2 D² c] / τ and check the assignment
    scale = np.asarray(high) - np.asarray(low)
    d2 = 1.0 / scale**2
    tau = 1e-3
    centres = beta[:, 1:] * tau / (2 * d2)
    nearest = np.argmin((((states[:, None] - centres[None]) / scale) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(np.argmax(np.asarray(log_p), axis=1), nearest)
    assert np.mean(np.max(np.exp(np.asarray(log_p)), axis=1) > 0.99) > 0.9  # nearly hard


def test_kmeans_reduces_the_within_cluster_distance():
    rng = np.random.default_rng(2)
    blobs = np.concatenate([rng.normal(c, 0.05, size=(50, 2)) for c in ((0, 0), (1, 0), (0, 1))])
    centres = kmeans(blobs, 3, seed=0)
    found = sorted(map(tuple, np.round(centres, 1)))
    assert found == [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0)]
