"""The step-based robot tasks: physics laws, backend cross-checks, protocol shapes."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import registry
from hireps_envs.ball_beam import BallBeam
from hireps_envs.hockey import HOME, Hockey, HockeyEnv
from hireps_envs.pendulum import Pendulum
from hireps_jax.physics import SimState


def _rollout(task, env, actions):
    """Scan task.step over actions; returns (final env, observations, rewards)."""

    def body(env, a):
        env, r = task.step(jax.random.PRNGKey(0), (), env, a)
        return env, (task.observe((), env), r)

    env, (obs, rew) = jax.jit(lambda e, a: jax.lax.scan(body, e, a))(env, actions)
    return env, np.asarray(obs), np.asarray(rew)


def _pendulum_env(theta, omega=0.0):
    return SimState(jnp.array([theta]), jnp.array([omega]), jnp.zeros(()))


# -- pendulum ---------------------------------------------------------------------


def test_pendulum_frictionless_conserves_energy_and_friction_dissipates_b_omega2():
    free = Pendulum(friction=0.0, max_torque=0.0, d=1)
    env0 = _pendulum_env(2.0)  # 2 rad from upright: a large swing
    _, obs, _ = _rollout(free, env0, jnp.zeros((1000, 1)))  # 10 s
    e = free.energy(SimState(jnp.asarray(obs[:, :1]), jnp.asarray(obs[:, 1:]), 0.0))
    mgl = free.mass * free.gravity * free.length
    assert float(jnp.max(jnp.abs(e - free.energy(env0)))) < 2e-3 * mgl

    damped = Pendulum(friction=2.0, max_torque=0.0, d=1)
    _, obs, _ = _rollout(damped, env0, jnp.zeros((500, 1)))
    e = np.asarray(damped.energy(SimState(jnp.asarray(obs[:, :1]), jnp.asarray(obs[:, 1:]), 0.0)))
    e = np.concatenate([[float(damped.energy(env0))], e])
    assert np.all(np.diff(e) < 1e-3 * mgl)  # never gains energy
    omega = np.concatenate([[0.0], obs[:, 1]])
    dissipated = np.trapezoid(damped.friction * omega**2, dx=damped.control_dt)
    assert e[0] - e[-1] > 0.3 * mgl
    np.testing.assert_allclose(e[0] - e[-1], dissipated, rtol=0.02)


def test_pendulum_small_angle_period_is_2pi_sqrt_l_over_g():
    task = Pendulum(friction=0.0, max_torque=0.0, d=1)
    _, obs, _ = _rollout(task, _pendulum_env(math.pi + 0.05), jnp.zeros((500, 1)))
    # deviation from hanging down changes sign every half period
    dev = np.asarray(obs[:, 0]) - np.sign(obs[:, 0]) * math.pi
    t = task.control_dt * np.arange(1, len(dev) + 1)
    idx = np.nonzero(np.diff(np.sign(dev)))[0]
    crossings = t[idx] - dev[idx] * (t[idx + 1] - t[idx]) / (dev[idx + 1] - dev[idx])
    period = 2.0 * np.mean(np.diff(crossings))
    np.testing.assert_allclose(period, 2 * math.pi * math.sqrt(task.length / task.gravity), rtol=2e-3)


def test_pendulum_analytic_matches_mjcf_and_reward_formula():
    actions = jnp.array([[2.5], [-2.5]] * 10 + [[0.0]] * 10)
    env0 = Pendulum().reset(jax.random.PRNGKey(3), ())
    _, obs_a, rew_a = _rollout(Pendulum(), env0, actions)
    _, obs_m, rew_m = _rollout(Pendulum(physics="mujoco"), env0, actions)
    assert np.ptp(obs_a[:, 0]) > 1.0  # it swings
    np.testing.assert_allclose(obs_a, obs_m, atol=2e-3)
    np.testing.assert_allclose(rew_a, rew_m, atol=0.5)
    task = Pendulum()
    assert float(task.control_reward(_pendulum_env(0.0))) == pytest.approx(500.0)
    assert float(task.control_reward(_pendulum_env(math.pi, 2.0))) == pytest.approx(
        500 - 500 * math.pi - 20, abs=1e-3
    )


def test_pendulum_holds_upright_and_cannot_lift_directly():
    task = Pendulum()
    # a = 0 (desired upright) from near upright: kp > m g l holds it
    _, obs, rew = _rollout(task, _pendulum_env(0.2), jnp.zeros((100, 1)))
    assert abs(obs[-1, 0]) < 0.01 and rew[-1] > 495
    # from hanging down, commanding upright (torque saturated at 30 < m g l = 49 N m)
    # never gets higher than the static balance sin θ = 30/49 allows plus overshoot
    _, obs, _ = _rollout(task, _pendulum_env(math.pi), jnp.full((100, 1), 0.01))
    assert np.min(np.abs(obs[:, 0])) > 1.0


# -- ball on a beam ----------------------------------------------------------------


def test_ball_beam_rolling_acceleration_is_five_sevenths_g_sin_alpha():
    task = BallBeam(ball_mass=1e-4, kp=200.0, kd=20.0)  # light ball: the beam stays at α
    alpha = 0.1
    env = SimState(jnp.array([alpha, 0.3]), jnp.zeros(2), jnp.zeros(()))
    _, traj = jax.jit(task.simulate)(env, jnp.float32(alpha))
    t = task.control_dt * np.arange(1, task.n_control + 1)
    accel = 2.0 * np.polyfit(t, np.asarray(traj.qpos[:, 1]), 2)[0]
    np.testing.assert_allclose(np.asarray(traj.qpos[:, 0]), alpha, atol=1e-4)
    np.testing.assert_allclose(accel, -5.0 / 7.0 * task.gravity * math.sin(alpha), rtol=1e-2)


def test_ball_beam_analytic_matches_mjcf_and_rewards():
    actions = jnp.array([[0.05], [-0.1], [0.1], [0.0], [-0.03], [0.02]])
    env0 = SimState(jnp.array([0.0, 0.1]), jnp.zeros(2), jnp.zeros(()))
    _, obs_a, rew_a = _rollout(BallBeam(), env0, actions)
    _, obs_m, rew_m = _rollout(BallBeam(physics="mujoco"), env0, actions)
    assert np.all(np.abs(obs_a[:, 0]) < 0.45) and np.ptp(obs_a[:, 0]) > 0.05  # away from the stops
    np.testing.assert_allclose(obs_a, obs_m, atol=2e-3)
    np.testing.assert_allclose(rew_a, rew_m, rtol=1e-2, atol=1e-3)
    task = BallBeam()
    # at rest on a goal, beam level: only the servo's sag under the ball's weight
    # (m g x / kp = 5 mrad) lets it roll a little
    env, r = task.step(None, (), SimState(jnp.array([0.0, -0.1]), jnp.zeros(2), jnp.zeros(())), jnp.zeros(1))
    assert -0.01 < float(r) < 0.0 and float(env.qpos[1]) == pytest.approx(-0.1, abs=0.01)
    # at rest in the centre: 50 control steps of -(0.1²)
    _, r = task.step(None, (), SimState(jnp.zeros(2), jnp.zeros(2), jnp.zeros(())), jnp.zeros(1))
    assert float(r) == pytest.approx(-0.5, rel=1e-5)
    # a steep beam for 5 s: the ball rests at the end stop, never beyond
    _, obs, _ = _rollout(task, env0, jnp.full((10, 1), 0.2))
    assert obs[-1, 0] == pytest.approx(-task.x_max, abs=2e-3) and np.all(np.abs(obs[:, 0]) <= task.x_max + 2e-3)


# -- hockey ------------------------------------------------------------------------


def test_hockey_puck_stops_after_v2_over_2_mu_g():
    task = Hockey(physics="mujoco")
    far = HockeyEnv(jnp.array([-3.0, 3.0]), jnp.zeros(2))
    shoot = jax.jit(task.shoot)
    for v in (1.0, 2.0):
        env, _ = shoot(far, jnp.array([0.4, 0.0]), jnp.array([v * 0.6, v * 0.8]))
        travelled = float(jnp.linalg.norm(env.control - jnp.array([0.4, 0.0])))
        np.testing.assert_allclose(travelled, v**2 / (2 * task.friction * 9.81), rtol=5e-3)
        assert float(jnp.linalg.norm(env.target - far.target)) < 1e-4


def test_hockey_impact_transfers_momentum_on_both_backends():
    """Head-on at 2 m/s: the target leaves at ≈ (1+e)/2 v, no pass-through; MJX at
    the task's solver iterations agrees with native MuJoCo."""
    env = HockeyEnv(jnp.array([1.2, 0.0]), jnp.zeros(2))
    p, v = jnp.array([0.5, 0.0]), jnp.array([2.0, 0.0])
    mu_g = 0.1 * 9.81
    outs = {ph: jax.jit(Hockey(physics=ph).shoot)(env, p, v) for ph in ("mujoco", "mjx")}
    for ph, (after, min_dist) in outs.items():
        v_impact = math.sqrt(4.0 - 2 * mu_g * (0.7 - 0.08))
        travel = float(after.target[0] - 1.2)
        v_target = math.sqrt(2 * mu_g * travel)
        assert 0.6 * v_impact < v_target < v_impact, ph  # partly elastic: e ≈ 0.5
        assert float(after.control[0]) < float(after.target[0]) - 0.08, ph  # did not pass through
        assert float(min_dist) == pytest.approx(0.08, abs=0.01), ph  # touched
    np.testing.assert_allclose(outs["mjx"][0].target, outs["mujoco"][0].target, atol=0.02)
    with pytest.raises(ValueError, match="solver_iterations >= 4"):
        Hockey(physics="mjx", solver_iterations=3)


