"""Brax PPO on the pendulum swing-up step task: a flat deep-RL reference for HiREPS.

The task is `envs.pendulum.Pendulum` (fields via --task-param) behind
`BraxStepTaskEnv` (one PPO step = one decision: a desired angle tracked by the
PD controller for d control steps of the 100 Hz inner loop; PPO's tanh-squashed
action in [-1, 1] is mapped affinely onto the task's angle range [-π, π]).
Training episodes start hanging down and last --episode-seconds of simulated
time (5 s: 100 decisions at d = 5), cut by Brax's EpisodeWrapper.

Observation (--obs): "trig" (default) gives the policy (cos θ, sin θ, θ̇);
"angle" gives the task's own (wrap(θ), θ̇), whose wrap discontinuity at θ = ±π
is exactly the hanging start state.

Evaluation (the protocol of HiREPS' InfiniteExperiment): at every evaluation
--eval-rollouts deterministic rollouts (the policy's mode) start hanging down
(the task's reset noise) and run --eval-decisions decisions (100 = 5 s) without
resets; `reward_eval` is the mean reward per decision, `reward_eval_end` the
mean over the rollouts' last fifth. The record (--out, written atomically after
every evaluation) holds per evaluation the training environment steps so far as
decisions (`env_steps`) and control steps (`control_steps` = decisions × d;
evaluation rollouts are not counted), `reward_eval`, `reward_eval_end`,
`reward_eval_std` (over rollouts of their mean reward per decision) and the wall
time; plus the hyperparameters and package versions. `--target R` records the
first training decision count with reward_eval >= R.

PPO hyperparameters (defaults; `--set KEY=VALUE` overrides any of them,
`--quick` shrinks the budget only):
  num_envs 256, unroll_length 20, batch_size 256, num_minibatches 8 (40960
  decisions per training step), num_updates_per_batch 4, learning_rate 3e-4,
  entropy_cost 1e-2, discounting 0.99 (horizon ~100 decisions = 5 s),
  gae_lambda 0.95, clipping_epsilon 0.2, reward_scaling 1e-2 (rewards per
  decision lie in about [-1100, 500]), normalize_observations, no gradient
  clipping, policy MLP (64, 64), value MLP (128, 128), swish, tanh-normal
  policy; num_timesteps 3M with 30 evaluations (Brax rounds up to whole
  training steps per evaluation: 3.56M decisions, ~3 min on 2 shared CPU cores).
Chosen from 9 short runs (2.3-2.5M decisions each, seed 0 unless said): with
discounting 0.98, learning_rate 1e-3 and unroll_length 16 PPO does not swing
up (final reward_eval -687 with gradient clipping at 1.0, -746 without: the
greedy local optimum of pulling straight up, a ≈ 0); the settings above with
learning_rate 1e-3 end there too (-757); the settings above swing up on seed 0
(reward_eval >= 0 and reward_eval_end > 400 first after 983k decisions; with
reward_scaling 1e-3 after 1.23M) but not on seed 1 (-830; also not with
reward_scaling 1e-3 or entropy_cost 3e-2); the "angle" observation does not
swing up on seed 0 (-769). Success depends on the seed.

    .venv/bin/python scripts/ppo_pendulum.py --quick --out /tmp/ppo_quick.json
    .venv/bin/python scripts/ppo_pendulum.py --out results/ppo_pendulum.json --target 0
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hireps_jax  # noqa: E402,F401  (sets the XLA flags before jax starts)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from brax.training.agents.ppo import networks as ppo_networks  # noqa: E402
from brax.training.agents.ppo import train as ppo  # noqa: E402

from hireps_envs.pendulum import Pendulum  # noqa: E402
from hireps_jax.experiment import store  # noqa: E402
from hireps_jax.interfaces.brax_env import BraxStepTaskEnv  # noqa: E402

VERSIONS = ("brax", "flax", "optax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")

FULL = dict(num_timesteps=3_000_000, num_evals=30)
QUICK = dict(num_timesteps=100_000, num_evals=4)
PPO = dict(
    num_envs=256,
    unroll_length=20,
    batch_size=256,
    num_minibatches=8,
    num_updates_per_batch=4,
    learning_rate=3e-4,
    entropy_cost=1e-2,
    discounting=0.99,
    gae_lambda=0.95,
    clipping_epsilon=0.2,
    reward_scaling=1e-2,
    normalize_observations=True,
    max_grad_norm=None,
)
NETWORK = dict(policy_hidden_layer_sizes=(64, 64), value_hidden_layer_sizes=(128, 128))


def trig_observation(obs: jax.Array) -> jax.Array:
    """(θ, θ̇) -> (cos θ, sin θ, θ̇)."""
    return jnp.stack([jnp.cos(obs[0]), jnp.sin(obs[0]), obs[1]])


OBSERVATIONS = {"trig": trig_observation, "angle": None}


def make_task(items: list[str]) -> Pendulum:
    """`Pendulum` from KEY=VALUE strings (values parsed as JSON, else kept as text)."""
    allowed = {f.name for f in dataclasses.fields(Pendulum) if f.init}
    return Pendulum(**parse_items(items, allowed, "--task-param"))


def parse_items(items: list[str], allowed: set[str], flag: str) -> dict:
    """KEY=VALUE strings (JSON values, else text) with KEY in `allowed`."""
    params = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in allowed:
            raise SystemExit(f"{flag} {item!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(allowed))}")
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value
    return params


def versions() -> dict:
    out = {}
    for name in VERSIONS:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def first_reach(env_steps, values, target):
    """The first env step count whose value is >= target, or None."""
    for steps, value in zip(env_steps, values):
        if value >= target:
            return steps
    return None


def make_evaluator(env: BraxStepTaskEnv, rollouts: int, decisions: int):
    """evaluate(key, make_policy, params) -> per-decision rewards (rollouts, decisions), ok."""
    cache = {}

    def evaluate(key, make_policy, params):
        if make_policy not in cache:
            def run(key, params):
                policy = make_policy(params, deterministic=True)
                state = jax.vmap(env.reset)(jax.random.split(key, rollouts))

                def step(state, _):
                    action, _ = policy(state.obs, key)
                    state = jax.vmap(env.step)(state, action)
                    return state, (state.reward, state.metrics["physics_failure"])

                _, (rewards, failed) = jax.lax.scan(step, state, None, length=decisions)
                return rewards.T, jnp.all(failed == 0)

            cache[make_policy] = jax.jit(run)
        rewards, ok = cache[make_policy](key, params)
        return np.asarray(rewards), bool(ok)

    return evaluate


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None,
                   help="JSON record, written atomically (default runs/ppo_pendulum_seed<SEED>.json)")
    p.add_argument("--target", type=float, default=None, help="reward_eval (per decision) to reach")
    p.add_argument("--quick", action="store_true", help="smoke run (100k decisions)")
    p.add_argument("--timesteps", type=int, default=None, help="training decisions")
    p.add_argument("--evals", type=int, default=None, help="number of evaluations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--obs", choices=sorted(OBSERVATIONS), default="trig",
                   help="policy observation: trig = (cos θ, sin θ, θ̇), angle = (wrap(θ), θ̇)")
    p.add_argument("--episode-seconds", type=float, default=5.0,
                   help="training episode length in simulated seconds (5 s: 100 decisions at d = 5)")
    p.add_argument("--decisions", type=int, default=None,
                   help="decisions per training episode (overrides --episode-seconds)")
    p.add_argument("--eval-rollouts", type=int, default=10, help="deterministic rollouts per evaluation")
    p.add_argument("--eval-decisions", type=int, default=100, help="decisions per evaluation rollout")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="PPO hyperparameter or network size (JSON value), e.g. --set learning_rate=3e-4")
    p.add_argument("--task-param", action="append", default=[], metavar="KEY=VALUE",
                   help="pendulum parameter (JSON value), e.g. --task-param d=5")
    args = p.parse_args(argv)
    if args.out is None:
        args.out = ROOT / "runs" / f"ppo_pendulum_seed{args.seed}.json"

    task = make_task(args.task_param)
    d = int(task.d)
    decisions = args.decisions or max(1, round(args.episode_seconds / (d * task.control_dt)))
    if decisions < 2:
        raise SystemExit(f"--decisions must be >= 2, got {decisions}")
    if args.eval_rollouts < 1 or args.eval_decisions < 5:
        raise SystemExit("--eval-rollouts must be >= 1 and --eval-decisions >= 5")

    overrides = parse_items(args.overrides, set(PPO) | set(NETWORK), "--set")
    ppo_hp = {**PPO, **{k: v for k, v in overrides.items() if k in PPO}}
    network = {k: tuple(overrides.get(k, v)) for k, v in NETWORK.items()}
    budget = dict(QUICK if args.quick else FULL)
    if args.timesteps is not None:
        budget["num_timesteps"] = args.timesteps
    if args.evals is not None:
        budget["num_evals"] = args.evals
    hp = {**ppo_hp, **budget, **{k: list(v) for k, v in network.items()},
          "episode_length": decisions, "seed": args.seed, "action_repeat": 1, "observation": args.obs}

    end = max(1, args.eval_decisions // 5)
    record = {
        "task": "pendulum",
        "task_params": {f.name: getattr(task, f.name) for f in dataclasses.fields(task) if f.init},
        "algorithm": "brax.training.agents.ppo",
        "observation": args.obs,
        "decisions_per_episode": decisions,
        "control_steps_per_decision": d,
        "control_hz": 1.0 / task.control_dt,
        "episode_seconds": decisions * d * task.control_dt,
        "action_mapping": "a = low + (u + 1) / 2 * (high - low), u in [-1, 1]",
        "action_low": list(task.action_low),
        "action_high": list(task.action_high),
        "evaluation": {
            "rollouts": args.eval_rollouts,
            "decisions": args.eval_decisions,
            "end_decisions": end,
            "policy": "deterministic (mode of the tanh-normal)",
            "start": "hanging down (task reset noise), no resets",
            "counted_in_env_steps": False,
        },
        "env_steps": [],
        "control_steps": [],
        "reward_eval": [],
        "reward_eval_end": [],
        "reward_eval_std": [],
        "physics_ok": [],
        "eval_wall_time_s": [],
        "target": args.target,
        "env_steps_to_target": None,
        "control_steps_to_target": None,
        "wall_time_s": None,
        "hyperparameters": hp,
        "versions": versions(),
        "environment": store.environment_record(),
        "complete": False,
    }
    observation_fn = OBSERVATIONS[args.obs]
    evaluate = make_evaluator(BraxStepTaskEnv(task, observation_fn=observation_fn),
                              args.eval_rollouts, args.eval_decisions)
    eval_key = jax.random.PRNGKey(args.seed + 1_000_003)
    t0 = time.perf_counter()

    def on_params(num_steps, make_policy, params):
        num_steps = int(num_steps)
        if record["env_steps"] and record["env_steps"][-1] == num_steps:
            return
        key = jax.random.fold_in(eval_key, len(record["env_steps"]))
        rewards, ok = evaluate(key, make_policy, params)
        r_eval, r_end = float(rewards.mean()), float(rewards[:, -end:].mean())
        record["env_steps"].append(num_steps)
        record["control_steps"].append(num_steps * d)
        record["reward_eval"].append(r_eval)
        record["reward_eval_end"].append(r_end)
        record["reward_eval_std"].append(float(rewards.mean(axis=1).std()))
        record["physics_ok"].append(ok)
        record["eval_wall_time_s"].append(time.perf_counter() - t0)
        store.write_json(args.out, record)
        print(f"  {num_steps:>9d} decisions  {num_steps * d:>10d} control steps  "
              f"reward_eval {r_eval:8.1f}  end {r_end:8.1f}  ({time.perf_counter() - t0:6.1f} s)", flush=True)

    environment = BraxStepTaskEnv(task, episode_length=decisions, observation_fn=observation_fn)
    print(f"PPO on pendulum ({args.obs} observation): {decisions} decisions/episode, d = {d}, "
          f"{budget['num_timesteps']} decisions, {budget['num_evals']} evals", flush=True)
    ppo.train(
        environment=environment,
        num_timesteps=budget["num_timesteps"],
        num_evals=budget["num_evals"],
        episode_length=decisions,
        action_repeat=1,
        seed=args.seed,
        network_factory=functools.partial(ppo_networks.make_ppo_networks, **network),
        policy_params_fn=on_params,
        run_evals=False,
        **ppo_hp,
    )
    record["wall_time_s"] = time.perf_counter() - t0
    record["complete"] = True
    if args.target is not None:
        hit = first_reach(record["env_steps"], record["reward_eval"], args.target)
        record["env_steps_to_target"] = hit
        record["control_steps_to_target"] = None if hit is None else hit * d
    store.write_json(args.out, record)

    print(f"wall time {record['wall_time_s']:.1f} s; final reward_eval {record['reward_eval'][-1]:.1f}, "
          f"reward_eval_end {record['reward_eval_end'][-1]:.1f} (best {max(record['reward_eval']):.1f}); "
          f"record: {args.out}")
    if args.target is not None:
        hit = record["env_steps_to_target"]
        if hit is None:
            print(f"reward_eval {args.target:g} not reached within {record['env_steps'][-1]} decisions")
        else:
            print(f"reward_eval {args.target:g} reached after {hit} decisions ({hit * d} control steps)")
    return record


if __name__ == "__main__":
    main()
