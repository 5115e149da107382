"""Gymnasium and Brax adapters of step tasks.

The adapters are checked on a damped double integrator with process noise,
an asymmetric action box and a terminal reward (so seeding, the action
mapping and the final reward all show up in the numbers), and on every step
task in the `envs` registry through its "hireps/<Name>-v0" Gymnasium id.
"""

import dataclasses
import warnings

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from hireps_jax import registry
from hireps_jax.interfaces import gym_env
from hireps_jax.interfaces.brax_env import BraxStepTaskEnv
from hireps_jax.interfaces.gym_env import PhysicsError, StepTaskEnv, StepTaskVectorEnv
from hireps_jax.step_task import StepTask


@dataclasses.dataclass(frozen=True)
class DoubleIntegrator(StepTask):
    """Damped double integrator driven to a per-seed target; a decision is a force
    held for `substeps` Euler steps, plus Gaussian noise on the velocity."""

    state_dim: int = 2
    action_dim: int = 1
    n_stages: int = 4
    substeps: int = 10
    dt: float = 0.02
    damping: float = 0.5
    noise: float = 0.05
    explode_at: int = -1  # decision (1-based) whose state turns NaN; -1: never

    @property
    def action_low(self):
        return (-2.0,)

    @property
    def action_high(self):
        return (3.0,)

    @property
    def state_low(self):
        return (-2.0, -2.0)

    @property
    def state_high(self):
        return (2.0, 2.0)

    def init(self, key):
        return jax.random.uniform(key, (), minval=-0.5, maxval=0.5)  # target position

    def reset(self, key, task_state):
        return {"q": jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0), "t": jnp.int32(0)}

    def observe(self, task_state, env):
        return env["q"] - jnp.stack([task_state, 0.0])

    def step(self, key, task_state, env, action):
        def euler(_, q):
            return q + self.dt * jnp.stack([q[1], action[0] - self.damping * q[1]])

        q = jax.lax.fori_loop(0, self.substeps, euler, env["q"])
        q = q + jnp.stack([0.0, self.noise * jax.random.normal(key)])
        t = env["t"] + 1
        q = jnp.where(t == self.explode_at, jnp.nan, q)
        reward = -((q[0] - task_state) ** 2) - 0.01 * action[0] ** 2
        return {"q": q, "t": t}, reward

    def final_reward(self, task_state, env):
        return -10.0 * (env["q"][0] - task_state) ** 2


TASK = DoubleIntegrator()


def _manual_episode(task, seed, actions):
    """The documented seeding contract, written out: PRNGKey(seed) -> (init key,
    chain); every reset and step takes the next key of the chain."""
    k_task, key = jax.random.split(jax.random.PRNGKey(seed))
    ts = task.init(k_task)
    key, k = jax.random.split(key)
    env = task.reset(k, ts)
    obs, rewards = [np.asarray(task.observe(ts, env))], []
    for a in actions:
        key, k = jax.random.split(key)
        env, r = task.step(k, ts, env, task.clip(jnp.asarray(a, jnp.float32)))
        rewards.append(float(r))
        obs.append(np.asarray(task.observe(ts, env)))
    rewards[-1] += float(task.final_reward(ts, env))
    return np.stack(obs), np.asarray(rewards)


# --- gymnasium: single env ------------------------------------------------------------


def test_check_env_passes_on_a_step_task():
    env = StepTaskEnv(TASK)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded observation Box, asymmetric action Box
        check_env(env)
    assert env.observation_space.shape == (2,) and np.all(np.isinf(env.observation_space.low))
    np.testing.assert_array_equal(env.action_space.low, [-2.0])
    np.testing.assert_array_equal(env.action_space.high, [3.0])
    np.testing.assert_array_equal(env.state_high, [2.0, 2.0])