def test_hockey_zone_three_needs_more_than_one_strike():
    task = Hockey(physics="mujoco")
    shoot = jax.jit(task.shoot)
    env = HockeyEnv(jnp.asarray(task.init_target), jnp.zeros(2))
    p = jnp.array([task.launch_radius, 0.0])  # the farthest launch point, full speed, head-on
    zones = []
    for _ in range(2):
        d = env.target - p
        env, _ = shoot(env, p, task.max_speed * d / jnp.linalg.norm(d))
        zones.append(int(task.zone_reward(env.target)))
    assert zones == [2, 3]
    dists = jnp.array([[1.3, 0], [1.5, 0], [0, 2.0], [2.4, 0.3], [2.7, 0]])
    np.testing.assert_array_equal(jax.vmap(task.zone_reward)(dists), [0, 1, 2, 3, 0])


def test_hockey_launch_mapping():
    task = Hockey(physics="mujoco")
    p, v = task.launch(jnp.array(HOME + (0.0,) * 7))
    np.testing.assert_allclose(p, [0.496, 0.0], atol=2e-3)
    np.testing.assert_allclose(v, 0.0, atol=1e-6)
    # shoulder and wrist pitch velocities move the stick tip forward; speed capped
    _, v = task.launch(jnp.array(HOME + (0, -0.5, 0, 0, 0, -1.0, 0)))
    assert float(v[0]) > 0.5 and abs(float(v[1])) < 1e-6
    _, v = task.launch(jnp.array(HOME + (3.0,) * 7))
    assert float(jnp.linalg.norm(v)) == pytest.approx(task.max_speed, rel=1e-5)
    p, _ = task.launch(jnp.array(HOME).at[1].add(1.0).tolist() + [0.0] * 7)  # reach far out
    assert float(jnp.linalg.norm(p)) <= task.launch_radius + 1e-6


