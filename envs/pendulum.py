"""Pendulum swing-up with PD-tracked desired angles (§2.9.4, Figs 2.16-2.18)."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from hireps_jax.physics import SimState, Simulator, load_model, resolve_backend
from hireps_jax.step_task import StepTask

from . import ASSETS

PHYSICS = ("analytic", "mjx", "mujoco", "auto")


def wrap_angle(theta: jax.Array) -> jax.Array:
    """Angle mapped to [-π, π)."""
    return jnp.mod(theta + jnp.pi, 2.0 * jnp.pi) - jnp.pi


@functools.cache
def _simulator(physics, mass, length, friction, max_torque, gravity, dt) -> Simulator:
    def edit(m):
        m.body_mass[1] = mass
        m.body_ipos[1] = (0.0, 0.0, length)
        m.dof_damping[0] = friction
        m.actuator_ctrlrange[0] = (-max_torque, max_torque)
        m.opt.timestep = dt
        m.opt.gravity = (0.0, 0.0, -gravity)

    model = load_model(ASSETS / "pendulum.xml", actuators=("torque",), edit=edit)
    return Simulator(model, physics, source=str(ASSETS / "pendulum.xml"))


@dataclasses.dataclass(frozen=True)
class Pendulum(StepTask):
    """Pendulum swing-up (§2.9.4): a desired angle, PD-tracked for d control steps.

    Physics (thesis values): a point mass m = 10 kg at l = 0.5 m (the thesis does
    not say how the mass is distributed; a point mass gives I = m l² = 2.5 kg m²),
    viscous joint friction b = 0.2 N m s/rad, torque |τ| <= 30 N m, g = 9.81.
    Since m g l = 49 N m > 30 N m the swing-up needs a pre-swing. Angle θ = 0 is
    upright, θ = ±π hanging down:  I θ̈ = m g l sin θ - b θ̇ + τ.

    Control: the internal controller runs at 100 Hz (control_dt = 0.01 s) and
    holds its torque (zero-order hold) over `substeps` physics steps of
    semi-implicit Euler with implicit damping (MuJoCo's Euler integrator), 1 ms by
    default. Each decision the action a is a desired angle; its target is the
    angle nearest to the current one with that direction,
    θ* = θ₀ + wrap(a - θ₀), tracked for d control steps (d = 5) by
    τ = clip(kp (θ* - θ) - kd θ̇, ±τ_max), kp = 100 N m/rad, kd = 10 N m s/rad
    (gains not given in the thesis; kp > m g l so a = 0 holds the pendulum up).

    State: (wrap(θ), θ̇). Start: θ = π + N(0, init_noise²), θ̇ = 0 (hanging down,
    small random rotation). Reward per control step:
    500 - 500 |wrap(θ)| - 10 |θ̇| (absolute values, the thesis' factors); a
    decision's reward is the mean over its d control steps, so rewards keep their
    scale for every d.

    physics: "analytic" (the JAX model above, default and fastest), or the MJCF
    envs/assets/pendulum.xml on "mjx", "mujoco" or "auto" (see hireps_jax.physics),
    which integrate the same equations.
    """

    mass: float = 10.0
    length: float = 0.5
    friction: float = 0.2
    max_torque: float = 30.0
    gravity: float = 9.81
    d: int = 5
    control_dt: float = 0.01
    substeps: int = 10
    kp: float = 100.0
    kd: float = 10.0
    init_noise: float = 0.1
    max_velocity: float = 12.0
    physics: str = "analytic"
    state_dim: int = dataclasses.field(default=2, init=False)
    action_dim: int = dataclasses.field(default=1, init=False)

    def __post_init__(self):
        if self.physics not in PHYSICS:
            raise ValueError(f"physics must be one of {', '.join(PHYSICS)}; got {self.physics!r}")
        if self.d < 1 or self.substeps < 1:
            raise ValueError(f"d and substeps must be >= 1; got d={self.d}, substeps={self.substeps}")
        if self.mass <= 0 or self.length <= 0 or self.control_dt <= 0:
            raise ValueError("mass, length and control_dt must be positive")
        if self.friction < 0 or self.max_torque < 0:
            raise ValueError("friction and max_torque must be >= 0")

    @property
    def action_low(self):
        return (-math.pi,)

    @property
    def action_high(self):
        return (math.pi,)

    @property
    def state_low(self):
        return (-math.pi, -self.max_velocity)

    @property
    def state_high(self):
        return (math.pi, self.max_velocity)

    @property
    def dt(self) -> float:
        return self.control_dt / self.substeps

    @property
    def inertia(self) -> float:
        return self.mass * self.length**2

    @property
    def simulator(self) -> Simulator | None:
        if self.physics == "analytic":
            return None
        return _simulator(
            resolve_backend(self.physics), self.mass, self.length, self.friction,
            self.max_torque, self.gravity, self.dt,
        )

    def energy(self, env: SimState) -> jax.Array:
        """½ I θ̇² + m g l cos θ (zero at the horizontal)."""
        theta, omega = env.qpos[..., 0], env.qvel[..., 0]
        return 0.5 * self.inertia * omega**2 + self.mass * self.gravity * self.length * jnp.cos(theta)

    def reset(self, key, task_state):
        del task_state
        theta = jnp.pi + self.init_noise * jax.random.normal(key)
        return SimState(jnp.array([theta]), jnp.zeros(1), jnp.zeros(()))

    def observe(self, task_state, env):
        del task_state
        return jnp.stack([wrap_angle(env.qpos[0]), env.qvel[0]])

    def control_reward(self, env: SimState) -> jax.Array:
        return 500.0 - 500.0 * jnp.abs(wrap_angle(env.qpos[0])) - 10.0 * jnp.abs(env.qvel[0])

    def advance(self, env: SimState, torque: jax.Array) -> SimState:
        """One control step with the torque held."""
        sim = self.simulator
        if sim is not None:
            final, _ = sim.run(env, torque[None], self.substeps)
            return final
        h, inertia = self.dt, self.inertia
        mgl = self.mass * self.gravity * self.length

        def sub(_, qv):
            theta, omega = qv
            omega = (omega + h * (torque + mgl * jnp.sin(theta)) / inertia) / (
                1.0 + h * self.friction / inertia
            )
            return theta + h * omega, omega

        theta, omega = jax.lax.fori_loop(0, self.substeps, sub, (env.qpos[0], env.qvel[0]))
        return SimState(theta[None], omega[None], env.time + self.control_dt)

    def step(self, key, task_state, env, action):
        del key, task_state
        theta0 = env.qpos[0]
        target = theta0 + wrap_angle(action[0] - theta0)

        def control(env, _):
            torque = jnp.clip(
                self.kp * (target - env.qpos[0]) - self.kd * env.qvel[0],
                -self.max_torque, self.max_torque,
            )
            env = self.advance(env, torque)
            return env, self.control_reward(env)

        env, rewards = jax.lax.scan(control, env, None, length=self.d)
        return env, jnp.mean(rewards)


@dataclasses.dataclass(frozen=True)
class TorquePendulum(Pendulum):
    """The underpowered pendulum of chapter 3 (§3.5.1, §3.5.2): the action is the
    motor torque itself.

    Same physics as `Pendulum` (m = 10 kg, l = 0.5 m, friction 0.2, |τ| <= 30 N m),
    simulated at 10 kHz (`substeps` = 303 steps of semi-implicit Euler per 1/33 s
    control step: 33 Hz control) for `horizon` = 100 control steps. The commanded
    torque is clipped to ±`max_torque` by the motor, so a demonstrator may command
    far larger torques (the thesis' hand-coded policy commands up to ±300 N m).
    Starts hanging down at rest (θ = π, θ̇ = 0) unless `init_noise` > 0. State
    (wrap(θ), θ̇); reward per control step as `Pendulum.control_reward`.
    """

    control_dt: float = 1.0 / 33.0
    substeps: int = 303
    horizon: int = 100
    init_noise: float = 0.0

    @property
    def action_low(self):
        return (-self.max_torque,)

    @property
    def action_high(self):
        return (self.max_torque,)

    def step(self, key, task_state, env, action):
        del key, task_state
        env = self.advance(env, jnp.clip(action[0], -self.max_torque, self.max_torque))
        return env, self.control_reward(env)


def three_band_torque(task: TorquePendulum, state: jax.Array, key: jax.Array, *,
                      noise: float = 30.0, band: float = 0.6, kp: float = 200.0,
                      kd: float = 40.0, ke: float = 20.0, limit: float = 300.0) -> jax.Array:
    """The hand-coded demonstration policy of Fig 3.2a: three bands in the angle.

    The centre band |θ| < `band` (around upright) holds a stabilising PD law
    τ = -kp θ - kd θ̇; the two outer bands (θ > band, θ < -band) accelerate the
    pendulum in the direction of its velocity, τ = ke (m g l - E) sign(θ̇) with E
    `task.energy`, which pumps energy until the upright energy m g l is reached.
    Gaussian noise of sd `noise` is added and the command clipped to ±`limit`
    (±300 N m in the thesis); the motor then clips it to its own ±30 N m. The
    thesis gives neither the band edges nor the gains; these swing the pendulum
    up from rest at the bottom within 100 steps and hold it (tested).
    """
    theta, omega = state[0], state[1]
    energy = 0.5 * task.inertia * omega**2 + task.mass * task.gravity * task.length * jnp.cos(theta)
    stabilise = -kp * theta - kd * omega
    pump = ke * (task.mass * task.gravity * task.length - energy) * jnp.where(omega >= 0.0, 1.0, -1.0)
    torque = jnp.where(jnp.abs(theta) < band, stabilise, pump)
    return jnp.clip(torque + noise * jax.random.normal(key), -limit, limit)[None]


def demonstrations(task: TorquePendulum, key: jax.Array, n: int = 5) -> tuple[jax.Array, jax.Array]:
    """`n` trajectories of `three_band_torque` from the start state (§3.5.1):
    states [n, horizon, 2] and the commanded (unclipped-by-the-motor) torques
    [n, horizon, 1]."""

    def episode(key):
        def control(env, k):
            s = task.observe(None, env)
            a = three_band_torque(task, s, k)
            return task.step(k, None, env, a)[0], (s, a)

        k0, k1 = jax.random.split(key)
        return jax.lax.scan(control, task.reset(k0, None), jax.random.split(k1, task.horizon))[1]

    return jax.vmap(episode)(jax.random.split(key, n))
