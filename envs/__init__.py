"""Task registry: build any episodic task of chapter 2 by name.

    task = envs.make("tetherball-planar", contextual=False)

`make` checks the keyword arguments against the task dataclass' fields, so a
config typo fails loudly (`TaskParamError`) instead of being ignored.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from hireps_jax.task import EpisodicTask

_REGISTRY: dict[str, tuple[Callable[..., EpisodicTask], str]] = {}


class UnknownTaskError(KeyError):
    """No task of that name is registered."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else ""


class TaskParamError(TypeError):
    """A task was given a parameter it does not have."""


def _description(factory: Callable[..., EpisodicTask]) -> str:
    doc = (factory.__doc__ or "").strip()
    return doc.splitlines()[0].strip() if doc else factory.__name__


def register(
    name: str, factory: Callable[..., EpisodicTask], description: str | None = None
) -> None:
    """Register `factory` (usually a task dataclass) under `name`."""
    if name in _REGISTRY:
        raise ValueError(f"task {name!r} is already registered")
    _REGISTRY[name] = (factory, description or _description(factory))


def allowed_params(name: str) -> tuple[str, ...]:
    """The keyword arguments `make(name, ...)` accepts."""
    factory, _ = _lookup(name)
    if dataclasses.is_dataclass(factory):
        return tuple(f.name for f in dataclasses.fields(factory) if f.init)
    return ()


def _lookup(name: str) -> tuple[Callable[..., EpisodicTask], str]:
    try:
        return _REGISTRY[name]
    except KeyError:
        names = ", ".join(sorted(_REGISTRY))
        raise UnknownTaskError(f"unknown task {name!r}; registered tasks: {names}") from None


def make(name: str, **params) -> EpisodicTask:
    """Instantiate the task registered as `name` with the given parameters."""
    factory, _ = _lookup(name)
    allowed = allowed_params(name)
    bad = sorted(set(params) - set(allowed))
    if bad:
        raise TaskParamError(
            f"task {name!r} has no parameter {', '.join(map(repr, bad))}; "
            f"allowed: {', '.join(allowed) or '(none)'}"
        )
    return factory(**params)


def list_tasks() -> dict[str, str]:
    """Registered task names and their one-line descriptions."""
    return {name: desc for name, (_, desc) in sorted(_REGISTRY.items())}


def _register_builtin() -> None:
    from envs.bandit import BimodalBandit, QuadraticBandit
    from envs.puddle import PuddleWorld
    from envs.reaching import PlanarReaching
    from envs.tetherball import PlanarTetherball
    from envs.tetherball_arm import TetherballArm
    from envs.viapoint import ViaPointEpisodic, ViaPointSequencing

    register("bimodal", BimodalBandit)
    register("quadratic", QuadraticBandit)
    register("puddle", PuddleWorld)
    register("tetherball-planar", PlanarTetherball)
    register("tetherball-arm", TetherballArm)
    register("reaching", PlanarReaching)
    register("viapoint-seq", ViaPointSequencing)
    register("viapoint", ViaPointEpisodic)

    # Step-based robot tasks on the physics backends (§2.9.3-§2.9.5).
    from envs.ball_beam import BallBeam
    from envs.hockey import Hockey
    from envs.pendulum import Pendulum

    register("pendulum", Pendulum)
    register("ball-beam", BallBeam)
    register("hockey", Hockey)

    from envs.episodic_view import SequenceAsEpisode

    register("sequence-as-episode", SequenceAsEpisode)


_register_builtin()

__all__ = [
    "TaskParamError",
    "UnknownTaskError",
    "allowed_params",
    "list_tasks",
    "make",
    "register",
]