# -- protocol ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "name,params",
    [("pendulum", {}), ("ball-beam", {}), ("hockey", {"physics": "mujoco"}), ("pendulum", {"physics": "mujoco"})],
)
def test_reset_step_shapes_under_jit_vmap_and_clip(name, params):
    task = registry.make(name, **params)
    lo, hi = np.asarray(task.action_low), np.asarray(task.action_high)
    assert lo.shape == hi.shape == (task.action_dim,) and np.all(lo < hi)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    ts = task.init(keys[0])
    env = jax.vmap(task.reset, (0, None))(keys, ts)
    obs = jax.vmap(task.observe, (None, 0))(ts, env)
    assert obs.shape == (3, task.state_dim)
    actions = jax.vmap(task.clip)(jnp.asarray(hi) + 10.0 * jnp.ones((3, task.action_dim)))
    np.testing.assert_allclose(actions, np.broadcast_to(hi, actions.shape), rtol=1e-6)
    np.testing.assert_allclose(task.clip(jnp.asarray(lo) - 1.0), lo, rtol=1e-6)
    mid = jnp.broadcast_to((jnp.asarray(lo) + jnp.asarray(hi)) / 2, (3, task.action_dim))
    step = jax.jit(jax.vmap(task.step, (0, None, 0, 0)))
    env2, r = step(keys, ts, env, mid)
    assert r.shape == (3,) and np.all(np.isfinite(r))
    assert jax.vmap(task.observe, (None, 0))(ts, env2).shape == (3, task.state_dim)
    assert bool(jnp.all(jax.vmap(task.physics_ok)(env2)))
    assert jax.vmap(task.final_reward, (None, 0))(ts, env2).shape == (3,)


def test_resets_follow_the_thesis_start_distributions():
    keys = jax.random.split(jax.random.PRNGKey(2), 200)
    th = jax.vmap(lambda k: Pendulum().reset(k, ()).qpos[0])(keys)
    assert abs(float(jnp.mean(th)) - math.pi) < 0.03 and 0.07 < float(jnp.std(th)) < 0.13
    x = jax.vmap(lambda k: BallBeam().reset(k, ()).qpos[1])(keys)
    np.testing.assert_allclose(np.abs(x), 0.45)
    assert 50 < int(jnp.sum(x > 0)) < 150  # both ends
    tgt = jax.vmap(lambda k: Hockey(physics="mujoco").reset(k, ()).target)(keys)
    np.testing.assert_allclose(jnp.mean(tgt, 0), [1.2, 0.0], atol=0.03)
    np.testing.assert_allclose(jnp.std(tgt, 0), [0.1, 0.1], atol=0.02)
    with pytest.raises(ValueError, match="physics must be one of"):
        Pendulum(physics="ode")