def test_episode_follows_the_seed_contract_and_truncates_with_final_reward():
    env = StepTaskEnv(TASK)
    actions = [[0.5], [-1.0], [2.5], [1.0]]
    obs0, info = env.reset(seed=7)
    assert info == {"decision": 0}
    obs, rewards, truncs = [obs0], [], []
    for i, a in enumerate(actions):
        o, r, term, trunc, info = env.step(np.asarray(a, np.float32))
        assert term is False and info["decision"] == i + 1
        obs.append(o), rewards.append(r), truncs.append(trunc)
    assert truncs == [False, False, False, True]
    assert info["final_reward"] < 0.0
    want_obs, want_rewards = _manual_episode(TASK, 7, actions)
    np.testing.assert_allclose(np.stack(obs), want_obs, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(rewards, want_rewards, rtol=1e-6, atol=1e-6)
    # the task state (target) is per seed: another seed, another target and start
    other, _ = env.reset(seed=8)
    assert not np.allclose(other, obs0)
    again, _ = env.reset(seed=7)
    np.testing.assert_array_equal(again, obs0)


def test_out_of_box_actions_are_clipped_and_flagged():
    env = StepTaskEnv(TASK, max_steps=3)
    env.reset(seed=1)
    o_far, r_far, *_, info_far = env.step(np.array([50.0], np.float32))
    env.reset(seed=1)
    o_edge, r_edge, *_, info_edge = env.step(np.array([3.0], np.float32))
    np.testing.assert_array_equal(o_far, o_edge)
    assert r_far == r_edge
    assert info_far["action_clipped"] and not info_edge["action_clipped"]


def test_bad_input_errors_name_the_field():
    env = StepTaskEnv(TASK)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(1,\)"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"x0": 1.0})
    with pytest.raises(ValueError, match="max_steps"):
        StepTaskEnv(TASK, max_steps=0)
    with pytest.raises(ValueError, match="state_dim"):
        StepTaskEnv(dataclasses.replace(TASK, state_dim=3))


def test_non_finite_physics_raises_naming_the_decision():
    env = StepTaskEnv(dataclasses.replace(TASK, explode_at=3), max_steps=10)
    env.reset(seed=5)
    env.step(np.zeros(1, np.float32))
    env.step(np.zeros(1, np.float32))
    with pytest.raises(PhysicsError, match=r"decision 3 .*seed 5"):
        env.step(np.zeros(1, np.float32))
    with pytest.raises(RuntimeError, match="reset"):  # the broken episode cannot go on
        env.step(np.zeros(1, np.float32))


# --- gymnasium: vector env -----------------------------------------------------------


def test_vector_env_equals_single_envs_through_autoreset():
    n, steps = 3, 10  # 4-decision episodes: two NEXT_STEP autoresets per sub-env
    vec = StepTaskVectorEnv(TASK, n)
    ref = SyncVectorEnv([lambda: StepTaskEnv(TASK) for _ in range(n)], autoreset_mode=AutoresetMode.NEXT_STEP)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.observation_space == ref.observation_space and vec.action_space == ref.action_space
    rng = np.random.default_rng(0)
    obs_v, _ = vec.reset(seed=11)
    obs_r, _ = ref.reset(seed=11)
    np.testing.assert_allclose(obs_v, obs_r, rtol=1e-6, atol=1e-6)
    n_trunc = 0
    for _ in range(steps):
        a = rng.uniform(-3.0, 4.0, size=(n, 1)).astype(np.float32)
        out_v, out_r = vec.step(a), ref.step(a)
        for x, y in zip(out_v[:4], out_r[:4]):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(out_v[4]["decision"], out_r[4]["decision"])
        n_trunc += int(out_v[3].sum())
    assert n_trunc == 2 * n
    assert vec._step._cache_size() == 1  # one jitted program for all batch steps


def test_vector_env_seed_list_and_errors():
    vec = StepTaskVectorEnv(TASK, 2)
    obs, _ = vec.reset(seed=[4, 9])
    single = StepTaskEnv(TASK)
    np.testing.assert_allclose(obs[1], single.reset(seed=9)[0], rtol=1e-6)
    with pytest.raises(ValueError, match=r"seed\[1\] must be an integer in \[0, 2\*\*32\)"):
        vec.reset(seed=[1, -3])
    with pytest.raises(ValueError, match="num_envs=2"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 1\)"):
        vec.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="num_envs"):
        StepTaskVectorEnv(TASK, 0)
    bad = StepTaskVectorEnv(dataclasses.replace(TASK, explode_at=2), 2)
    bad.reset(seed=0)
    bad.step(np.zeros((2, 1), np.float32))
    with pytest.raises(PhysicsError, match=r"sub-environments \[0, 1\].*decision \[2, 2\]"):
        bad.step(np.zeros((2, 1), np.float32))


