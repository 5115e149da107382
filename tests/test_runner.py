"""The batched runner: a seed's learning curve is a function of the seed and its
hyperparameters only, and failures name the sweep point, seed and iteration.

Chunking and interrupt-and-resume reproduce a run bit for bit. The (sweep point,
seed) pairs run in fixed-width blocks of one compiled program, so neighbours in
the batch (other seeds, other sweep points, the position in the batch) change
nothing either: bit-identical in all three settings, at the default block width
(1 on the CPU) and at a width that puts several pairs in one vmapped block.
"""

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_envs.bandit import QuadraticBandit
from hireps_jax import hireps
from hireps_jax.experiment import build, config, runner

NAN_FROM = 1000  # the determinism runs stay far below it
ITERATIONS = 12


@dataclasses.dataclass(frozen=True)
class FlakyQuadratic(QuadraticBandit):
    """The quadratic bandit, except that from iteration NAN_FROM on the reward
    is NaN for the seeds whose task state (one uniform draw per seed) exceeds 1/2."""

    def init(self, key):
        return jax.random.uniform(key)

    def reward(self, key, task_state, context, action, iteration):
        r = super().reward(key, task_state, context, action, iteration)
        return jnp.where((iteration >= NAN_FROM) & (task_state > 0.5), jnp.nan, r)


TASK = FlakyQuadratic(action_dim=1)
# reuse = 2: the sample buffer outlives an iteration, so resuming must carry it
LEARNER = hireps.reps(1, samples_per_iteration=10, reuse=2, solver="optax", init_mean=(-1.0,))
EXP = runner.Experiment(TASK, LEARNER, LEARNER.samples_per_iteration, eval_contexts=4)
EPSILONS = (0.5, 1.0)


def hp(eps):
    return {**LEARNER.hyperparameters(), "epsilon": eps}


def flagged(seed):
    return float(EXP.init(seed, {k: jnp.float32(v) for k, v in hp(1.0).items()}).task) > 0.5


def _pick_seeds():
    """Three seeds of which only the middle one turns NaN from NAN_FROM on."""
    ok, bad = [], []
    for seed in range(100):
        (bad if flagged(seed) else ok).append(seed)
        if len(ok) >= 2 and bad:
            return np.array([ok[0], bad[0], ok[1]])
    raise AssertionError("no suitable seeds")


@pytest.fixture(scope="module")
def seeds():
    return _pick_seeds()


@pytest.fixture(scope="module")
def alone(seeds):
    """run() of one seed and one sweep point, memoised by (seed, epsilon, chunk)."""
    memo = {}

    def get(seed, eps, chunk=3):
        if (seed, eps, chunk) not in memo:
            memo[seed, eps, chunk] = runner.run(EXP, [seed], hp(eps), ITERATIONS, chunk=chunk)
        return memo[seed, eps, chunk]

    return get


@pytest.fixture(scope="module")
def batch(seeds):
    """All seeds × both sweep points in one run."""
    return runner.run(EXP, seeds, hp(np.array(EPSILONS)), ITERATIONS, chunk=3)


def assert_same(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].shape == b[key].shape, key
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def metrics_at(metrics, p, s):
    return {k: v[p : p + 1, s : s + 1] for k, v in metrics.items()}


def carry_at(carry, p, s):
    return jax.tree.map(lambda x: np.asarray(x)[p : p + 1, s : s + 1], carry)


def test_learning_happens(alone, seeds):
    """Guard against a vacuous comparison: the runs learn and the solver converges."""
    metrics, _ = alone(int(seeds[0]), 1.0)
    assert metrics["reward"].shape == (1, 1, ITERATIONS)
    assert np.all(metrics["converged"])
    assert np.mean(metrics["reward"][0, 0, -3:]) > np.mean(metrics["reward"][0, 0, :3])
    assert len(np.unique(metrics["eta"])) == ITERATIONS


def test_chunk_size_does_not_change_a_seed(alone, seeds):
    seed = int(seeds[1])
    m3, c3 = alone(seed, 1.0, chunk=3)
    m10, c10 = alone(seed, 1.0, chunk=10)  # chunks of 10 and 2
    assert_same(m3, m10)
    jax.tree.map(np.testing.assert_array_equal, c3, c10)


def test_interrupt_and_resume_equals_uninterrupted(alone, seeds):
    seed = int(seeds[1])
    first, carry = runner.run(EXP, [seed], hp(1.0), 6, chunk=3)
    rest, carry = runner.run(EXP, [seed], hp(1.0), ITERATIONS, chunk=3, carry=carry, start=6)
    resumed = {k: np.concatenate([first[k], rest[k]], axis=2) for k in first}
    for chunk in (3, 10):
        metrics, final = alone(seed, 1.0, chunk=chunk)
        assert_same(resumed, metrics)
        jax.tree.map(np.testing.assert_array_equal, carry, final)


