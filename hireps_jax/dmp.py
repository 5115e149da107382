"""Dynamic movement primitives with goal velocity (§2.8.5).

The thesis uses the DMP extension of Kober et al. (2010), which parametrises a
trajectory by basis-function weights w, the end point g and the final velocity ġ.
Per degree of freedom the transformation system is

    τ² ẍ = α (β (g_m(t) - x) + τ (ġ - ẋ)) + f(z),     g_m(t) = g - ġ (T - t),

a critically damped spring-damper (β = α/4) pulled towards a moving goal g_m that
arrives at g with velocity ġ at t = T. The shape comes from the forcing term

    f(z) = Σ_i ψ_i(z) w_i z / Σ_i ψ_i(z),   ψ_i(z) = exp(-h_i (z - c_i)²),

driven by the canonical system τ ż = -α_z z, i.e. z(t) = exp(-α_z t / τ). The
forcing fades with z, so the spring-damper lands on (g, ġ) at T. Here τ = T, the
duration of the movement, and the basis centres are equally spaced in time.

Everything is a pure function of arrays; `DMP` holds only static settings.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class DMP:
    """Static DMP settings (§2.8.5).

    Attributes:
      n_basis: Gaussian basis functions per degree of freedom.
      n_steps: time steps of a rollout, including the start state at t = 0.
      dt: step length; the duration is T = τ = (n_steps - 1) dt.
      alpha, beta: spring-damper gains; β = α/4 is critically damped.
      alpha_z: phase decay; the default makes z(T) = 1e-3. The forcing left
        near T still offsets the end point by up to ~2e-5 max|w| (0.01 for
        weights of 3αβ, which bend the path by ~1; tests/test_dmp.py). A
        faster decay lands more precisely but weakens the late basis functions.
      width: basis width relative to the spacing of neighbouring centres.
    """

    n_basis: int = 5
    n_steps: int = 100
    dt: float = 0.01
    alpha: float = 25.0
    beta: float = 6.25
    alpha_z: float = math.log(1000.0)
    width: float = 0.5

    @property
    def duration(self) -> float:
        return (self.n_steps - 1) * self.dt

    def centres(self) -> tuple[jax.Array, jax.Array]:
        """Basis centres c_i (in phase, at times (i + 1/2) T / n) and widths h_i."""
        t_frac = (jnp.arange(self.n_basis) + 0.5) / self.n_basis
        c = jnp.exp(-self.alpha_z * t_frac)
        # Δz between neighbouring centres ≈ α_z c / n; σ = width · Δz.
        sigma = self.width * self.alpha_z * c / self.n_basis
        return c, 0.5 / sigma**2

    def features(self, z: jax.Array) -> jax.Array:
        """Normalised, phase-gated basis Φ(z) = ψ(z) z / Σψ(z); shape z.shape + (n_basis,)."""
        c, h = self.centres()
        z = jnp.asarray(z)[..., None]
        log_psi = -h * (z - c) ** 2
        # Normalise in log space: far from all centres ψ underflows otherwise.
        psi = jnp.exp(log_psi - jnp.max(log_psi, axis=-1, keepdims=True))
        return psi * z / jnp.sum(psi, axis=-1, keepdims=True)

    def offset_weights(self, shape: jax.Array) -> jax.Array:
        """Basis weights w_i = α β a_i / c_i of shape parameters a (..., n_basis): with
        them a_i is roughly the offset that basis i adds to the path near its centre."""
        c, _ = self.centres()
        return self.alpha * self.beta * shape / c

    def phase(self, t: jax.Array, tau: float | None = None) -> jax.Array:
        tau = self.duration if tau is None else tau
        return jnp.exp(-self.alpha_z * t / tau)

    def rollout(
        self,
        weights: jax.Array,
        x0: jax.Array,
        xd0: jax.Array,
        goal: jax.Array,
        goal_vel: jax.Array,
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Integrate the DMP (semi-implicit Euler, `lax.scan`).

        Args:
          weights: (n_dims, n_basis); x0, xd0, goal, goal_vel: (n_dims,).
        Returns:
          positions, velocities, accelerations, each (n_steps, n_dims); row k
          is time k·dt (row 0 is the start state, the last row t = T).
        """
        tau, dt = self.duration, self.dt
        times = jnp.arange(self.n_steps) * dt
        forcing = self.features(self.phase(times)) @ weights.T  # (n_steps, n_dims)

        def accel(t, x, xd, f):
            g_m = goal - goal_vel * (tau - t)
            return (self.alpha * (self.beta * (g_m - x) + tau * (goal_vel - xd)) + f) / tau**2

        def step(carry, inp):
            x, xd = carry
            t, f = inp
            xdd = accel(t, x, xd, f)
            xd_new = xd + dt * xdd
            x_new = x + dt * xd_new
            return (x_new, xd_new), (x, xd, xdd)

        x0 = jnp.asarray(x0, dtype=forcing.dtype)
        xd0 = jnp.asarray(xd0, dtype=forcing.dtype)
        _, (xs, xds, xdds) = jax.lax.scan(step, (x0, xd0), (times, forcing))
        return xs, xds, xdds

    def fit(
        self, demo_positions: jax.Array, dt: float | None = None, ridge: float = 1e-8
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Imitation: least-squares weights for a demonstration (§2.8.5).

        The target forcing f_k = τ² ẍ_k - α(β(g_m - x_k) + τ(ġ - ẋ_k)) is
        computed from the finite differences that the semi-implicit Euler
        integrator of `rollout` implies (ẋ_k = (x_k - x_{k-1})/dt, ẍ_k =
        (ẋ_{k+1} - ẋ_k)/dt) on the demonstration's own time grid, τ = (len - 1) dt,
        and regressed on the features Φ(z_k) with a tiny ridge. With exact
        forcing the rollout would replay the demonstration exactly.

        Args:
          demo_positions: (n, n_dims) positions sampled every dt (default self.dt).
        Returns:
          weights (n_dims, n_basis), goal (n_dims,), goal_vel (n_dims,); start
          the rollout from demo_positions[0] with velocity from the demonstration.
        """
        dt = self.dt if dt is None else dt
        x = jnp.asarray(demo_positions)
        tau = (x.shape[0] - 1) * dt
        xd = _backward_velocity(x, dt)
        xdd = jnp.concatenate([jnp.diff(xd, axis=0), jnp.zeros_like(xd[:1])]) / dt
        goal, goal_vel = x[-1], xd[-1]
        times = jnp.arange(x.shape[0]) * dt
        g_m = goal - goal_vel * (tau - times[:, None])
        target = tau**2 * xdd - self.alpha * (self.beta * (g_m - x) + tau * (goal_vel - xd))
        phi = self.features(self.phase(times, tau))  # (n, n_basis)
        gram = phi.T @ phi + ridge * jnp.eye(self.n_basis)
        weights = jnp.linalg.solve(gram, phi.T @ target).T
        return weights, goal, goal_vel


def _backward_velocity(x: jax.Array, dt: float) -> jax.Array:
    """ẋ_k = (x_k - x_{k-1}) / dt, with ẋ_0 = ẋ_1."""
    v = jnp.diff(x, axis=0) / dt
    return jnp.concatenate([v[:1], v])


def demo_velocity(demo_positions: jax.Array, dt: float) -> jax.Array:
    """Start velocity of a demonstration, consistent with `DMP.fit`."""
    return _backward_velocity(jnp.asarray(demo_positions), dt)[0]
