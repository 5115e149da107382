"""Loading and checking the MJCF models of the robot tasks (§2.9.3-§2.9.5)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco


class PhysicsModelError(ValueError):
    """An MJCF model that cannot be loaded or run by the requested backends."""


def validate_mjx(model: mujoco.MjModel, source: str = "<model>"):
    """Put `model` on the device for MJX; unsupported features become PhysicsModelError."""
    import jax
    from mujoco import mjx

    try:
        # Concrete arrays even when first called while a jit trace is running, so
        # a cached simulator never holds tracers.
        with jax.ensure_compile_time_eval():
            return mjx.put_model(model, impl="jax")
    except (NotImplementedError, ValueError, TypeError) as err:
        raise PhysicsModelError(f"{source}: MJX cannot run this model: {err}") from err


def load_model(
    path: str | os.PathLike,
    *,
    actuators: Sequence[str] = (),
    edit: Callable[[mujoco.MjModel], None] | None = None,
    check_mjx: bool = True,
) -> mujoco.MjModel:
    """Load an MJCF file (absolute or relative to the cwd).

    `actuators` are names the task drives; a missing one is an error, as is an
    unreadable file or (with `check_mjx`) a model `mjx.put_model` rejects.
    `edit(model)` may change numeric fields (masses, timestep, solver options)
    before the check, so a task's parameters override the file's values.
    """
    p = Path(path)
    source = str(p)
    if not p.is_file():
        raise PhysicsModelError(f"{source}: no such MJCF file")
    try:
        model = mujoco.MjModel.from_xml_path(source)
    except ValueError as err:
        raise PhysicsModelError(f"{source}: cannot load MJCF: {err}") from err
    names = {model.actuator(i).name for i in range(model.nu)}
    missing = [a for a in actuators if a not in names]
    if missing:
        have = ", ".join(sorted(names)) or "none"
        raise PhysicsModelError(
            f"{source}: missing actuator(s) {', '.join(map(repr, missing))} (model has: {have})"
        )
    if edit is not None:
        edit(model)
    if check_mjx:
        validate_mjx(model, source)
    return model
