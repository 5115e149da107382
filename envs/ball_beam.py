"""Ball on a beam (§2.9.5, Fig 2.19), balanced at one of two goals."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from hireps_jax.physics import SimState, Simulator, load_model, resolve_backend
from hireps_jax.step_task import StepTask

from . import ASSETS

PHYSICS = ("analytic", "mjx", "mujoco", "auto")


@functools.cache
def _simulator(physics, beam_mass, beam_length, ball_mass, ball_radius, gravity, kp, kd,
               max_torque, x_max, dt) -> Simulator:
    def edit(m):
        m.body_mass[1] = beam_mass
        m.body_inertia[1] = (1e-4, beam_mass * beam_length**2 / 12.0, beam_mass * beam_length**2 / 12.0)
        m.body_mass[2] = ball_mass
        m.body_inertia[2] = (0.4 * ball_mass * ball_radius**2,) * 3
        m.dof_armature[1] = 0.4 * ball_mass
        m.jnt_range[1] = (-x_max, x_max)
        m.actuator_gainprm[0, 0] = kp
        m.actuator_biasprm[0, 1:3] = (-kp, -kd)
        m.actuator_forcerange[0] = (-max_torque, max_torque)
        m.opt.timestep = dt
        m.opt.gravity = (0.0, 0.0, -gravity)

    model = load_model(ASSETS / "ball_beam.xml", actuators=("beam",), edit=edit)
    return Simulator(model, physics, source=str(ASSETS / "ball_beam.xml"))


@dataclasses.dataclass(frozen=True)
class BallBeam(StepTask):
    """Ball on a beam (§2.9.5): a desired beam angle every 0.5 s, goals at ±10 cm.

    Physics: a 1 m beam (1 kg, J_b = m L²/12) on a hinge at its centre, angle α
    (positive raises the +x end), driven by a PD servo
    τ = clip(kp (α* - α) - kd α̇, ±max_torque), kp = 20 N m/rad, kd = 2 N m s/rad,
    10 N m (the robot's end-effector servo; gains not given in the thesis). The
    ball, a solid sphere (0.1 kg, r = 2 cm), rolls without slipping along the
    line through the pivot at distance x:

        (7/5) m ẍ = m x α̇² - m g sin α          (so ẍ = (5/7) g sin α at rest)
        (J_b + I_ball + m x²) α̈ + 2 m x ẋ α̇ + m g x cos α = τ

    with end stops at |x| = 0.48 m (inelastic in the analytic model, a joint limit
    in MuJoCo). Integrated by semi-implicit Euler at 2 ms (MuJoCo's Euler), 5
    substeps per 10 ms control step, 50 control steps per 0.5 s decision.

    Action: the desired beam angle α* ∈ [-0.2, 0.2] rad, held for the decision.
    State: (x, ẋ, α). Start: ball at rest at ±0.45 m (random side, the thesis
    alternates ends), beam level. Reward per decision: -Σ (d² + ẋ²) over its 50
    control steps, d the distance to the closer goal (±0.1 m). An episode is
    20 s = 40 decisions (n_stages).

    physics: "analytic" (these equations in JAX, default), or the MJCF
    envs/assets/ball_beam.xml (slide joint with rolling inertia as armature) on
    "mjx", "mujoco" or "auto".
    """

    beam_length: float = 1.0
    beam_mass: float = 1.0
    ball_mass: float = 0.1
    ball_radius: float = 0.02
    goal: float = 0.1
    gravity: float = 9.81
    kp: float = 20.0
    kd: float = 2.0
    max_torque: float = 10.0
    max_angle: float = 0.2
    x_max: float = 0.48
    init_position: float = 0.45
    decision_dt: float = 0.5
    control_dt: float = 0.01
    substeps: int = 5
    physics: str = "analytic"
    n_stages: int = 40
    state_dim: int = dataclasses.field(default=3, init=False)
    action_dim: int = dataclasses.field(default=1, init=False)

    def __post_init__(self):
        if self.physics not in PHYSICS:
            raise ValueError(f"physics must be one of {', '.join(PHYSICS)}; got {self.physics!r}")
        ratio = self.decision_dt / self.control_dt
        if self.substeps < 1 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                "decision_dt must be a positive multiple of control_dt and substeps >= 1; got "
                f"decision_dt={self.decision_dt}, control_dt={self.control_dt}, substeps={self.substeps}"
            )
        if not 0 < self.init_position <= self.x_max < self.beam_length / 2:
            raise ValueError("need 0 < init_position <= x_max < beam_length / 2")

    @property
    def n_control(self) -> int:
        return round(self.decision_dt / self.control_dt)

    @property
    def dt(self) -> float:
        return self.control_dt / self.substeps

    @property
    def action_low(self):
        return (-self.max_angle,)

    @property
    def action_high(self):
        return (self.max_angle,)

    @property
    def state_low(self):
        return (-self.x_max, -1.0, -self.max_angle)

    @property
    def state_high(self):
        return (self.x_max, 1.0, self.max_angle)

    @property
    def simulator(self) -> Simulator | None:
        if self.physics == "analytic":
            return None
        return _simulator(
            resolve_backend(self.physics), self.beam_mass, self.beam_length, self.ball_mass,
            self.ball_radius, self.gravity, self.kp, self.kd, self.max_torque, self.x_max, self.dt,
        )

    def reset(self, key, task_state):
        del task_state
        side = jnp.where(jax.random.bernoulli(key), 1.0, -1.0)
        return SimState(jnp.array([0.0, side * self.init_position]), jnp.zeros(2), jnp.zeros(()))

    def observe(self, task_state, env):
        del task_state
        return jnp.stack([env.qpos[1], env.qvel[1], env.qpos[0]])

    def control_reward(self, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
        x, v = qpos[..., 1], qvel[..., 1]
        dist = jnp.minimum(jnp.abs(x - self.goal), jnp.abs(x + self.goal))
        return -(dist**2 + v**2)

    def simulate(self, env: SimState, target: jax.Array) -> tuple[SimState, SimState]:
        """One decision with the servo target held: (final, state every control step)."""
        n = self.n_control * self.substeps
        sim = self.simulator
        if sim is not None:
            return sim.run(env, jnp.reshape(target, (1,)), n, self.substeps)
        h, m = self.dt, self.ball_mass
        inertia = self.beam_mass * self.beam_length**2 / 12.0 + 0.4 * m * self.ball_radius**2
        g = self.gravity

        def sub(qv, _):
            (a, x), (w, v) = qv
            tau = jnp.clip(self.kp * (target - a) - self.kd * w, -self.max_torque, self.max_torque)
            w_new = w + h * (tau - 2.0 * m * x * v * w - m * g * x * jnp.cos(a)) / (inertia + m * x**2)
            v_new = v + h * (x * w**2 - g * jnp.sin(a)) / 1.4
            a_new, x_new = a + h * w_new, x + h * v_new
            hit = jnp.abs(x_new) >= self.x_max
            x_new = jnp.clip(x_new, -self.x_max, self.x_max)
            v_new = jnp.where(hit & (x_new * v_new > 0), 0.0, v_new)
            qv = ((a_new, x_new), (w_new, v_new))
            return qv, qv

        def control(qv, _):
            qv, _ = jax.lax.scan(sub, qv, None, length=self.substeps)
            return qv, qv

        qv0 = ((env.qpos[0], env.qpos[1]), (env.qvel[0], env.qvel[1]))
        _, ((a, x), (w, v)) = jax.lax.scan(control, qv0, None, length=self.n_control)
        times = env.time + self.control_dt * jnp.arange(1, self.n_control + 1)
        traj = SimState(jnp.stack([a, x], -1), jnp.stack([w, v], -1), times)
        return jax.tree.map(lambda y: y[-1], traj), traj

    def step(self, key, task_state, env, action):
        del key, task_state
        env, traj = self.simulate(env, action[0])
        return env, jnp.sum(self.control_reward(traj.qpos, traj.qvel))
