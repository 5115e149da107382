"""From a validated config to a runnable experiment (episodic, sequencing,
infinite horizon or options) and its hyperparameters."""

from __future__ import annotations

from hireps_jax import features, registry
from hireps_jax.arl.acquisition import Acquisition
from hireps_jax.arl.bo_direct import BoDirect, BoDirectExperiment
from hireps_jax.arl.epd import EPD
from hireps_jax.arl.irl import IrlExperiment
from hireps_jax.arl.runner import ArlExperiment, RewardModel
from hireps_jax.experiment.config import ExperimentConfig
from hireps_jax.experiment.runner import Experiment
from hireps_jax.experiment.step_runner import (
    InfiniteExperiment,
    OptionsExperiment,
    SequencingExperiment,
    TabularOptionsExperiment,
)
from hireps_jax.hireps import HiREPS
from hireps_jax.infinite import InfiniteHiREPS
from hireps_jax.options.learner import OptionREPS
from hireps_jax.options import tabular_rl
from hireps_jax.options.model import LinearGaussian, OptionModel
from hireps_jax.policies.kmeans import box_gating
from hireps_jax.sequencing import SequencingHiREPS

_STEP_L2 = 1e-3  # default value ridge for the sequencing and infinite-horizon duals


def learner(cfg: ExperimentConfig, task):
    a = cfg.algorithm
    if cfg.setting == "sequencing":
        core = _hireps(cfg, task, task.state_dim, cfg.samples_per_iteration)
        return SequencingHiREPS(core, task.n_stages, a.shared_options, a.final_stage)
    if cfg.setting == "infinite":
        core = _hireps(cfg, task, task.state_dim, cfg.samples_per_iteration * a.max_steps)
        return InfiniteHiREPS(core, cfg.samples_per_iteration, a.reset_probability)
    if cfg.setting == "options" and isinstance(task, tabular_rl.TabularWorld):
        return _tabular(cfg, task)
    if cfg.setting == "options":
        return _options(cfg, task)
    init_mean = tuple(a.init_mean) if a.init_mean is not None else _box_centre(task)
    if a.name in ("hireps", "reps"):
        return _hireps(cfg, task, task.context_dim, cfg.samples_per_iteration)
    from hireps_jax.baselines import BPG, PIBB, EvosaxLearner  # evosax only when a baseline runs

    if a.name == "pibb":
        return PIBB(action_dim=task.action_dim, init_mean=init_mean)
    if a.name == "bpg":
        return BPG(action_dim=task.action_dim, init_mean=init_mean)
    return EvosaxLearner(
        algorithm=a.name,
        action_dim=task.action_dim,
        population_size=cfg.samples_per_iteration,
        init_mean=init_mean,
    )


def _options(cfg: ExperimentConfig, task) -> OptionREPS:
    """Activation and terminations on `gating_features`, linear-Gaussian sub-policies
    μ_o + F_o φ_P(s) on `policy_features` (default: the raw state), V on `value_features`."""
    a = cfg.algorithm
    gating = features.build(a.gating_features)
    policy = features.build(a.policy_features) if a.policy_features else features.Concat((features.Linear(),))
    model = OptionModel(
        n_options=1 if a.name == "reps" else a.options,
        state_dim=task.state_dim,
        policy=LinearGaussian(task.action_dim, policy),
        activation_features=gating,
        termination_features=gating,
    )
    return OptionREPS(
        model=model,
        value_features=features.build(a.value_features),
        rollouts=cfg.samples_per_iteration,
        max_steps=a.max_steps,
        reset_probability=a.reset_probability,
        em_iterations=a.em_iterations or 5,
        fit_executed=bool(a.fit_executed),
        value_l2=a.value_l2 if a.value_l2 is not None else _STEP_L2,
        solver=a.solver,
        solver_maxiter=a.solver_maxiter,
    )


def reward_model(cfg: ExperimentConfig, task) -> RewardModel:
    """The reward learner of setting = "arl" from the config's [arl] table."""
    r = cfg.arl
    if r.acquisition == "epd":
        selector = EPD(r.epd_kappa, r.epd_mode, r.epd_draws, r.noise_correction, r.max_queries)
    else:
        selector = Acquisition(r.acquisition, xi=r.xi, lam=r.lam, sparse=r.sparse, max_queries=r.max_queries)
    return RewardModel(
        selector=selector,
        outcome_dim=task.outcome_dim,
        history=r.history or cfg.iterations * cfg.samples_per_iteration,
        capacity=r.capacity,
        rater_sd=r.rater_sd,
        ard=r.ard,
        restarts=r.restarts,
        solver=r.gp_solver or "lbfgs",
        mean=r.gp_mean,
        fit_window=min(r.fit_window, r.capacity),
        min_ratings=r.min_ratings,
        person=r.rater == "person",
    )


