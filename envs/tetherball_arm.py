"""Robot tetherball in MuJoCo (§2.9.1, "Physically Accurate Simulation", Figs 2.4, 2.6)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from hireps_jax.task import EpisodicTask

from . import ASSETS

MODEL_FILE = "tetherball_arm.xml"
ARM_JOINTS = ("yaw", "shoulder", "elbow")
ACTUATORS = ("yaw_p", "shoulder_p", "elbow_p", "yaw_v", "shoulder_v", "elbow_v")
N_ROPE = 12  # rope segments in the MJCF
SEGMENT = 0.1  # segment length (m)
BALL_OFFSET = 0.17  # ball centre below the last segment's joint (m)
ANCHOR = (0.0, 0.85, 2.3)
POLE_XY = (0.0, 1.4)
POLE_RADIUS = 0.04
BALL_RADIUS = 0.07
# DMP spring-damper gains (§2.8.5; hireps_jax/dmp.py defaults, β = α/4).
ALPHA, BETA = 25.0, 6.25


@functools.cache
def simulator(physics: str = "mujoco", timestep: float = 0.002):
    """The cached `hireps_jax.physics.Simulator` of envs/assets/tetherball_arm.xml."""
    from hireps_jax.physics import Simulator, load_model, resolve_backend

    backend = resolve_backend(physics)

    def edit(model):
        model.opt.timestep = timestep

    model = load_model(ASSETS / MODEL_FILE, actuators=ACTUATORS, edit=edit, check_mjx=backend == "mjx")
    return Simulator(model, backend, source=str(ASSETS / MODEL_FILE))


def _quat_to_mat(q: jax.Array) -> jax.Array:
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rope_points(qpos: jax.Array) -> jax.Array:
    """Forward kinematics of the rope: anchor, the 11 inner joints and the ball centre.

    qpos (..., nq) with the 12 rope quaternions first (MJCF order); returns
    (..., N_ROPE + 1, 3) world positions; the last row is the ball centre.
    """
    quats = qpos[..., : 4 * N_ROPE].reshape(qpos.shape[:-1] + (N_ROPE, 4))
    quats = quats / jnp.linalg.norm(quats, axis=-1, keepdims=True)
    mats = _quat_to_mat(quats)
    p = jnp.broadcast_to(jnp.asarray(ANCHOR, qpos.dtype), qpos.shape[:-1] + (3,))
    rot = jnp.broadcast_to(jnp.eye(3, dtype=qpos.dtype), qpos.shape[:-1] + (3, 3))
    points = [p]
    for i in range(N_ROPE):
        rot = rot @ mats[..., i, :, :]
        length = SEGMENT if i < N_ROPE - 1 else BALL_OFFSET
        p = p - length * rot[..., :, 2]
        points.append(p)
    return jnp.stack(points, axis=-2)


@dataclasses.dataclass(frozen=True)
class TetherballArm(EpisodicTask):
    """A 3-joint arm winds a ball on a rope around a pole (§2.9.1, Figs 2.4, 2.6).

    Scene (envs/assets/tetherball_arm.xml; m, kg, s): the robot, ball and pole
    stand on the y axis (Fig 2.4a). Ball (sphere r 0.07, 0.15 kg) on a 1.2 m rope
    of 12 capsules (0.1 m, r 0.01, 0.01 kg each, ball joints with damping 0.005
    and armature 5e-4) hung from the ceiling (plane z = 2.32) at (0, 0.85, 2.3);
    it rests at (0, 0.85, 1.03). Pole: capsule r 0.04 along (0, 1.4, 0-2.5),
    0.55 m behind the anchor, taller than the anchor, so the rope wraps around
    it. Contacts: rope-pole, ball-pole, ball-ceiling, rope-ceiling and
    striker-ball only. Arm: shoulder at (0, 0.2, 1.0), joints yaw (z), shoulder
    and elbow pitch (x), links 0.45 m, spherical striker (r 0.06) at the end,
    gravity compensated, tracking the joint reference with PD servos (kp 5000,
    kv 150). Rest posture q0 = (0, 1.1, -2.2): striker at (0, 0.61, 1.0).

    Movement (§2.9.1, swing-in + hit, one parameter vector; the real-robot
    layout of §2.9.1 with 3 joints): two goal-velocity DMPs (§2.8.5, zero shape
    weights since simulation has no demonstrations, so each is the spring-damper
    τ²q̈ = α(β(g_m - q) + τ(ġ - q̇)), g_m = g - ġ(τ - t)). The swing-in runs
    from rest to (g1, ġ1) in `swing_duration`, the arm then brakes towards g1
    for the waiting time w, the hit runs to (g2, ġ2) in `hit_duration`, then
    the arm brakes towards g2. Action a ∈ [-1, 1]^13, clipped to that box:
      a[0:3]  g1 - q0 in units of `goal_range` rad,  a[3:6]  ġ1 in `velocity_range` rad/s,
      a[6:9]  g2 - q0 in units of `goal_range` rad,  a[9:12] ġ2 in `velocity_range` rad/s,
      a[12]   w = (a[12] + 1)/2 · `max_wait` s;
    joints ordered (yaw, shoulder, elbow). a = 0 holds the rest posture for
    w = max_wait/2 and does not touch the ball.

    Reward (§2.9.1): the ball winds around the pole when it passes the pole on
    the opposite side, i.e. its unwrapped angle θ(t) around the pole axis, seen
    from above and measured from the robot's side (-y), reaches ±π; then R =
    the ball's speed (m/s) at that moment, R > 0. The thesis defines only this
    case; otherwise (our shaping, so that search has a gradient towards
    winding) R = max_t |θ(t)|/π - 1 ∈ [-1, 0): the resting ball and a straight
    strike into the pole score -1, a ball that swings out beside the pole
    (|θ| = π/2) -0.5. Winding on the robot's right (x > 0, θ = +π) and on its
    left (θ = -π) are mirror images: negating the yaw entries a[0], a[3],
    a[6], a[9] mirrors the motion. Episodes whose state is non-finite or whose
    ball exceeds `max_ball_speed` score -1 (a guard against solver blow-ups;
    the rope chain can go unstable under violent strikes).

    Physics: `physics` = "mujoco" (native, float64; the CPU default, ~70x
    faster than MJX there), "mjx" or "auto" (hireps_jax.physics). States are
    recorded every `record_every` steps; the ball's speed is their central
    difference.
    """

    physics: str = "mujoco"
    timestep: float = 0.002
    duration: float = 2.6
    record_every: int = 2
    swing_duration: float = 0.4
    hit_duration: float = 0.4
    max_wait: float = 0.6
    goal_range: float = 1.5
    velocity_range: float = 10.0
    rest: tuple[float, float, float] = (0.0, 1.1, -2.2)
    max_ball_speed: float = 30.0
    context_dim: int = dataclasses.field(default=0, init=False)
    action_dim: int = dataclasses.field(default=13, init=False)

    def __post_init__(self):
        from hireps_jax.physics import BACKENDS

        if self.physics not in BACKENDS:
            raise ValueError(f"physics must be one of {', '.join(BACKENDS)}; got {self.physics!r}")
        for name in ("timestep", "duration", "swing_duration", "hit_duration", "goal_range",
                     "velocity_range", "max_ball_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive; got {getattr(self, name)}")
        if self.max_wait < 0:
            raise ValueError(f"max_wait must be >= 0; got {self.max_wait}")
        if self.record_every < 1 or self.n_steps % self.record_every:
            raise ValueError(
                f"record_every ({self.record_every}) must divide the {self.n_steps} physics steps"
            )
        if self.swing_duration + self.max_wait + self.hit_duration > self.duration:
            raise ValueError("swing_duration + max_wait + hit_duration exceeds duration")
        if len(self.rest) != 3:
            raise ValueError("rest needs 3 joint angles")

    @property
    def n_steps(self) -> int:
        return round(self.duration / self.timestep)

    def reference(self, action: jax.Array) -> jax.Array:
        """Joint reference (q, q̇) per physics step, (n_steps, 6) = servo controls."""
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        rest = jnp.asarray(self.rest, jnp.float32)
        g1, v1 = rest + self.goal_range * a[0:3], self.velocity_range * a[3:6]
        g2, v2 = rest + self.goal_range * a[6:9], self.velocity_range * a[9:12]
        wait = 0.5 * (a[12] + 1.0) * self.max_wait
        t1, t2, dt = self.swing_duration, self.hit_duration, self.timestep
        start2 = t1 + wait

        def step(carry, k):
            q, qd = carry
            t = k * dt
            swing, hit = t < t1, (t >= start2) & (t < start2 + t2)
            first = t < start2
            goal = jnp.where(first, g1, g2)
            goal_vel = jnp.where(swing, v1, jnp.where(hit, v2, 0.0))
            tau = jnp.where(first, t1, t2)
            local = jnp.where(swing, t, jnp.where(hit, t - start2, tau))
            moving_goal = goal - goal_vel * (tau - local)
            qdd = ALPHA * (BETA * (moving_goal - q) + tau * (goal_vel - qd)) / tau**2
            qd = qd + dt * qdd
            q = q + dt * qd
            return (q, qd), jnp.concatenate([q, qd])

        _, ref = jax.lax.scan(step, (rest, jnp.zeros(3)), jnp.arange(self.n_steps))
        return ref

    def simulate(self, action: jax.Array):
        """Recorded states (every `record_every` steps, from t = 0): qpos (n, nq), qvel (n, nv)."""
        sim = simulator(self.physics, self.timestep)
        model = sim.model
        qpos0 = np.array(model.qpos0, np.float32)
        arm = [int(model.jnt_qposadr[model.joint(n).id]) for n in ARM_JOINTS]
        qpos0[arm] = self.rest
        s0 = sim.initial_state(jnp.asarray(qpos0))
        _, traj = sim.run(s0, self.reference(action), self.n_steps, record_every=self.record_every)
        qpos = jnp.concatenate([s0.qpos[None], traj.qpos])
        qvel = jnp.concatenate([s0.qvel[None], traj.qvel])
        return qpos, qvel

    def outcome(self, qpos: jax.Array) -> dict[str, jax.Array]:
        """Winding analysis of one recorded episode (qpos (n, nq), n = records + 1)."""
        ball = rope_points(qpos)[:, -1]
        dt = self.timestep * self.record_every
        vel = jnp.gradient(ball, dt, axis=0)
        speed = jnp.linalg.norm(vel, axis=-1)
        rel = ball[:, :2] - jnp.asarray(POLE_XY)
        angle = jnp.arctan2(rel[:, 0], -rel[:, 1])  # 0 in front of the pole (robot side)
        step = jnp.diff(angle)
        step = step - 2 * jnp.pi * jnp.round(step / (2 * jnp.pi))
        unwrapped = jnp.concatenate([angle[:1], angle[0] + jnp.cumsum(step)])
        wound_at = jnp.abs(unwrapped) >= jnp.pi
        wound = jnp.any(wound_at)
        first = jnp.argmax(wound_at)
        valid = jnp.all(jnp.isfinite(qpos)) & (jnp.max(speed) <= self.max_ball_speed)
        return {
            "ball": ball,
            "speed": speed,
            "angle": unwrapped,
            "wound": wound & valid,
            "direction": jnp.where(wound, jnp.sign(unwrapped[first]), 0.0),
            "wind_speed": speed[first],
            "progress": jnp.minimum(jnp.max(jnp.abs(unwrapped)) / jnp.pi, 1.0),
            "valid": valid,
        }

    def reward(self, key, task_state, context, action, iteration):
        del key, task_state, context, iteration
        qpos, _ = self.simulate(action)
        out = self.outcome(qpos)
        r = jnp.where(out["wound"], out["wind_speed"], out["progress"] - 1.0)
        return jnp.where(out["valid"], r, -1.0)
