"""Adapters between step tasks and other RL APIs.

    hireps_jax.interfaces.gym_env    StepTask -> gymnasium.Env / VectorEnv, "hireps/<Name>-v0" ids
    hireps_jax.interfaces.brax_env   StepTask -> brax.envs.base.Env (Brax wrappers, Brax PPO)
    hireps_jax.interfaces.gym_adapter  outside gymnasium env -> infinite-horizon HiREPS rollouts

Import the submodule you need; this package imports none of them.
"""