# --- gymnasium: registered step tasks ---------------------------------------------------


def test_gym_ids():
    assert gym_env.gym_id("pendulum") == "hireps/Pendulum-v0"
    assert gym_env.gym_id("ball-beam") == "hireps/BallBeam-v0"


_EXPECTED = ("pendulum", "ball-beam", "hockey")


@pytest.mark.parametrize("name", sorted(set(_EXPECTED) | set(gym_env.step_task_names())))
def test_registered_step_tasks_pass_check_env(name):
    if name not in registry.list_tasks():
        pytest.skip(f"step task {name!r} is not in the envs registry yet")
    env_id = gym_env.gym_id(name)
    assert env_id in gym_env.register_gymnasium_envs()
    env = gymnasium.make(env_id)
    assert isinstance(env.unwrapped, StepTaskEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    vec = gymnasium.make_vec(env_id, num_envs=2)
    assert isinstance(vec, StepTaskVectorEnv)
    obs, _ = vec.reset(seed=3)
    np.testing.assert_allclose(obs[1], env.unwrapped.reset(seed=4)[0], rtol=1e-5, atol=1e-6)


# --- brax -------------------------------------------------------------------------------


def test_brax_env_under_training_wrappers_matches_task_rewards():
    n, horizon = 4, TASK.n_stages
    benv = BraxStepTaskEnv(TASK, episode_length=horizon)
    wrapped = brax_training.wrap(benv, episode_length=horizon)
    reset = jax.jit(wrapped.reset)
    step = jax.jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), n))
    assert state.obs.shape == (n, benv.observation_size) and benv.action_size == 1
    first_obs = np.asarray(state.obs)
    ts = state.info["task_state"]
    env = state.pipeline_state["env"]
    rng = state.info["rng"]
    u = jnp.linspace(-1.0, 1.0, n)[:, None]  # -1 -> low (-2), 1 -> high (3)
    task_step = jax.vmap(TASK.step)
    for k in range(horizon):
        keys = jax.vmap(jax.random.split)(rng)
        rng, key = keys[:, 0], keys[:, 1]
        a = -2.0 + 0.5 * (u + 1.0) * 5.0
        env, want = task_step(key, ts, env, a)
        if k == horizon - 1:
            want = want + jax.vmap(TASK.final_reward)(ts, env)
        state = step(state, u)
        np.testing.assert_allclose(state.reward, want, rtol=1e-5, atol=1e-6)
        assert np.all(np.asarray(state.done) == (k == horizon - 1))
    np.testing.assert_allclose(state.info["truncation"], np.ones(n))
    np.testing.assert_array_equal(state.obs, first_obs)  # AutoResetWrapper restarted the episode
    np.testing.assert_allclose(state.info["episode_metrics"]["final_reward"], jax.vmap(TASK.final_reward)(ts, env), rtol=1e-5)


def test_brax_action_mapping_and_physics_failure():
    benv = BraxStepTaskEnv(TASK)
    np.testing.assert_allclose(benv.task_action(jnp.array([-1.0])), [-2.0])
    np.testing.assert_allclose(benv.task_action(jnp.array([0.0])), [0.5])
    np.testing.assert_allclose(benv.task_action(jnp.array([7.0])), [3.0])
    bad = BraxStepTaskEnv(dataclasses.replace(TASK, explode_at=1))
    state = jax.jit(bad.step)(bad.reset(jax.random.PRNGKey(0)), jnp.zeros(1))
    assert float(state.done) == 1.0 and float(state.metrics["physics_failure"]) == 1.0
    assert np.all(np.isfinite(state.obs)) and float(state.reward) == 0.0
    with pytest.raises(ValueError, match="episode_length"):
        BraxStepTaskEnv(TASK, episode_length=0)


