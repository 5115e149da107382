"""Brax PPO on the pendulum swing-up step task: a flat deep-RL reference for HiREPS.

The task is `envs.pendulum.Pendulum` (fields via --task-param) behind `BraxStepTaskEnv` (one PPO step = one
decision: a desired angle tracked by the PD controller for d control steps of
the 100 Hz inner loop; PPO's tanh-squashed action in [-1, 1] is mapped affinely
onto the task's angle range). Episodes start hanging down and last
--episode-seconds of simulated time (3 s: 60 decisions at d = 5; the thesis'
swing-up takes about 1.5 s), cut by Brax's EpisodeWrapper. The record
(--out, written atomically after every evaluation) holds, per evaluation, the
environment steps so far as decisions (`env_steps`) and as control steps
(`control_steps` = decisions × d), the mean evaluation return of
`num_eval_envs` deterministic episodes, and the wall time; plus the
hyperparameters and package versions. `--target R` prints the first env step
count at which the evaluation return reached R.

PPO hyperparameters (defaults; `--quick` shrinks the budget only):
  num_envs 64, unroll_length 16, batch_size 64, num_minibatches 4 (4096
  decisions per training step), num_updates_per_batch 4, learning_rate 3e-4,
  entropy_cost 1e-3, discounting 0.98 (horizon ~50 decisions = 2.5 s at d = 5),
  gae_lambda 0.95, clipping_epsilon 0.2, reward_scaling 1e-3 (rewards per
  decision lie in about [-1100, 500]), normalize_observations, max_grad_norm 1.0, policy MLP
  (64, 64), value MLP (128, 128), swish, tanh-normal policy; 20 evaluations of
  64 deterministic episodes over 2M decisions (about 2.5 min on 2 CPU cores;
  `--quick`: 40k decisions, 5 evaluations, about 1 min, mostly compilation).

    .venv/bin/python scripts/ppo_pendulum.py --quick --out /tmp/ppo_quick.json
    .venv/bin/python scripts/ppo_pendulum.py --out results/ppo_pendulum.json --target 15000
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
import numpy as np  # noqa: E402
from brax.training.agents.ppo import networks as ppo_networks  # noqa: E402
from brax.training.agents.ppo import train as ppo  # noqa: E402

from envs.pendulum import Pendulum  # noqa: E402
from hireps_jax.experiment import store  # noqa: E402
from hireps_jax.interfaces.brax_env import BraxStepTaskEnv  # noqa: E402

VERSIONS = ("brax", "flax", "optax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")

FULL = dict(num_timesteps=2_000_000, num_evals=20)
QUICK = dict(num_timesteps=40_000, num_evals=5)
PPO = dict(
    num_envs=64,
    unroll_length=16,
    batch_size=64,
    num_minibatches=4,
    num_updates_per_batch=4,
    learning_rate=3e-4,
    entropy_cost=1e-3,
    discounting=0.98,
    gae_lambda=0.95,
    clipping_epsilon=0.2,
    reward_scaling=1e-3,
    normalize_observations=True,
    max_grad_norm=1.0,
    num_eval_envs=64,
    deterministic_eval=True,
)
NETWORK = dict(policy_hidden_layer_sizes=(64, 64), value_hidden_layer_sizes=(128, 128))


def make_task(items: list[str]) -> Pendulum:
    """`Pendulum` from KEY=VALUE strings (values parsed as JSON, else kept as text)."""
    allowed = {f.name for f in dataclasses.fields(Pendulum) if f.init}
    params = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in allowed:
            raise SystemExit(
                f"--task-param {item!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(allowed))}"
            )
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value
    return Pendulum(**params)


def versions() -> dict:
    out = {}
    for name in VERSIONS:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def steps_to_target(env_steps, returns, target):
    for steps, ret in zip(env_steps, returns):
        if ret >= target:
            return steps
    return None


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="JSON record (written atomically)")
    p.add_argument("--target", type=float, default=None, help="evaluation return to reach")
    p.add_argument("--quick", action="store_true", help="~1 minute smoke run (40k decisions)")
    p.add_argument("--timesteps", type=int, default=None, help="decisions to train for")
    p.add_argument("--evals", type=int, default=None, help="number of evaluations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episode-seconds", type=float, default=3.0,
                   help="episode length in simulated seconds (default 3 s: 60 decisions at d = 5)")
    p.add_argument("--decisions", type=int, default=None,
                   help="decisions per episode (overrides --episode-seconds)")
    p.add_argument("--task-param", action="append", default=[], metavar="KEY=VALUE",
                   help="pendulum parameter (JSON value), e.g. --task-param d=5")
    args = p.parse_args(argv)

    task = make_task(args.task_param)
    d = int(task.d)
    seconds = args.episode_seconds
    decisions = args.decisions or max(1, round(seconds / (d * task.control_dt)))
    if decisions < 2:
        raise SystemExit(f"--decisions must be >= 2, got {decisions}")

    budget = dict(QUICK if args.quick else FULL)
    if args.timesteps is not None:
        budget["num_timesteps"] = args.timesteps
    if args.evals is not None:
        budget["num_evals"] = args.evals
    hp = {**PPO, **budget, **{k: list(v) for k, v in NETWORK.items()},
          "episode_length": decisions, "seed": args.seed, "action_repeat": 1}

    record = {
        "task": "pendulum",
        "task_params": {f.name: getattr(task, f.name) for f in dataclasses.fields(task) if f.init},
        "algorithm": "brax.training.agents.ppo",
        "decisions_per_episode": decisions,
        "control_steps_per_decision": d,
        "control_hz": 1.0 / task.control_dt,
        "episode_seconds": decisions * d * task.control_dt,
        "action_mapping": "a = low + (u + 1) / 2 * (high - low), u in [-1, 1]",
        "action_low": list(task.action_low),
        "action_high": list(task.action_high),
        "env_steps": [],
        "control_steps": [],
        "eval_return": [],
        "eval_return_std": [],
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
    t0 = time.perf_counter()

    def progress(num_steps, metrics):
        ret = float(metrics["eval/episode_reward"])
        record["env_steps"].append(int(num_steps))
        record["control_steps"].append(int(num_steps) * d)
        record["eval_return"].append(ret)
        record["eval_return_std"].append(float(metrics.get("eval/episode_reward_std", np.nan)))
        record["eval_wall_time_s"].append(time.perf_counter() - t0)
        store.write_json(args.out, record)
        print(f"  {int(num_steps):>9d} decisions  {int(num_steps) * d:>10d} control steps  "
              f"eval return {ret:10.2f}  ({time.perf_counter() - t0:6.1f} s)", flush=True)

    environment = BraxStepTaskEnv(task, episode_length=decisions)
    print(f"PPO on pendulum: {decisions} decisions/episode, d = {d} control steps/decision, "
          f"{budget['num_timesteps']} decisions, {budget['num_evals']} evals", flush=True)
    ppo.train(
        environment=environment,
        num_timesteps=budget["num_timesteps"],
        num_evals=budget["num_evals"],
        episode_length=decisions,
        action_repeat=1,
        seed=args.seed,
        network_factory=functools.partial(ppo_networks.make_ppo_networks, **NETWORK),
        progress_fn=progress,
        **PPO,
    )
    record["wall_time_s"] = time.perf_counter() - t0
    record["complete"] = True
    if args.target is not None:
        hit = steps_to_target(record["env_steps"], record["eval_return"], args.target)
        record["env_steps_to_target"] = hit
        record["control_steps_to_target"] = None if hit is None else hit * d
    store.write_json(args.out, record)

    best = max(record["eval_return"])
    print(f"wall time {record['wall_time_s']:.1f} s, best eval return {best:.2f}, "
          f"final {record['eval_return'][-1]:.2f}; record: {args.out}")
    if args.target is not None:
        hit = record["env_steps_to_target"]
        if hit is None:
            print(f"target return {args.target:g} not reached within "
                  f"{record['env_steps'][-1]} decisions")
        else:
            print(f"target return {args.target:g} reached after {hit} decisions "
                  f"({hit * d} control steps)")
    return record


if __name__ == "__main__":
    main()
