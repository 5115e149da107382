"""From a validated config to a runnable `Experiment` and its hyperparameters."""

from __future__ import annotations

import envs
from hireps_jax import features
from hireps_jax.baselines import PIBB, EvosaxLearner
from hireps_jax.experiment.config import ExperimentConfig
from hireps_jax.experiment.runner import Experiment
from hireps_jax.hireps import HiREPS


def learner(cfg: ExperimentConfig, task):
    a = cfg.algorithm
    init_mean = tuple(a.init_mean) if a.init_mean is not None else _box_centre(task)
    if a.name in ("hireps", "reps"):
        reps = a.name == "reps"
        return HiREPS(
            action_dim=task.action_dim,
            context_dim=task.context_dim,
            n_options=1 if reps else a.options,
            samples_per_iteration=cfg.samples_per_iteration,
            reuse=a.reuse,
            entropy="off" if reps else a.entropy,
            assignment=a.assignment,
            value_features=features.build(a.value_features),
            gating_features=features.build(a.gating_features),
            prune_threshold=a.prune_threshold,
            min_options=min(a.min_options, 1 if reps else a.options),
            min_samples_per_option=a.min_samples_per_option,
            cov_prior=a.cov_prior,
            cov_floor=a.cov_floor,
            init_mean=init_mean,
            solver=a.solver,
            solver_maxiter=a.solver_maxiter,
        )
    if a.name == "pibb":
        return PIBB(action_dim=task.action_dim, init_mean=init_mean)
    return EvosaxLearner(
        algorithm=a.name,
        action_dim=task.action_dim,
        population_size=cfg.samples_per_iteration,
        init_mean=init_mean,
    )


def experiment(cfg: ExperimentConfig) -> Experiment:
    task = envs.make(cfg.task.name, **cfg.task.params)
    return Experiment(task, learner(cfg, task), cfg.samples_per_iteration, cfg.eval_contexts)


def hyperparameters(cfg: ExperimentConfig, learner_) -> dict[str, float]:
    """The learner's traced hyperparameters, valued from the config."""
    values = cfg.hyperparameters.model_dump()
    return {name: float(values[name]) for name in learner_.hyperparameters()}


def _box_centre(task) -> tuple[float, ...]:
    return tuple(0.5 * (lo + hi) for lo, hi in zip(task.action_low, task.action_high))