def bo_direct(cfg: ExperimentConfig, task) -> BoDirect:
    """BO on the policy parameters (§4.5.3): a GP over ω, one rating per iteration."""
    r, a = cfg.arl, cfg.algorithm
    return BoDirect(
        acquisition=Acquisition(r.acquisition, xi=r.xi, max_queries=1),
        action_dim=task.action_dim,
        init_mean=tuple(a.init_mean) if a.init_mean is not None else _box_centre(task),
        capacity=cfg.iterations,
        candidates=cfg.samples_per_iteration,
        restarts=r.restarts,
        solver=r.gp_solver or "lbfgs",
        fit_window=min(r.fit_window, cfg.iterations),
        mean=r.gp_mean,
        min_ratings=r.min_ratings,
    )


def _tabular(cfg: ExperimentConfig, task) -> tabular_rl.TabularOptionRL:
    """Tabular activation and terminations, state-independent multinomial sub-policies
    (§3.5.2); `samples_per_iteration` episodes per iteration."""
    a = cfg.algorithm
    return tabular_rl.TabularOptionRL(task.n_states, tabular_rl.Config(
        n_options=1 if a.name == "reps" else a.options,
        em_iterations=a.em_iterations or 3,
        episodes=cfg.samples_per_iteration,
        estimator=a.estimator or "lspi",
        learn_terminations=True if a.learn_terminations is None else a.learn_terminations,
    ))


def _hireps(cfg: ExperimentConfig, task, context_dim: int, samples: int) -> HiREPS:
    a = cfg.algorithm
    init_mean = tuple(a.init_mean) if a.init_mean is not None else _box_centre(task)
    reps = a.name == "reps"
    gating_features = features.build(a.gating_features)
    init_gating = None
    if a.gating == "kmeans":
        gating_features = features.Concat((features.Constant(), features.Linear()))
        low, high = _state_box(task)
        if a.kmeans_box is not None:
            high = tuple(a.kmeans_box)
            low = tuple(-x for x in high)
        init_gating = box_gating(low, high, a.options, a.kmeans_points)
    l2 = a.value_l2 if a.value_l2 is not None else (0.0 if cfg.setting == "episodic" else _STEP_L2)
    policy_features = features.build(a.policy_features) if a.policy_features else None
    return HiREPS(
        action_dim=task.action_dim,
        context_dim=context_dim,
        n_options=1 if reps else a.options,
        samples_per_iteration=samples,
        reuse=a.reuse,
        entropy="off" if reps else a.entropy,
        assignment=a.assignment,
        value_features=features.build(a.value_features),
        gating_features=gating_features,
        policy_features=policy_features,
        fixed_gating=a.gating == "kmeans",
        init_gating=init_gating,
        value_l2=l2,
        prune_threshold=a.prune_threshold,
        min_options=min(a.min_options, 1 if reps else a.options),
        min_samples_per_option=a.min_samples_per_option,
        cov_prior=a.cov_prior,
        cov_floor=a.cov_floor,
        init_mean=init_mean,
        solver=a.solver,
        solver_maxiter=a.solver_maxiter,
    )


_RUNNERS = {
    "episodic": Experiment,
    "sequencing": SequencingExperiment,
    "infinite": InfiniteExperiment,
    "options": OptionsExperiment,
}


def experiment(cfg: ExperimentConfig):
    task = registry.make(cfg.task.name, **cfg.task.params)
    if cfg.setting == "arl" and cfg.algorithm.name == "bo-direct":
        return BoDirectExperiment(task, bo_direct(cfg, task), cfg.eval_contexts, cfg.arl.rater_sd)
    if cfg.setting == "arl" and cfg.arl.reward == "maxent-irl":
        r = cfg.arl
        given = {"demonstrations": r.demonstrations, "reference_samples": r.irl_samples, "l2": r.irl_l2}
        return IrlExperiment(task, learner(cfg, task), cfg.samples_per_iteration, cfg.eval_contexts,
                             **{k: v for k, v in given.items() if v is not None})
    if cfg.setting == "arl":
        return ArlExperiment(task, learner(cfg, task), cfg.samples_per_iteration, cfg.eval_contexts,
                             reward_model(cfg, task))
    tabular = cfg.setting == "options" and isinstance(task, tabular_rl.TabularWorld)
    run = TabularOptionsExperiment if tabular else _RUNNERS[cfg.setting]
    return run(task, learner(cfg, task), cfg.samples_per_iteration, cfg.eval_contexts)


def hyperparameters(cfg: ExperimentConfig, learner_) -> dict[str, float]:
    """The learner's traced hyperparameters, valued from the config (the learner's
    defaults for those the config leaves unset)."""
    values = cfg.hyperparameters.model_dump()
    return {name: float(values[name] if values.get(name) is not None else default)
            for name, default in learner_.hyperparameters().items()}


def _state_box(task):
    if hasattr(task, "state_low"):
        return task.state_low, task.state_high
    return task.context_low, task.context_high


def _box_centre(task) -> tuple[float, ...]:
    return tuple(0.5 * (lo + hi) for lo, hi in zip(task.action_low, task.action_high))
