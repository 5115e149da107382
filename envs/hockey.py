"""Robot hockey (§2.9.3, Figs 2.13-2.14): three strikes move a target puck into a zone."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hireps_jax.physics import Simulator, load_model, resolve_backend
from hireps_jax.step_task import StepTask

from . import ASSETS

PHYSICS = ("mjx", "mujoco", "auto")
# Below this, MJX's solver resolves puck impacts wrongly (pucks can pass through
# each other at few iterations); the native solver converges on its own.
MIN_MJX_ITERATIONS = 4
# The 7-DoF arm: link offsets along each link's z axis (KUKA LWR-like: shoulder
# height, upper arm, forearm, flange + stick) and the stick blade's sideways offset.
LINKS = (0.31, 0.4, 0.39, 0.478)
BLADE = 0.05
HOME = (0.0, 0.4, 0.0, 1.65, 0.0, 1.0, 0.0)


def _rz(a):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def arm_tip(q: jax.Array) -> jax.Array:
    """Stick-tip position of the arm (base at the origin, on the table plane).

    Joints alternate yaw (z) and pitch (y) axes, z-y-z-y-z-y-z, like the DLR-KUKA
    lightweight arm; joint 7 turns the stick, whose blade sits BLADE to the side.
    """
    rot = _rz(q[0])
    p = rot @ jnp.array([0.0, 0.0, LINKS[0]])
    rot = rot @ _ry(q[1]) @ _rz(q[2])
    p = p + rot @ jnp.array([0.0, 0.0, LINKS[1]])
    rot = rot @ _ry(q[3]) @ _rz(q[4])
    p = p + rot @ jnp.array([0.0, 0.0, LINKS[2]])
    rot = rot @ _ry(q[5]) @ _rz(q[6])
    return p + rot @ jnp.array([BLADE, 0.0, LINKS[3]])


@functools.cache
def _simulator(physics, friction, dt, iterations, timeout_s) -> Simulator:
    def edit(m):
        m.geom_friction[:, 0] = friction
        m.opt.timestep = dt
        m.opt.iterations = iterations
        m.opt.ls_iterations = iterations

    model = load_model(ASSETS / "hockey.xml", edit=edit)
    return Simulator(model, physics, source=str(ASSETS / "hockey.xml"), timeout_s=timeout_s)


class HockeyEnv(NamedTuple):
    target: jax.Array   # (2,) target puck position (at rest)
    control: jax.Array  # (2,) where the last control puck came to rest


@dataclasses.dataclass(frozen=True)
class Hockey(StepTask):
    """Robot hockey (§2.9.3): shoot a control puck at a target puck, three strikes.

    Action (14 per strike): goal joint positions q_g (7) and goal joint velocities
    q̇_g (7) of the arm's strike DMP. The arm is kinematic (`arm_tip`): the strike
    ends at (q_g, q̇_g) and the control puck, returned to the robot before every
    strike, leaves from the stick tip: launch point = tip projected onto the table,
    clipped to the robot's side (|p| <= 0.7 m, x >= 0.3 m); launch velocity = the
    tip's horizontal velocity J(q_g) q̇_g, speed capped at 2 m/s. The home pose
    q = (0, 0.4, 0, 1.65, 0, 1, 0) puts the tip at ≈ (0.50, 0) 2 cm above the
    table; the action box is q_home ± 1 rad, q̇ ∈ [-3, 3] rad/s.

    Pucks (MuJoCo, envs/assets/hockey.xml, "mjx" or "mujoco"): spheres, r = 4 cm,
    0.2 kg, on slide x/y/z + hinge z, sliding on the table with μ = 0.1, so a puck
    shot at v stops after v²/(2 μ g) (≤ 2.04 m at the 2 m/s cap); puck-puck
    contact solref (0.02, 0.3) gives restitution ≈ 0.48 (the struck puck leaves
    at ≈ 0.74 v). A strike is simulated for 2.2 s (everything has stopped by
    then: v_max/(μ g) = 2.04 s) at 2 ms steps, `solver_iterations` = 10
    (MJX needs >= MIN_MJX_ITERATIONS).

    Episode: K = 3 strikes. The target puck starts at N((1.2, 0), 0.1² I) and
    stays where it stops between strikes. Reward per strike: -(minimum centre
    distance between the pucks during it, sampled every 10 ms). Final reward
    r_{K+1}: zone of the target's distance from the robot base, 1.4-1.8 m → 1,
    1.8-2.2 m → 2, 2.2-2.6 m → 3, else 0. With the caps a single strike cannot
    push the target from 1.2 m into zone 3 (the best reaches ≈ 2.1 m); two can.
    State: the target puck's 2-D position.
    """

    friction: float = 0.1
    init_target: tuple[float, float] = (1.2, 0.0)
    init_noise: float = 0.1
    max_speed: float = 2.0
    launch_radius: float = 0.7
    launch_min_x: float = 0.3
    puck_radius: float = 0.04
    zones: tuple[float, ...] = (1.4, 1.8, 2.2, 2.6)
    strike_time: float = 2.2
    dt: float = 0.002
    record_every: int = 5
    solver_iterations: int = 10
    joint_range: float = 1.0
    max_joint_velocity: float = 3.0
    physics: str = "auto"
    timeout_s: float = 120.0
    n_stages: int = 3
    state_dim: int = dataclasses.field(default=2, init=False)
    action_dim: int = dataclasses.field(default=14, init=False)

    def __post_init__(self):
        if self.physics not in PHYSICS:
            raise ValueError(f"physics must be one of {', '.join(PHYSICS)}; got {self.physics!r}")
        if resolve_backend(self.physics) == "mjx" and self.solver_iterations < MIN_MJX_ITERATIONS:
            raise ValueError(
                f"hockey on MJX needs solver_iterations >= {MIN_MJX_ITERATIONS} (fewer resolve "
                f"puck impacts wrongly); got {self.solver_iterations}"
            )
        if self.n_steps % self.record_every:
            raise ValueError(
                f"strike_time / dt = {self.n_steps} steps must be a multiple of record_every "
                f"({self.record_every})"
            )
        if len(self.zones) < 2 or list(self.zones) != sorted(self.zones):
            raise ValueError(f"zones must be increasing distances; got {self.zones}")

    @property
    def n_steps(self) -> int:
        return round(self.strike_time / self.dt)

    @property
    def action_low(self):
        return tuple(h - self.joint_range for h in HOME) + (-self.max_joint_velocity,) * 7

    @property
    def action_high(self):
        return tuple(h + self.joint_range for h in HOME) + (self.max_joint_velocity,) * 7

    @property
    def state_low(self):
        return (self.init_target[0] - 0.4, -1.0)

    @property
    def state_high(self):
        return (self.zones[-1] + 0.4, 1.0)

    @property
    def simulator(self) -> Simulator:
        return _simulator(
            resolve_backend(self.physics), self.friction, self.dt, self.solver_iterations,
            self.timeout_s,
        )

    def launch(self, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(launch point, launch velocity) on the table for a strike's (q_g, q̇_g)."""
        q, qd = action[:7], action[7:]
        tip, tip_vel = jax.jvp(arm_tip, (q,), (qd,))
        p = tip[:2]
        p = p * jnp.minimum(1.0, self.launch_radius / jnp.maximum(jnp.linalg.norm(p), 1e-9))
        p = p.at[0].set(jnp.maximum(p[0], self.launch_min_x))
        v = tip_vel[:2]
        v = v * jnp.minimum(1.0, self.max_speed / jnp.maximum(jnp.linalg.norm(v), 1e-9))
        return p, v

    def zone_reward(self, target: jax.Array) -> jax.Array:
        r = jnp.linalg.norm(target)
        edges = jnp.asarray(self.zones)
        idx = jnp.searchsorted(edges, r, side="right")  # 1..len-1 inside the zones
        return jnp.where((r >= edges[0]) & (r < edges[-1]), idx, 0).astype(jnp.float32)

    def reset(self, key, task_state):
        del task_state
        target = jnp.asarray(self.init_target) + self.init_noise * jax.random.normal(key, (2,))
        return HockeyEnv(target, jnp.zeros(2))

    def observe(self, task_state, env):
        del task_state
        return env.target

    def from_state(self, task_state, state):
        del task_state
        return HockeyEnv(jnp.asarray(state, jnp.float32), jnp.zeros(2))

    def shoot(self, env: HockeyEnv, p: jax.Array, v: jax.Array):
        """Simulate one shot from p with velocity v: (env after, min puck distance)."""
        sim = self.simulator
        z = self.puck_radius
        qpos = jnp.array([p[0], p[1], z, 0.0, env.target[0], env.target[1], z, 0.0])
        qvel = jnp.zeros(8).at[:2].set(v)
        final, traj = sim.run(sim.initial_state(qpos, qvel), None, self.n_steps, self.record_every)
        gap = jnp.linalg.norm(traj.qpos[:, 0:2] - traj.qpos[:, 4:6], axis=-1)
        min_dist = jnp.minimum(jnp.min(gap), jnp.linalg.norm(p - env.target))
        return HockeyEnv(final.qpos[4:6], final.qpos[0:2]), min_dist

    def step(self, key, task_state, env, action):
        del key, task_state
        p, v = self.launch(action)
        env, min_dist = self.shoot(env, p, v)
        return env, -min_dist

    def final_reward(self, task_state, env):
        del task_state
        return self.zone_reward(env.target)
