"""Robot tetherball in MuJoCo (§2.9.1, Fig 2.6): winding, both modes, rope, jit + vmap."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hireps_jax import registry
from hireps_envs.tetherball_arm import (
    BALL_RADIUS,
    N_ROPE,
    POLE_RADIUS,
    POLE_XY,
    SEGMENT,
    TetherballArm,
    rope_points,
    simulator,
)

# A right-hand winding strike: IK-placed contact postures for the swing-in
# (striker beside the ball, pushing +x at 1 m/s) and the hit (striker at
# (0.30, 0.70) from the shoulder moving +y at 3 m/s), a grid over hit point,
# speed and waiting time, converted to the action scaling and rounded.
GOOD = (0.0816, -0.2294, 0.4588, -0.1516, 0.0198, -0.0396,
        -0.2844, -0.3105, 0.621, 0.1712, -0.5121, 1.0, 0.1667)
YAW = [0, 3, 6, 9]
# The same strike in the vertical plane (yaw entries zeroed): straight into the pole.
STRAIGHT = tuple(0.0 if i in YAW else v for i, v in enumerate(GOOD))
# The strike with a slower swing-in yaw: the ball swings out but does not wind.
SHORT = tuple(v - 0.25 if i == 3 else v for i, v in enumerate(GOOD))


def mirror(a):
    a = np.array(a, np.float32)
    a[YAW] *= -1
    return a


@pytest.fixture(scope="module")
def task():
    return registry.make("tetherball-arm")


@pytest.fixture(scope="module")
def episodes(task):
    """good strike, its mirror, zero action, straight strike, short strike; rewards
    and outcomes, all in one batch."""
    batch = np.stack([GOOD, mirror(GOOD), np.zeros(13), STRAIGHT, SHORT]).astype(np.float32)
    batch = jnp.asarray(batch)

    def one(a):
        qpos, _ = task.simulate(a)
        return task.reward(None, (), jnp.zeros(0), a, jnp.int32(0)), task.outcome(qpos), qpos

    return jax.jit(jax.vmap(one))(batch)


def test_registered_with_box(task):
    assert isinstance(task, TetherballArm)
    assert task.action_dim == 13 and task.context_dim == 0
    assert task.action_low == (-1.0,) * 13 and task.action_high == (1.0,) * 13


def test_good_strike_winds_both_ways_zero_action_does_not(episodes):
    rewards, out, _ = episodes
    rewards = np.asarray(rewards)
    assert np.all(np.isfinite(rewards))
    assert bool(out["wound"][0]) and bool(out["wound"][1]) and not bool(out["wound"][2])
    # Right winding (+π) and its mirror (-π), at the same ball speed.
    assert float(out["direction"][0]) == 1.0 and float(out["direction"][1]) == -1.0
    assert rewards[0] > 1.0
    np.testing.assert_allclose(rewards[0], rewards[1], rtol=1e-3)
    # The resting ball: angle 0 throughout, the lowest reward.
    np.testing.assert_allclose(rewards[2], -1.0, atol=1e-3)
    assert float(jnp.max(jnp.abs(out["angle"][2]))) < 1e-3


def test_unwound_reward_is_winding_progress(episodes):
    rewards, out, _ = episodes
    rewards = np.asarray(rewards)
    assert not bool(out["wound"][3]) and not bool(out["wound"][4])
    assert bool(np.all(out["valid"]))
    # R > 0 exactly for the wound episodes.
    np.testing.assert_array_equal(rewards > 0, np.asarray(out["wound"]))
    # A straight strike hits the pole without turning around it: no credit.
    assert float(jnp.max(jnp.abs(out["angle"][3]))) < 1e-3
    np.testing.assert_allclose(rewards[3], -1.0, atol=1e-3)
    # The short strike swings the ball out part of the way: R = max|θ|/π - 1.
    progress = float(jnp.max(jnp.abs(out["angle"][4]))) / np.pi
    assert 0.1 < progress < 0.9
    np.testing.assert_allclose(rewards[4], progress - 1.0, rtol=1e-5)


def test_rope_keeps_its_length_and_stays_out_of_the_pole(episodes):
    _, out, qpos = episodes
    pts = np.asarray(rope_points(qpos[:2]))  # (2, n, 13, 3)
    seg = np.linalg.norm(np.diff(pts, axis=-2), axis=-1)
    np.testing.assert_allclose(seg[..., :-1], SEGMENT, atol=1e-4)
    np.testing.assert_allclose(seg[..., -1], 0.17, atol=1e-4)
    # The ball never tunnels through the pole (soft contacts: ~1 cm allowed).
    ball_xy = np.asarray(out["ball"][:2, :, :2])
    gap = np.linalg.norm(ball_xy - np.asarray(POLE_XY), axis=-1).min()
    assert gap > POLE_RADIUS + BALL_RADIUS - 0.02
    # The rope does wrap on the pole: some inner point comes within contact range.
    rope_xy = pts[..., 1:N_ROPE, :2]
    assert np.linalg.norm(rope_xy - np.asarray(POLE_XY), axis=-1).min() < POLE_RADIUS + 0.02


def test_fk_matches_mujoco(episodes):
    _, out, qpos = episodes
    model = simulator("mujoco", 0.002).model
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos[0, 400], np.float64)
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(np.asarray(out["ball"][0, 400]), data.site("ball").xpos, atol=1e-4)


def test_bad_parameters_fail_clearly():
    with pytest.raises(ValueError, match="physics"):
        TetherballArm(physics="bullet")
    with pytest.raises(ValueError, match="record_every"):
        TetherballArm(record_every=7)
    with pytest.raises(ValueError, match="exceeds duration"):
        TetherballArm(duration=1.0)