def test_seeds_and_sweep_points_beside_do_not_change_a_seed(alone, seeds, batch):
    """Every (sweep point, seed) of a 2 × 3 batch equals that seed run alone at that
    point, bit for bit: neither the other seeds nor the other hyperparameter values
    leak into it."""
    metrics, carry = batch
    assert metrics["reward"].shape == (len(EPSILONS), len(seeds), ITERATIONS)
    for p, eps in enumerate(EPSILONS):
        for s, seed in enumerate(seeds):
            ref, ref_carry = alone(int(seed), eps)
            assert_same(metrics_at(metrics, p, s), ref)
            jax.tree.map(np.testing.assert_array_equal, carry_at(carry, p, s), ref_carry)
    # the sweep points share the seeds' random streams, yet learn differently
    assert not np.allclose(metrics["eta"][0], metrics["eta"][1], rtol=1e-2)
    assert np.all(metrics["kl"][0] <= EPSILONS[0] + 1e-3) and np.all(metrics["kl"][1] <= EPSILONS[1] + 1e-3)
    # and the seeds differ from each other
    assert not np.allclose(metrics["reward"][:, 0], metrics["reward"][:, 2], rtol=1e-2)


SETTINGS = {
    "episodic": dict(
        samples_per_iteration=12, task={"name": "quadratic", "action_dim": 2, "context_dim": 1},
        algorithm={"name": "hireps", "options": 2, "value_features": [{"type": "linear"}]},
    ),
    "sequencing": dict(
        setting="sequencing", samples_per_iteration=10, eval_contexts=2,
        task={"name": "viapoint-seq"},
        algorithm={"name": "hireps", "options": 2, "value_features": [{"type": "squared"}],
                   "solver_maxiter": 100},
    ),
    "infinite": dict(
        setting="infinite", samples_per_iteration=3, eval_contexts=2, task={"name": "pendulum"},
        algorithm={"name": "hireps", "options": 2, "max_steps": 15, "solver_maxiter": 100,
                   "value_features": [{"type": "fourier", "order": 2, "low": [-3.1416, -12.0],
                                       "high": [3.1416, 12.0]}]},
    ),
}


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("block", [None, 4])
def test_batch_composition_does_not_change_a_seed(setting, block):
    """Seed 5 alone equals seed 5 at position 0 and at position 7 of a 10-seed batch,
    bit for bit (block None: the default width; 4: several seeds per vmapped block,
    position 7 the last of its block, position 0 the first)."""
    cfg = config.validate({"name": setting, "iterations": 3, "chunk": 2,
                           "hyperparameters": {"init_mean_std": 0.5}, **SETTINGS[setting]})
    exp = build.experiment(cfg)
    hp = build.hyperparameters(cfg, exp.learner)
    first = np.array([5, 0, 1, 2, 3, 4, 6, 7, 8, 9])
    seventh = np.array([0, 1, 2, 3, 4, 6, 7, 5, 8, 9])
    lone, lone_carry = runner.run(exp, [5], hp, 3, chunk=2, block=block)
    assert np.all(np.isfinite(lone["reward"])) and lone["reward"].shape == (1, 1, 3)
    for order, pos in ((first, 0), (seventh, 7)):
        metrics, carry = runner.run(exp, order, hp, 3, chunk=2, block=block)
        assert_same(metrics_at(metrics, 0, pos), lone)
        jax.tree.map(np.testing.assert_array_equal, carry_at(carry, 0, pos), lone_carry)
        # a different seed beside it really is different
        assert not np.array_equal(metrics["reward"][0, pos], metrics["reward"][0, (pos + 1) % 10])


def test_episodic_actions_are_clipped_to_the_box():
    """With reward sum(a) on the box [-1, 1]², learning pushes the sampled actions out
    of the box, but the task only ever sees clipped ones: its reward never exceeds 2,
    the clipped fraction is reported, and the learner keeps the unclipped samples."""

    @dataclasses.dataclass(frozen=True)
    class Linear(QuadraticBandit):
        action_low = property(lambda self: (-1.0,) * self.action_dim)
        action_high = property(lambda self: (1.0,) * self.action_dim)

        def reward(self, key, task_state, context, action, iteration):
            return jnp.sum(action)

    task = Linear(action_dim=2)
    learner = hireps.reps(2, samples_per_iteration=10, init_mean=(0.0, 0.0))
    exp = runner.Experiment(task, learner, 10)
    metrics, carry = runner.run(exp, [0], {**learner.hyperparameters(), "init_std": 1.0}, 15)
    assert np.all(metrics["reward"] <= 2.0 + 1e-6) and np.all(metrics["reward_eval"] <= 2.0 + 1e-6)
    assert metrics["clipped"].shape == (1, 1, 15)
    assert 0.0 < metrics["clipped"][0, 0, 0] < 1.0 and metrics["clipped"][0, 0, -1] > 0.9
    mean = np.asarray(carry.learner.policy.mean).reshape(-1)
    assert np.all(mean > 1.0), mean  # the learner's own (unclipped) mean left the box
    assert metrics["reward_eval"][0, 0, -1] == pytest.approx(2.0)


