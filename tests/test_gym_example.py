"""scripts/example_gym_pendulum.py learns on Gymnasium's Pendulum-v1 (reduced budget).

20 rollouts × 30 iterations, seed 0 (~40 s on a 2-core CPU). Measured rise of the
rollouts' mean reward per decision, mean of the last 5 iterations minus the
first 5: seeds 0/1/2/3: 2.62/1.94/1.68/1.65 (first 5 about -6.5 to -5.9); the
former learner (Fourier order 2 value features, identical initial options,
200 dual iterations) on the same budget: 0.65/0.33/0.05/0.23. The test asks
for 1.2 (under pytest, seed 0 gives 2.40: the tests compile at XLA
optimisation level 0, so the numbers differ slightly from a plain run).
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "example_gym_pendulum.py"
RISE = 1.2


def _example():
    spec = importlib.util.spec_from_file_location("example_gym_pendulum", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_example_gym_pendulum_learns(tmp_path, capsys):
    out = tmp_path / "gym_pendulum.json"
    epsilon = 0.5
    history = _example().main([
        "--rollouts", "20", "--iterations", "30", "--eval-every", "10", "--eval-episodes", "4",
        "--epsilon", str(epsilon), "--seed", "0", "--out", str(out),
    ])
    assert len(history) == 30 and [h["iteration"] for h in history] == list(range(30))
    r = np.array([h["reward_per_decision"] for h in history])
    first, last = r[:5].mean(), r[-5:].mean()
    with capsys.disabled():  # visible with pytest -s
        print(f"\nfirst 5 {first:.3f}, last 5 {last:.3f}, rise {last - first:.3f}")
    assert last - first > RISE, (first, last)
    for h in history:
        assert np.isfinite(h["kl"]) and h["kl"] <= epsilon + 1e-3, h
        assert isinstance(h["entropy_fallback"], bool)
    evals = [h["mean_policy_reward_per_decision"] for h in history
             if "mean_policy_reward_per_decision" in h]
    assert len(evals) == 4 and np.all(np.isfinite(evals)) and np.all(np.array(evals) <= 0.0)
    record = json.loads(out.read_text())
    assert record["env"] == "Pendulum-v1" and len(record["history"]) == 30
    assert record["hyperparameters"]["init_mean_std"] == 1.0
    assert "iterations in" in capsys.readouterr().out
