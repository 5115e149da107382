"""Importing this module registers "hireps/<Name>-v0" in Gymnasium for every
registered step task, so ``gymnasium.make("hireps_jax.gym:hireps/Pendulum-v0")``
works in a fresh interpreter (see `hireps_jax.interfaces.gym_env`)."""

from hireps_jax.interfaces.gym_env import register_gymnasium_envs

IDS = register_gymnasium_envs()