def test_a_task_whose_actions_are_mostly_outside_the_default_box_warns():
    """A custom task on TaskBase's default box [-1, 1] whose optimum lies at 3: most
    sampled actions are clipped, and `run` says so (ClippingWarning), naming the task and
    the fix. The same task with that box set on purpose (its own action_low/action_high,
    as the torque-limited pendulum has) clips as much and is not warned of."""
    import warnings

    @dataclasses.dataclass(frozen=True)
    class Far(runner.EpisodicTask):
        action_dim: int = 2

        def reward(self, key, task_state, context, action, iteration):
            return -jnp.sum((action - 3.0) ** 2)

    @dataclasses.dataclass(frozen=True)
    class Limited(Far):
        action_low = property(lambda self: (-1.0,) * self.action_dim)
        action_high = property(lambda self: (1.0,) * self.action_dim)

    learner = hireps.reps(2, samples_per_iteration=10, init_mean=(1.0, 1.0))
    hp = {**learner.hyperparameters(), "init_std": 1.0}
    with pytest.warns(runner.ClippingWarning) as caught:
        metrics, _ = runner.run(runner.Experiment(Far(), learner, 10), [0, 1], hp, 6)
    assert metrics["clipped"].mean() > 0.5
    (message,) = [str(w.message) for w in caught if w.category is runner.ClippingWarning]
    assert "task 'Far'" in message and "[-1, 1]" in message and "action_low/action_high" in message
    with warnings.catch_warnings():
        warnings.simplefilter("error", runner.ClippingWarning)
        limited, _ = runner.run(runner.Experiment(Limited(), learner, 10), [0, 1], hp, 6)
    np.testing.assert_array_equal(limited["clipped"], metrics["clipped"])


def test_nan_reward_raises_task_error_naming_task_seed_iteration_and_sample(seeds, batch):
    _, carry = batch  # resume the batch just before the task turns NaN for seeds[1]
    with pytest.raises(runner.TaskError) as err:
        runner.run(EXP, seeds, hp(np.array(EPSILONS)), NAN_FROM + 2, chunk=3, carry=carry,
                   start=NAN_FROM - 1, labels=["eps=0.5", "eps=1.0"])
    msg = str(err.value)
    assert f"seed {int(seeds[1])}," in msg
    assert f"iteration {NAN_FROM}:" in msg  # the chunk started at NAN_FROM - 1
    assert "'eps=0.5'" in msg and "task FlakyQuadratic returned a non-finite reward (sample 0)" in msg
    assert "dual solver" not in msg
    assert flagged(int(seeds[1])) and not flagged(int(seeds[0])) and not flagged(int(seeds[2]))


def device_case(case):
    """(experiment, seeds, hp, iterations, chunk) of a multi-device comparison."""
    if case == "quadratic":
        return EXP, range(5), hp(np.array(EPSILONS)), 6, 4
    from hireps_jax.experiment import build, config

    cfg = config.variants(config.load(Path(__file__).parents[1] / "configs" / "puddle.toml"))["REPS"]
    exp = build.experiment(cfg)
    return exp, range(20), build.hyperparameters(cfg, exp.learner), 3, 3


@pytest.mark.parametrize("devices, case", [(2, "quadratic"), pytest.param(4, "quadratic", marks=pytest.mark.slow),
                                           (2, "puddle REPS")])
def test_several_devices_give_the_numbers_of_one(tmp_path, devices, case):
    """Blocks dealt out to several (CPU host) devices run the program of one device:
    the metrics are bit-identical to a one-device run (the quadratic task with 5
    seeds × 2 sweep points; the puddle world's REPS, 20 seeds, where a shard_map over
    a device mesh differed from one device in the last bit of 4 of 60 values)."""
    import subprocess
    import sys

    code = f"""
import os
os.environ["XLA_FLAGS"] += " --xla_force_host_platform_device_count={devices}"
import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})
import jax, numpy as np
assert jax.local_device_count() == {devices}
import test_runner as t
exp, seeds, hp, iterations, chunk = t.device_case({case!r})
m, _ = t.runner.run(exp, seeds, hp, iterations, chunk=chunk, block=1)
np.savez({str(tmp_path / "several.npz")!r}, **m)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "XLA_FLAGS": os.environ.get("XLA_FLAGS", "")})
    assert proc.returncode == 0, proc.stderr
    exp, seeds, hps, iterations, chunk = device_case(case)
    one, _ = runner.run(exp, seeds, hps, iterations, chunk=chunk, block=1)
    with np.load(tmp_path / "several.npz") as several:
        assert set(several.files) == set(one)
        for key in one:
            np.testing.assert_array_equal(several[key], one[key], err_msg=key)
