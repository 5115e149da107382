"""Chapter-2 episodic tasks and the task registry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_jax import registry
from hireps_envs.bandit import BimodalBandit, QuadraticBandit
from hireps_envs.puddle import PuddleWorld
from hireps_envs.reaching import VIA_POINTS, PlanarReaching, end_effector, joint_positions
from hireps_envs.tetherball import PlanarTetherball, count_modes

KEY = jax.random.PRNGKey(0)
NO_CONTEXT = jnp.zeros(0)


def _reward(task, action, context=NO_CONTEXT, state=(), iteration=0):
    return float(task.reward(KEY, state, context, jnp.asarray(action), jnp.int32(iteration)))


# --- registry ---------------------------------------------------------------------


def test_registry_lists_and_makes_tasks():
    tasks = registry.list_tasks()
    assert {"bimodal", "quadratic", "puddle", "tetherball-planar", "reaching"} <= set(tasks)
    assert all(isinstance(d, str) and d and "\n" not in d for d in tasks.values())
    task = registry.make("tetherball-planar", contextual=False)
    assert isinstance(task, PlanarTetherball) and task.context_dim == 0
    assert registry.make("quadratic", action_dim=3, context_dim=2).action_dim == 3


def test_unknown_task_lists_registered_names():
    with pytest.raises(registry.UnknownTaskError) as err:
        registry.make("puddel")
    assert isinstance(err.value, KeyError)
    msg = str(err.value)
    assert "puddel" in msg and "puddle" in msg and "reaching" in msg


def test_unknown_param_is_named_with_allowed_ones():
    with pytest.raises(registry.TaskParamError) as err:
        registry.make("reaching", block_after=30)
    assert isinstance(err.value, TypeError)
    msg = str(err.value)
    assert "block_after" in msg and "block_at" in msg
    # Derived dimensions are not parameters.
    with pytest.raises(registry.TaskParamError):
        registry.make("bimodal", action_dim=3)


# --- bandits ----------------------------------------------------------------------


def test_bimodal_reward():
    task = BimodalBandit()
    assert _reward(task, task.goal1) == 0.0 and _reward(task, task.goal2) == 0.0
    between = (np.asarray(task.goal1) + np.asarray(task.goal2)) / 2
    assert _reward(task, between) < -4.0
    assert _reward(task, 0.9 * np.asarray(task.goal1)) < 0.0


def test_quadratic_optimum_is_zero_and_contextual():
    task = QuadraticBandit(action_dim=3, context_dim=2)
    s = task.sample_context(KEY, ())
    assert s.shape == (2,)
    assert _reward(task, task.optimum(s), context=s) == pytest.approx(0.0, abs=1e-6)
    assert _reward(task, task.optimum(s) + 0.1, context=s) == pytest.approx(-0.03, rel=1e-4)
    assert not np.allclose(task.optimum(s), task.optimum(-s))


# --- puddle world -----------------------------------------------------------------

PUDDLE_ABOVE = (0.86, 3.11, 3.12, 1.0, -1.06)
PUDDLE_BELOW = (-1.09, -3.94, -3.8, -1.01, 1.19)


def test_puddle_two_modes_and_averaging_penalised():
    task = PuddleWorld()
    above, below = _reward(task, PUDDLE_ABOVE), _reward(task, PUDDLE_BELOW)
    straight = _reward(task, np.zeros(5))
    mean = _reward(task, (np.asarray(PUDDLE_ABOVE) + np.asarray(PUDDLE_BELOW)) / 2)
    assert above > -1.2 and below > -1.2
    assert straight < min(above, below) - 0.5
    assert mean < min(above, below) - 0.5
    # The good paths dodge the puddle, on opposite sides, and end at the end point.
    for action, sign in [(PUDDLE_ABOVE, 1.0), (PUDDLE_BELOW, -1.0)]:
        path = task.path(jnp.asarray(action))
        assert float(task.puddle_penalty(path)) < 0.01
        mid = path[jnp.argmin(jnp.abs(path[:, 0] - 0.5)), 1]
        assert sign * (float(mid) - 0.5) > 0.15
        np.testing.assert_allclose(path[-1], [1.0, 0.5], atol=1e-3)
        np.testing.assert_allclose(path[:, 0], jnp.arange(100) / 99, atol=1e-5)


# --- tetherball -------------------------------------------------------------------


def test_tetherball_left_and_right_strikes_hit_straight_fails():
    task = PlanarTetherball(contextual=False)
    grid = jnp.array([(fx, fy) for fx in (0.5, 1.0, 1.5, 2.0, 3.0) for fy in (2, 4, 6, 8, 10, 12)])
    rewards = jax.jit(jax.vmap(lambda a: task.reward(KEY, (), NO_CONTEXT, a, 0)))
    right = rewards(grid)
    left = rewards(grid * jnp.array([-1.0, 1.0]))
    assert right.max() > -1.0 and left.max() > -1.0
    straight = rewards(jnp.array([(0.0, fy) for fy in (2.0, 5.0, 10.0, 15.0)]))
    assert straight.max() < -4.0  # stops at the pole, 2 short of the target
    # The two strikes pass the pole on opposite sides.
    for sign in (1.0, -1.0):
        ps = task.simulate(NO_CONTEXT, jnp.array([sign * 2.6, 9.9]))
        at_pole = ps[jnp.argmin(jnp.abs(ps[:, 1] - task.pole_y))]
        assert sign * float(at_pole[0]) > task.pole_radius
    assert _reward(task, (2.6, 9.9)) > -0.01


def test_tetherball_context_and_pole_collision():
    task = PlanarTetherball()
    s = jax.vmap(task.sample_context, (0, None))(jax.random.split(KEY, 256), ())
    assert s.shape == (256, 1) and float(jnp.abs(s).max()) <= task.context_range
    ps = task.simulate(jnp.array([0.1]), jnp.array([0.0, 10.0]))
    gap = jnp.linalg.norm(ps - jnp.array([0.0, task.pole_y]), axis=-1)
    assert float(gap.min()) >= task.pole_radius - 1e-4  # never inside the pole
    assert float(ps[:, 1].max()) < task.pole_y  # bounced back


def test_count_modes():
    low, high = jnp.array([-1.0, -10.0, 0.0]), jnp.array([1.0, 10.0, 15.0])
    ctx = jnp.array([[0.0], [0.05], [0.0], [0.0], [0.9], [0.0]])
    act = jnp.array([[2.6, 9.9], [2.7, 10.0], [-2.6, 9.9], [-2.6, 9.9], [3.0, 3.0], [-9.0, 1.0]])
    rew = jnp.array([-0.1, -0.2, -0.3, -0.1, -0.5, -3.0])
    active = jnp.array([True, True, True, False, True, True])
    # cells: #0 and #1 share one, #2 another, #3 inactive, #4 a third, #5 too poor.
    n = jax.jit(count_modes)(ctx, act, rew, active, low, high)
    assert int(n) == 3
    assert int(count_modes(ctx[:, :0], act, rew, active, low[1:], high[1:])) == 3
    assert int(count_modes(ctx, act, rew - 5.0, active, low, high)) == 0


# --- reaching ---------------------------------------------------------------------

REACH_UPPER = (-0.431, 0.864, 0.617, -0.133, 0.158, 0.55, -0.047, -0.551, 1.06)
REACH_LOWER = (0.492, -0.684, -0.615, 0.13, 0.027, -0.742, -0.039, 0.007, -0.773)


def test_forward_kinematics_against_numpy():
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (20, 3))
    lengths = np.array([1.0, 0.7, 0.4])
    a1, a2, a3 = q[:, 0], q[:, 0] + q[:, 1], q[:, 0] + q[:, 1] + q[:, 2]
    x = lengths[0] * np.cos(a1) + lengths[1] * np.cos(a2) + lengths[2] * np.cos(a3)
    y = lengths[0] * np.sin(a1) + lengths[1] * np.sin(a2) + lengths[2] * np.sin(a3)
    np.testing.assert_allclose(end_effector(q, lengths), np.stack([x, y], -1), atol=1e-5)
    joints = joint_positions(jnp.asarray(q), jnp.asarray(lengths))
    assert joints.shape == (20, 4, 2)
    np.testing.assert_allclose(joints[:, -1], np.stack([x, y], -1), atol=1e-5)
    np.testing.assert_allclose(joints[:, 1, 0], lengths[0] * np.cos(a1), atol=1e-5)


def test_reaching_rewards_via_points():
    task = PlanarReaching()
    state = task.init(KEY)
    for action, path in [(REACH_UPPER, 0), (REACH_LOWER, 1)]:
        q, _ = task.joint_trajectory(jnp.asarray(action))
        ee = end_effector(q, jnp.asarray(task.link_lengths))
        for row, t in enumerate((40, 100)):
            assert float(jnp.linalg.norm(ee[t] - jnp.asarray(VIA_POINTS[row][path]))) < 0.1
        best = _reward(task, action, state=state)
        assert best > -0.1
        # Random perturbations of the action score lower.
        noise = 0.2 * jax.random.normal(KEY, (32, 9))
        perturbed = jax.vmap(lambda a: task.reward(KEY, state, NO_CONTEXT, a, 0))(
            jnp.asarray(action) + noise
        )
        assert float(perturbed.max()) < best
    mean = (np.asarray(REACH_UPPER) + np.asarray(REACH_LOWER)) / 2
    assert _reward(task, mean, state=state) < -10.0
    assert _reward(task, np.zeros(9), state=state) < -10.0


def test_reaching_blocking_starts_at_block_at():
    task = PlanarReaching(block_at=30)
    states = [task.init(k) for k in jax.random.split(KEY, 32)]
    blocked = {int(s["blocked"]) for s in states}
    assert blocked == {0, 1}  # the blocked path is drawn per seed
    upper_blocked = {"blocked": jnp.int32(0)}
    r = [_reward(task, REACH_UPPER, state=upper_blocked, iteration=i) for i in (0, 29, 30, 80)]
    assert r[0] == r[1] == _reward(PlanarReaching(), REACH_UPPER)
    assert r[2] == r[3] < r[1] - 10.0
    # The other path is unaffected.
    r = [_reward(task, REACH_LOWER, state=upper_blocked, iteration=i) for i in (29, 30)]
    assert r[0] == r[1]


# --- every task: jit + vmap -------------------------------------------------------


@pytest.mark.parametrize(
    "name, params",
    [
        ("bimodal", {}),
        ("quadratic", {"action_dim": 2, "context_dim": 1}),
        ("puddle", {}),
        ("tetherball-planar", {}),
        ("reaching", {"block_at": 3}),
    ],
)
def test_tasks_jit_and_vmap(name, params):
    task = registry.make(name, **params)
    assert len(task.action_low) == len(task.action_high) == task.action_dim
    assert len(task.context_low) == len(task.context_high) == task.context_dim
    state = task.init(jax.random.PRNGKey(3))
    keys = jax.random.split(KEY, 4)
    contexts = jax.vmap(task.sample_context, (0, None))(keys, state)
    assert contexts.shape == (4, task.context_dim)
    low, high = jnp.asarray(task.action_low), jnp.asarray(task.action_high)
    actions = low + (high - low) * jax.random.uniform(KEY, (4, task.action_dim))
    iters = jnp.array([0, 1, 5, 9], dtype=jnp.int32)
    batched = jax.vmap(jax.jit(task.reward), (0, None, 0, 0, 0))(keys, state, contexts, actions, iters)
    assert batched.shape == (4,) and bool(jnp.all(jnp.isfinite(batched)))
    single = task.reward(keys[2], state, contexts[2], actions[2], iters[2])
    np.testing.assert_allclose(batched[2], single, rtol=1e-4, atol=1e-4)
