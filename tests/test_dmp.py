"""DMPs with goal velocity (§2.8.5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax.dmp import DMP, demo_velocity


def _random_problem(key, n, n_dims, n_basis, weight_scale):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    weights = weight_scale * jax.random.normal(k1, (n, n_dims, n_basis))
    x0 = jax.random.normal(k2, (n, n_dims))
    goal = jax.random.normal(k3, (n, n_dims))
    goal_vel = jax.random.normal(k4, (n, n_dims))
    return weights, x0, goal, goal_vel


@pytest.mark.parametrize("n_basis", [2, 5])
def test_reaches_goal_and_goal_velocity(n_basis):
    """Weights ~ N(0, (αβ)²) bend the path by ~0.3 (up to ~1); at T the DMP is
    within 0.02 of g and 0.15 of ġ (|x0 - g| and |ġ| ~ 1, T ≈ 1 s)."""
    dmp = DMP(n_basis=n_basis)
    ab = dmp.alpha * dmp.beta
    w, x0, g, gd = _random_problem(jax.random.PRNGKey(0), 64, 3, n_basis, ab)
    xs, xds, _ = jax.vmap(dmp.rollout)(w, x0, jnp.zeros_like(x0), g, gd)
    bent = jnp.abs(xs - jax.vmap(dmp.rollout)(0 * w, x0, 0 * x0, g, gd)[0]).max()
    assert bent > 0.5  # the weights do shape the path
    assert jnp.abs(xs[:, -1] - g).max() < 0.02
    assert jnp.abs(xds[:, -1] - gd).max() < 0.15


def test_without_forcing_lands_exactly_and_tracks_moving_goal():
    dmp = DMP()
    _, x0, g, gd = _random_problem(jax.random.PRNGKey(1), 16, 2, dmp.n_basis, 0.0)
    zeros = jnp.zeros((16, 2, dmp.n_basis))
    xs, xds, _ = jax.vmap(dmp.rollout)(zeros, x0, jnp.zeros_like(x0), g, gd)
    assert jnp.abs(xs[:, -1] - g).max() < 2e-3
    assert jnp.abs(xds[:, -1] - gd).max() < 2e-2
    # Started on the moving goal with its velocity, the DMP rides it exactly.
    x_start = g - gd * dmp.duration
    xs, _, _ = jax.vmap(dmp.rollout)(zeros, x_start, gd, g, gd)
    times = jnp.arange(dmp.n_steps) * dmp.dt
    expected = g[:, None, :] - gd[:, None, :] * (dmp.duration - times[None, :, None])
    np.testing.assert_allclose(xs, expected, atol=1e-4)


def test_fit_reproduces_minimum_jerk_with_bump():
    dmp = DMP(n_basis=15)
    t = np.linspace(0.0, 1.0, dmp.n_steps)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    demo = np.stack([2.0 * s, -s + 0.5 * np.exp(-(((t - 0.4) / 0.15) ** 2))], axis=1)
    weights, goal, goal_vel = dmp.fit(demo)
    assert weights.shape == (2, 15)
    np.testing.assert_allclose(goal, demo[-1], atol=1e-6)
    xs, _, _ = dmp.rollout(weights, demo[0], demo_velocity(demo, dmp.dt), goal, goal_vel)
    assert np.abs(xs - demo).max() < 0.02  # amplitude 2
    # The spring-damper alone (no forcing) misses the bump.
    plain, _, _ = dmp.rollout(0 * weights, demo[0], demo_velocity(demo, dmp.dt), goal, goal_vel)
    assert np.abs(plain - demo).max() > 0.3


def test_rollout_jit_vmap_matches_loop():
    dmp = DMP(n_basis=4, n_steps=50, dt=0.02)
    w, x0, g, gd = _random_problem(jax.random.PRNGKey(2), 5, 2, 4, 100.0)
    xd0 = jnp.ones_like(x0)
    batched = jax.jit(jax.vmap(dmp.rollout))(w, x0, xd0, g, gd)
    for out in batched:
        assert out.shape == (5, 50, 2)
    for i in range(5):
        single = dmp.rollout(w[i], x0[i], xd0[i], g[i], gd[i])
        for a, b in zip(batched, single):
            np.testing.assert_allclose(a[i], b, rtol=1e-4, atol=1e-4)
    assert jnp.all(jnp.isfinite(batched[0]))
