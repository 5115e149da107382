"""Infinite-horizon HiREPS on Gymnasium's own `Pendulum-v1` (an outside env, CPU loop).

Rollouts come from `gymnasium.make("Pendulum-v1")` stepped in Python by
`hireps_jax.interfaces.gym_adapter.GymCollector`; the policy and the update are
jitted JAX. Each iteration prints the mean reward per decision of its rollouts
(Pendulum-v1 rewards lie in [-16.3, 0]), the KL of the update (bounded by
epsilon), the active options and the time. Learner: `pendulum_v1_learner`
(Fourier value features, squared gating features, linear sub-policies).

    .venv/bin/python scripts/example_gym_pendulum.py                  # 30 iterations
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

from hireps_jax.experiment import store  # noqa: E402
from hireps_jax.interfaces.gym_adapter import GymCollector, pendulum_v1_learner  # noqa: E402


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--options", type=int, default=5, help="number of sub-policies")
    p.add_argument("--rollouts", type=int, default=10, help="rollouts per iteration")
    p.add_argument("--max-steps", type=int, default=100, help="decisions per rollout at most")
    p.add_argument("--reuse", type=int, default=3, help="iterations of samples kept")
    p.add_argument("--fourier-order", type=int, default=2)
    p.add_argument("--epsilon", type=float, default=0.5, help="KL bound")
    p.add_argument("--kappa", type=float, default=0.9, help="relative entropy bound")
    p.add_argument("--init-std", type=float, default=1.0, help="initial sub-policy std (N m)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="JSON record of the iterations")
    args = p.parse_args(argv)

    learner = pendulum_v1_learner(
        n_options=args.options, rollouts=args.rollouts, max_steps=args.max_steps,
        reuse=args.reuse, fourier_order=args.fourier_order,
    )
    hp = learner.hyperparameters() | {
        "epsilon": args.epsilon, "kappa": args.kappa, "init_std": args.init_std,
    }
    collector = GymCollector(gymnasium.make("Pendulum-v1"), learner, seed=args.seed)

    def log(s):
        print(f"iter {s['iteration']:3d}  reward/decision {s['reward_per_decision']:8.3f}  "
              f"kl {s['kl']:.4f}  options {s['active_options']}  "
              f"decisions {s['decisions']:4d}  {s['wall_s']:5.2f} s", flush=True)

    t0 = time.perf_counter()
    _, history = collector.train(hp, iterations=args.iterations, log=log)
    wall = time.perf_counter() - t0
    print(f"{args.iterations} iterations in {wall:.1f} s; reward/decision "
          f"{history[0]['reward_per_decision']:.3f} -> {history[-1]['reward_per_decision']:.3f}")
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
