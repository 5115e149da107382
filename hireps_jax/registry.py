"""The task registry of the core: tasks register into it, the CLI, configs and the
Gymnasium interface look them up here by name.

    from hireps_jax import registry
    registry.register("my-task", MyTask)        # from Python, or ...
    task = registry.make("my-task", gain=2.0)   # parameters checked against the fields

A package makes its tasks appear in `hireps tasks` and configs without any
import by declaring an entry point in the group ``hireps_jax.tasks`` whose
object is a function that calls `register` (the built-in tasks of `envs/` are
the package ``hireps_envs`` and register the same way)::

    [project.entry-points."hireps_jax.tasks"]
    mytasks = "mypackage.tasks:register_tasks"

Entry points are loaded once, on the first lookup. `make` checks every
parameter's name and type against the task dataclass' fields, so a config typo
or a wrong-typed value fails with the field named.
"""

from __future__ import annotations

import dataclasses
import typing
import warnings
from importlib import metadata
from typing import Any, Callable

ENTRY_POINT_GROUP = "hireps_jax.tasks"

_REGISTRY: dict[str, tuple[Callable[..., Any], str]] = {}
_PLUGINS_LOADED = False


class UnknownTaskError(KeyError):
    """No task of that name is registered."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else ""


class TaskParamError(TypeError):
    """A task was given a parameter it does not have, or a value of the wrong type."""


def register(name: str, factory: Callable[..., Any], description: str | None = None) -> None:
    """Register `factory` (usually a task dataclass) under `name`. The entry-point
    plugins load first, so a name they own cannot be taken over silently."""
    load_plugins()
    if name in _REGISTRY and _REGISTRY[name][0] is not factory:
        raise ValueError(f"task {name!r} is already registered (by {_REGISTRY[name][0]!r})")
    _REGISTRY[name] = (factory, description or _description(factory))


def load_plugins() -> None:
    """Call every ``hireps_jax.tasks`` entry point once (idempotent)."""
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            hook = ep.load()
            if callable(hook):
                hook()
        except Exception as err:  # one broken plugin must not hide the other tasks
            warnings.warn(
                f"task plugin {ep.name!r} ({ep.value}) failed to load and was skipped: "
                f"{type(err).__name__}: {err}",
                stacklevel=2,
            )


def list_tasks() -> dict[str, str]:
    """Registered task names and their one-line descriptions."""
    load_plugins()
    return {name: desc for name, (_, desc) in sorted(_REGISTRY.items())}


def factory(name: str) -> Callable[..., Any]:
    """The factory registered as `name`."""
    load_plugins()
    try:
        return _REGISTRY[name][0]
    except KeyError:
        names = ", ".join(sorted(_REGISTRY)) or "(none: is hireps-jax installed?)"
        raise UnknownTaskError(f"unknown task {name!r}; registered tasks: {names}") from None


def allowed_params(name: str) -> tuple[str, ...]:
    """The keyword arguments `make(name, ...)` accepts."""
    f = factory(name)
    if dataclasses.is_dataclass(f):
        return tuple(x.name for x in dataclasses.fields(f) if x.init)
    return ()


def make(name: str, **params) -> Any:
    """Instantiate the task registered as `name` with the given parameters."""
    f = factory(name)
    allowed = allowed_params(name)
    bad = sorted(set(params) - set(allowed))
    if bad:
        raise TaskParamError(
            f"task {name!r} has no parameter {', '.join(map(repr, bad))}; "
            f"allowed: {', '.join(allowed) or '(none)'}"
        )
    params = {k: _checked(f, name, k, v) for k, v in params.items()}
    try:
        return f(**params)
    except (TypeError, ValueError) as err:  # a task's own __post_init__ checks
        raise TaskParamError(f"task {name!r}: {err}") from None


def _checked(f, name: str, key: str, value: Any) -> Any:
    """`value` converted to the declared type of field `key` (lists → tuples, ints →
    floats) or a TaskParamError naming the field, the type and the value."""
    import pydantic

    if not dataclasses.is_dataclass(f):
        return value
    try:
        hint = typing.get_type_hints(f)[key]
    except (KeyError, NameError, TypeError):
        return value
    value = _tuples(value)
    try:
        return pydantic.TypeAdapter(hint).validate_python(value, strict=True)
    except pydantic.ValidationError:
        pass
    if _is_float(hint) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    shown = getattr(hint, "__name__", None) or str(hint).replace("typing.", "")
    raise TaskParamError(
        f"task {name!r}: parameter {key!r} must be {shown}; got {value!r} "
        f"({type(value).__name__})"
    )


def _is_float(hint) -> bool:
    return hint is float or float in typing.get_args(hint)


def _tuples(value):
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def _description(f: Callable[..., Any]) -> str:
    doc = (f.__doc__ or "").strip()
    return doc.splitlines()[0].strip() if doc else getattr(f, "__name__", repr(f))