def test_brax_observation_fn_maps_every_observation():
    def fn(o):
        return jnp.stack([jnp.cos(o[0]), jnp.sin(o[0]), o[1]])

    plain, mapped = BraxStepTaskEnv(TASK), BraxStepTaskEnv(TASK, observation_fn=fn)
    assert plain.observation_size == 2 and mapped.observation_size == 3
    s_plain, s_mapped = plain.reset(jax.random.PRNGKey(3)), mapped.reset(jax.random.PRNGKey(3))
    np.testing.assert_allclose(s_mapped.obs, fn(s_plain.obs), rtol=1e-6)
    u = jnp.array([0.3])
    s_plain, s_mapped = jax.jit(plain.step)(s_plain, u), jax.jit(mapped.step)(s_mapped, u)
    np.testing.assert_allclose(s_mapped.obs, fn(s_plain.obs), rtol=1e-6)
    assert float(s_mapped.reward) == float(s_plain.reward)
    bad = BraxStepTaskEnv(dataclasses.replace(TASK, explode_at=1), observation_fn=fn)
    state = jax.jit(bad.step)(bad.reset(jax.random.PRNGKey(0)), jnp.zeros(1))
    assert state.obs.shape == (3,) and float(state.done) == 1.0 and np.all(np.asarray(state.obs) == 0.0)
    with pytest.raises(ValueError, match="vector"):
        BraxStepTaskEnv(TASK, observation_fn=lambda o: jnp.outer(o, o))


# --- outside gymnasium env -> infinite-horizon HiREPS -------------------------------------


def test_gym_adapter_layout_and_kl_bound_on_pendulum_v1():
    from hireps_jax.interfaces.gym_adapter import GymCollector, pendulum_v1_learner

    learner = pendulum_v1_learner(n_options=3, rollouts=8, max_steps=50, fourier_order=2)
    collector = GymCollector(gymnasium.make("Pendulum-v1"), learner, seed=0)
    hp = learner.hyperparameters() | {"epsilon": 0.5}
    state = learner.init(jax.random.PRNGKey(0), {k: jnp.float32(v) for k, v in hp.items()})
    tr, stats = collector.collect(jax.random.PRNGKey(1), state, {k: jnp.float32(v) for k, v in hp.items()})
    mask = np.asarray(tr.mask)
    assert mask.shape == (8, 50) and tr.states.shape == (8, 50, 3) and tr.actions.shape == (8, 50, 1)
    lengths = mask.sum(axis=1)
    assert np.all(lengths >= 1) and stats["decisions"] == lengths.sum()
    assert np.all(mask == (np.arange(50)[None] < lengths[:, None]))  # a prefix per rollout
    np.testing.assert_array_equal(tr.initial_states, tr.states[:, 0])
    for i, n in enumerate(lengths):  # s_{t+1} of a rollout is the successor of s_t
        np.testing.assert_array_equal(tr.next_states[i, : n - 1], tr.states[i, 1:n])
    assert np.all(np.asarray(tr.rewards)[~mask] == 0.0) and np.all(np.asarray(tr.rewards)[mask] <= 0.0)
    # mean rollout length under the 0.02 reset rate: (1 - 0.98^50)/0.02 ≈ 32
    assert 10 < stats["mean_rollout_length"] <= 50

    state, history = collector.train(hp, iterations=3, state=state)
    assert len(history) == 3 and int(state.core.iteration) == 3
    for info in history:
        assert np.isfinite(info["kl"]) and info["kl"] <= hp["epsilon"] + 1e-3
        assert np.isfinite(info["reward_per_decision"])
    with pytest.raises(ValueError, match="state_dim=3"):
        GymCollector(StepTaskEnv(TASK), learner)
