"""The built-in tasks of chapters 2-4, installed as the package ``hireps_envs``.

They register into the core registry (`hireps_jax.registry`) through the
``hireps_jax.tasks`` entry point declared in pyproject.toml, the same way a
user's own task package does; the core never imports this package.

    from hireps_jax import registry
    task = registry.make("tetherball-planar", contextual=False)
"""

from __future__ import annotations

from pathlib import Path

ASSETS = Path(__file__).resolve().parent / "assets"  # the MJCF files of the MuJoCo tasks


def register_tasks() -> None:
    """Register every built-in task (the ``hireps_jax.tasks`` entry point)."""
    from hireps_jax.registry import register

    from .ball_beam import BallBeam
    from .bandit import BimodalBandit, QuadraticBandit
    from .episodic_view import SequenceAsEpisode
    from .fivelink import FiveLinkReaching
    from .gridworld import GridWorldTask
    from .hockey import Hockey
    from .pendulum import Pendulum, TorquePendulum
    from .pendulum_dmp import DMPPendulum
    from .puddle import PuddleWorld
    from .reaching import PlanarReaching
    from .tetherball import PlanarTetherball
    from .tetherball_arm import TetherballArm
    from .viapoint import ViaPointEpisodic, ViaPointSequencing
    from .viapoint_dmp import ViaPointDMP

    register("bimodal", BimodalBandit)
    register("quadratic", QuadraticBandit)
    register("puddle", PuddleWorld)
    register("tetherball-planar", PlanarTetherball)
    register("tetherball-arm", TetherballArm)
    register("reaching", PlanarReaching)
    register("viapoint-seq", ViaPointSequencing)
    register("viapoint", ViaPointEpisodic)
    # step-based robot tasks on the physics backends (§2.9.3-§2.9.5)
    register("pendulum", Pendulum)
    register("pendulum-torque", TorquePendulum)  # chapter 3 (§3.5)
    register("ball-beam", BallBeam)
    register("hockey", Hockey)
    register("sequence-as-episode", SequenceAsEpisode)
    register("gridworld", GridWorldTask)
    register("fivelink", FiveLinkReaching)  # chapter 4 (§4.6.1): outcomes for reward learning
    register("viapoint-dmp", ViaPointDMP)  # chapter 4 (§4.6.1, Table 4.2, Fig 4.9)
    register("pendulum-dmp", DMPPendulum)  # chapter 4 (§4.6.2, Fig 4.14)


__all__ = ["ASSETS", "register_tasks"]
