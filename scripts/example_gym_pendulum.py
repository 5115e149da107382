"""Infinite-horizon HiREPS on Gymnasium's own `Pendulum-v1` (an outside env, CPU loop).

Rollouts come from `gymnasium.make("Pendulum-v1")` stepped in Python by
`hireps_jax.interfaces.gym_adapter.GymCollector`; the policy and the update are
jitted JAX. Each iteration prints the mean reward per decision of its rollouts
(Pendulum-v1 rewards lie in [-16.3, 0]), the KL of the update (bounded by
epsilon), whether the dual dropped its entropy bound (`fb`), the active options
and the time; every `--eval-every` iterations also the mean reward per decision
of the mean policy (most probable option, no exploration) on `--eval-episodes`
full 200-step Pendulum-v1 episodes from fixed reset seeds (the same starts at
every evaluation).

Defaults and why (learner: `pendulum_v1_learner`):
  - value features: 8 × 5 RBFs over (angle on the circle) × (θ̇ ∈ [-8, 8]). The
    former Fourier basis of order 2 on the box [-1, 1]² × [-8, 8] (26
    features) is too smooth for the swing-up value function (cos θ, sin θ only
    cover the unit circle of that square): with it, even with the other
    defaults below, the mean policy only got from -7.0 to -4.7 per decision in
    40 iterations (seed 0; the RBFs: to -0.7); order 4 (124 features) got to
    -1.3 but takes 1.5× as long;
  - 5 linear sub-policies on the raw observation, soft-max gating on constant +
    squared features (§2.9.4); initial option means drawn with std
    `--init-mean-std 1` N m. With the former 0 all options start identical,
    the responsibilities stay uniform (entropy log 5, bound void) and the
    hierarchy is one linear policy in 5 copies, which cannot swing up;
    initial std 1 N m (half the torque limit);
  - 30 rollouts per iteration (~1300 decisions; with 10 the rollout mean
    scattered by ±0.6 from iteration to iteration, more than any trend), each
    ending at a reset with probability 0.02 per decision (horizon ~50
    decisions = 2.5 s) or after 100 decisions (Pendulum-v1's own 200-step
    truncation is never reached); samples of the last 3 iterations reused;
    epsilon 0.5 (1.0 learned slower); relative entropy bound kappa 0.9;
    500 iterations of the dual solver (200 leaves the value function
    under-fitted); 40 iterations.

What you see (measured on a 2-core CPU, default arguments, seeds 0/1/2): the
rollouts' mean reward per decision, mean of the first 5 iterations
-6.41/-6.03/-6.23, of the last 5 -3.26/-3.31/-3.81 (the best deterministic
swing-up scores about -2.5 on such short random-start rollouts, and the
rollouts still explore); the mean policy on the 10 evaluation episodes
-6.30/-6.09/-6.75 at iteration 0, -0.57/-0.63/-2.21 at iteration 39 (-0.6 is
an episode return of about -120: swing-up and balance from every start; an
energy-pumping + LQR controller scores about -0.7; the mean policy jumps
between evaluations, seed 2 was at -0.64 at iteration 30). KL ≈ 0.5 = epsilon
(within 1e-3) at every iteration. A run takes 62-70 s (~1.6 s per iteration,
~40% of it the Python env loop, 72 s for the whole process). The
entropy-bounded dual mostly stops at its iteration limit (the sample-based
model leaves θ ill-conditioned), so most updates print `fb 1`: `dual.solve`
fell back to the KL-bounded dual without the entropy bound. The former
defaults (above, 10 rollouts, 30 iterations) went -6.31 -> -6.39 (first/last
iteration), their mean policy -6.07 -> -6.14 (64 random starts of a numpy
copy of Pendulum-v1).

    .venv/bin/python scripts/example_gym_pendulum.py                  # 40 iterations, ~70 s
    .venv/bin/python scripts/example_gym_pendulum.py --iterations 5 --out /tmp/gym_pendulum.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hireps_jax  # noqa: E402,F401  (sets the XLA flags before jax starts)
import gymnasium  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hireps_jax import compile_cache  # noqa: E402
from hireps_jax.experiment import store  # noqa: E402
from hireps_jax.interfaces.gym_adapter import GymCollector, pendulum_v1_learner  # noqa: E402

EVAL_SEED = 10_000  # reset seeds of the evaluation episodes: EVAL_SEED + episode


class MeanPolicyEval:
    """The mean policy on `episodes` full Pendulum-v1 episodes (fixed reset seeds),
    stepped side by side with one batched policy call per step."""

    def __init__(self, learner, episodes: int):
        self.envs = [gymnasium.make("Pendulum-v1") for _ in range(episodes)]
        self.low, self.high = self.envs[0].action_space.low, self.envs[0].action_space.high
        self.mean_action = jax.jit(learner.mean_action)

    def __call__(self, state) -> float:
        """Mean reward per decision over the episodes."""
        obs = np.stack([env.reset(seed=EVAL_SEED + i)[0] for i, env in enumerate(self.envs)])
        live = np.ones(len(self.envs), bool)
        total, steps = 0.0, 0
        while live.any():
            act = np.clip(np.asarray(self.mean_action(state, jnp.asarray(obs, jnp.float32))),
                          self.low, self.high).astype(np.float32)
            for i, env in enumerate(self.envs):
                if live[i]:
                    obs[i], r, terminated, truncated, _ = env.step(act[i])
                    total, steps = total + float(r), steps + 1
                    live[i] = not (terminated or truncated)
        return total / steps


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=40)
    p.add_argument("--options", type=int, default=5, help="number of sub-policies")
    p.add_argument("--rollouts", type=int, default=30, help="rollouts per iteration")
    p.add_argument("--max-steps", type=int, default=100, help="decisions per rollout at most")
    p.add_argument("--reset-probability", type=float, default=0.02, help="reset per decision")
    p.add_argument("--reuse", type=int, default=3, help="iterations of samples kept")
    p.add_argument("--rbf-angles", type=int, default=8, help="value RBF centres on the circle")
    p.add_argument("--rbf-velocities", type=int, default=5, help="value RBF centres in θ̇")
    p.add_argument("--fourier-order", type=int, default=None,
                   help="use the Fourier value basis of this order instead of the RBFs")
    p.add_argument("--solver-maxiter", type=int, default=500, help="dual solver iterations")
    p.add_argument("--epsilon", type=float, default=0.5, help="KL bound")
    p.add_argument("--kappa", type=float, default=0.9, help="relative entropy bound")
    p.add_argument("--init-std", type=float, default=1.0, help="initial sub-policy std (N m)")
    p.add_argument("--init-mean-std", type=float, default=1.0,
                   help="std of the initial option means (N m); 0 makes all options identical")
    p.add_argument("--eval-every", type=int, default=5,
                   help="evaluate the mean policy every this many iterations (0: never)")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="JSON record of the iterations")
    args = p.parse_args(argv)
    compile_cache.enable()  # reruns with the same shapes load their executables

    learner = pendulum_v1_learner(
        n_options=args.options, rollouts=args.rollouts, max_steps=args.max_steps,
        reuse=args.reuse, fourier_order=args.fourier_order,
        reset_probability=args.reset_probability,
        rbf_grid=(args.rbf_angles, args.rbf_velocities), solver_maxiter=args.solver_maxiter,
    )
    hp = learner.hyperparameters() | {
        "epsilon": args.epsilon, "kappa": args.kappa, "init_std": args.init_std,
        "init_mean_std": args.init_mean_std,
    }
    collector = GymCollector(gymnasium.make("Pendulum-v1"), learner, seed=args.seed)
    evaluate = MeanPolicyEval(learner, args.eval_episodes) if args.eval_every > 0 else None

    t0 = time.perf_counter()
    key = jax.random.PRNGKey(args.seed)
    state, history = None, []
    for it in range(args.iterations):
        key, k = jax.random.split(key)
        state, (stats,) = collector.train(hp, iterations=1, key=k, state=state)
        stats["iteration"] = it
        line = (f"iter {it:3d}  reward/decision {stats['reward_per_decision']:7.3f}  "
                f"kl {stats['kl']:.4f}  fb {int(stats['entropy_fallback'])}  "
                f"options {stats['active_options']}  decisions {stats['decisions']:4d}  "
                f"{stats['wall_s']:5.2f} s")
        if evaluate is not None and (it % args.eval_every == 0 or it == args.iterations - 1):
            stats["mean_policy_reward_per_decision"] = evaluate(state)
            line += f"  mean policy {stats['mean_policy_reward_per_decision']:7.3f}"
        print(line, flush=True)
        history.append(stats)
    wall = time.perf_counter() - t0

    r = np.array([h["reward_per_decision"] for h in history])
    k = min(5, len(r))
    evals = [h["mean_policy_reward_per_decision"] for h in history
             if "mean_policy_reward_per_decision" in h]
    summary = (f"{args.iterations} iterations in {wall:.1f} s; rollout reward/decision, mean of "
               f"the first {k} {r[:k].mean():.3f} -> last {k} {r[-k:].mean():.3f}")
    if evals:
        summary += f"; mean policy {evals[0]:.3f} -> {evals[-1]:.3f}"
    print(summary)
    if args.out is not None:
        store.write_json(args.out, {
            "env": "Pendulum-v1",
            "gymnasium": gymnasium.__version__,
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "hyperparameters": hp,
            "history": history,
            "wall_time_s": wall,
            "environment": store.environment_record(),
        })
    return history


if __name__ == "__main__":
    main()
