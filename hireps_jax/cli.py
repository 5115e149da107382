"""The `hireps` command: run, sweep, rate, plot, tasks."""

from __future__ import annotations

from hireps_jax import _xla

_xla.configure()

import enum  # noqa: E402
import inspect  # noqa: E402
import itertools  # noqa: E402
import os  # noqa: E402
import re  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Annotated, Optional  # noqa: E402

import typer  # noqa: E402

# Help texts are rich markup (typer's default where rich is on): `_help` escapes them so
# that brackets show as written ('hireps-jax[ray]') and joins each paragraph's lines, so
# that the terminal wraps them rather than the source's line breaks. Only the commands
# import jax, the experiment modules and what they need (`hireps --help` does not).
_RICH = typer.core.HAS_RICH


def _help(text: str) -> str:
    paragraphs = inspect.cleandoc(text).split("\n\n")
    text = "\n\n".join(" ".join(p.split()) for p in paragraphs)
    return re.sub(r"(?<!\\)\[", r"\\[", text) if _RICH else text


app = typer.Typer(add_completion=False, no_args_is_help=True, help=_help(__doc__),
                  pretty_exceptions_enable=False, rich_markup_mode="rich" if _RICH else None)


def _command(fn):
    """A command whose help is its docstring, as `_help` formats it (its first paragraph,
    one sentence, is what `hireps --help` lists)."""
    return app.command(help=_help(fn.__doc__))(fn)


SEEDS = typer.Option(min=1, help="number of seeds 0..N-1 (default: the config's)")
ITERATIONS = typer.Option(min=1, help="iterations (default: the config's)")
OUT = typer.Option(help="run folder (default runs/<name>)")
OVERWRITE = typer.Option(help="replace the results in the run folder if they belong to another run")
BLOCK = typer.Option(min=1, help="(point, seed) pairs per compiled batch (default: 1 on a CPU, "
                                  "256 on a GPU); part of what a result depends on")
DEBUG = typer.Option(help="show the traceback of an error")
BACKEND = typer.Option(help=_help("local: the groups one after another in this process; ray: every "
                                  "group a task on a Ray cluster (pip install 'hireps-jax[ray]'), the "
                                  "same numbers"))  # _help: a help text with brackets
ADDRESS = typer.Option(help="--backend ray: the cluster to join (e.g. auto, or ray://HOST:10001; "
                            "default: start a local one on this machine's cores)")
SEEDS_PER_TASK = typer.Option(min=1, help="--backend ray: split each group's seeds into tasks of "
                                          "this many (default: one task a group, or parts of at "
                                          "least 8 seeds where groups are fewer than CPUs)")


class Backend(str, enum.Enum):
    local = "local"
    ray = "ray"


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _fail(message: str, code: int = 2) -> None:
    typer.secho(f"error: {message}", fg="red", err=True)
    raise typer.Exit(code)


def _parse_sets(sets: list[str], single: bool = False) -> dict:
    """--set KEY=V1,V2,... as {key: [values]}, or {key: value} with `single`."""
    from hireps_jax.experiment.config import ConfigError, parse_value, parse_values

    parsed = {}
    for item in sets:
        key, sep, values = item.partition("=")
        if not sep or not key.strip() or not values.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. hyperparameters.kappa=0.8")
        if single:
            parsed[key.strip()] = parse_value(values.strip())
        else:
            parsed[key.strip()] = parse_values(values.strip())
    return parsed


def _runtime_cause(err: Exception) -> str:
    """The line of a jax runtime error that names its cause: for a host callback that
    raised (a rater's timeout, say), the exception at the end of the callback's traceback
    rather than XLA's "CpuCallback error" header."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    if not lines:
        return type(err).__name__
    if "Callback error" in lines[0] and len(lines) > 1 and not lines[-1].startswith("File "):
        return lines[-1][:400]
    return lines[0][:400]


def _execute(config_path: Path, sets: list[str], grid: bool, iterations: Optional[int],
             seeds: Optional[int], out: Optional[Path], progress: bool, overwrite: bool,
             block: Optional[int], debug: bool, rating: Optional[dict] = None,
             backend: str = "local", address: Optional[str] = None,
             seeds_per_task: Optional[int] = None):
    """Plan, run and plot; `sets` are --set items, a grid of values (sweep) or single
    overrides (run). With `rating` (host, port, variant) one seed (of that variant only)
    runs with a person rating on the web page. Every expected failure is one line on
    stderr (exit 2), Ctrl-C or SIGTERM keeps the finished chunks and every rating given
    (exit 130). The config is read and checked before jax is imported."""
    import copy

    from hireps_jax.experiment import config

    try:
        parsed = _parse_sets(sets, single=not grid)
    except config.ConfigError as err:
        _fail(str(err))
    sweep, overrides = (parsed, {}) if grid else ({}, parsed)
    if iterations is not None:
        overrides["iterations"] = iterations
    if rating is not None:  # one seed, a checkpoint after every iteration
        overrides.update({"arl.rater": "person", "chunk": 1})
        seeds, block = 1, 1
    expected: tuple = (config.ConfigError, ValueError, OSError)
    failed_run: tuple = ()  # jax's runtime error, once jax is imported
    server = None
    previous = signal.signal(signal.SIGTERM, _interrupt)  # a batch system's stop: like Ctrl-C
    try:
        try:
            raw = config.read(config_path)
            if rating is not None:  # only the rated variant is checked and run
                from hireps_jax.arl import web

                raw = web.rated_config(raw, overrides, rating["variant"], str(config_path))
            cfg = config.validate(raw, overrides, source=str(config_path))

            import jax

            from hireps_jax import compile_cache
            from hireps_jax.experiment import plots, store, sweep as sweeps

            compile_cache.enable()  # a rerun with the same shapes loads its executables
            from hireps_jax.experiment.runner import ResourceError

            expected += (*sweeps.GROUP_ERRORS, ResourceError, store.RunFolderError)
            failed_run = (jax.errors.JaxRuntimeError,)
            if backend == "ray":
                from hireps_jax.experiment import distributed

                expected += (distributed.WorkerMismatch, distributed.WorkerLost)
            groups = sweeps.plan(cfg, sweep, source=str(config_path))
            for warning in config.warnings({p.label: p.cfg for g in groups for p in g.points}):
                typer.secho(f"warning: {warning}", fg="yellow", err=True)
            out = out or Path("runs") / cfg.name
            base = copy.deepcopy(raw)
            for key, value in overrides.items():
                config.set_dotted(base, key, value)
            if sweep:
                base["sweep"] = sweep
            if rating is not None:
                groups, server = web.attach(groups, out, host=rating["host"], port=rating["port"])
                server.__enter__()
                typer.echo(f"rate the outcomes at {server.url} (ratings: {server.session.store.path})", err=True)
            _, record = sweeps.execute(groups, seeds or cfg.seeds, out, progress, base=base,
                                       overwrite=overwrite, block=block,
                                       say=lambda m: typer.echo(m, err=True), backend=backend,
                                       address=address, seeds_per_task=seeds_per_task)
            png = plots.plot_runs([out])
        except expected as err:
            if debug:
                raise
            _fail(str(err))
        except failed_run as err:  # e.g. out of device memory, a physics time-out
            if debug:
                raise
            _fail(f"the computation failed: {_runtime_cause(err)} (--debug shows the traceback)"
                  + ("; every rating given is stored, the same command resumes the run" if server else ""))
        finally:
            signal.signal(signal.SIGTERM, previous)
            if server is not None:
                server.__exit__(None, None, None)  # stops the session: a waiting query wakes
    except KeyboardInterrupt as stop:
        message = getattr(stop, "message", "interrupted")
        if server is not None:
            message += f"; every rating given is stored in {server.session.store.path}"
        typer.secho(message, fg="yellow", err=True)
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(130)  # do not wait for the computation still running in the background
    typer.echo(f"wrote {out} ({record['invocations'][-1]['wall_time_s']:.1f} s, "
               f"{record['wall_time_s']:.1f} s in all); plot: {png}")


@_command
def run(
    config_path: Annotated[Path, typer.Argument(metavar="CONFIG", help="TOML experiment config")],
    set_: Annotated[Optional[list[str]], typer.Option(
        "--set", help="KEY=VALUE override of the config (repeatable), e.g. hyperparameters.epsilon=0.5")] = None,
    iterations: Annotated[Optional[int], ITERATIONS] = None,
    seeds: Annotated[Optional[int], SEEDS] = None,
    out: Annotated[Optional[Path], OUT] = None,
    overwrite: Annotated[bool, OVERWRITE] = False,
    block: Annotated[Optional[int], BLOCK] = None,
    backend: Annotated[Backend, BACKEND] = Backend.local,
    address: Annotated[Optional[str], ADDRESS] = None,
    seeds_per_task: Annotated[Optional[int], SEEDS_PER_TASK] = None,
    progress: Annotated[bool, typer.Option(help="show progress")] = True,
    debug: Annotated[bool, DEBUG] = False,
):
    """Run an experiment (all its variants), every seed of a group in one compiled program."""
    _execute(config_path, set_ or [], False, iterations, seeds, out, progress, overwrite, block,
             debug, backend=backend.value, address=address, seeds_per_task=seeds_per_task)


@_command
def sweep(
    config_path: Annotated[Path, typer.Argument(metavar="CONFIG")],
    set_: Annotated[list[str], typer.Option("--set", help="KEY=V1,V2,... (repeatable)")],
    iterations: Annotated[Optional[int], ITERATIONS] = None,
    seeds: Annotated[Optional[int], SEEDS] = None,
    out: Annotated[Optional[Path], OUT] = None,
    overwrite: Annotated[bool, OVERWRITE] = False,
    block: Annotated[Optional[int], BLOCK] = None,
    backend: Annotated[Backend, BACKEND] = Backend.local,
    address: Annotated[Optional[str], ADDRESS] = None,
    seeds_per_task: Annotated[Optional[int], SEEDS_PER_TASK] = None,
    progress: Annotated[bool, typer.Option(help="show progress")] = True,
    debug: Annotated[bool, DEBUG] = False,
):
    """Run a grid: numeric hyperparameters are batched, other keys compile once per value."""
    _execute(config_path, set_, True, iterations, seeds, out, progress, overwrite, block, debug,
             backend=backend.value, address=address, seeds_per_task=seeds_per_task)


@_command
def rate(
    config_path: Annotated[Path, typer.Argument(metavar="CONFIG", help='TOML config with setting = "arl"')],
    variant: Annotated[Optional[str], typer.Option(help="the variant to rate (needed where the config has several)")] = None,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="KEY=VALUE override (repeatable)")] = None,
    iterations: Annotated[Optional[int], ITERATIONS] = None,
    out: Annotated[Optional[Path], OUT] = None,
    host: Annotated[str, typer.Option(help="address the page is served on (loopback: this machine only)")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=0, max=65535, help="port (0: any free one)")] = 8765,
    overwrite: Annotated[bool, OVERWRITE] = False,
    progress: Annotated[bool, typer.Option(help="show progress")] = True,
    debug: Annotated[bool, DEBUG] = False,
):
    """Active reward learning rated by a person on a local web page (one seed).

    Prints the page's address. A config with several variants needs --variant: only that
    one is run. Every rating is stored in RUN_DIR/ratings.sqlite before it is acknowledged;
    Ctrl-C (or SIGTERM) stops the run at once (exit 130), and rerunning the same command
    resumes from the stored ratings."""
    _execute(config_path, set_ or [], False, iterations, None, out, progress, overwrite, None, debug,
             rating={"host": host, "port": port, "variant": variant})


@_command
def plot(
    run_dirs: Annotated[list[Path], typer.Argument(metavar="RUN_DIR...")],
    out: Annotated[Optional[Path], typer.Option(
        help="output PNG (default: RUN_DIR/learning_curves.png for one folder, "
             "a new file A+B.png beside the first for several)")] = None,
):
    """Plot learning curves (mean ± std over seeds) of one or more run folders."""
    from hireps_jax.experiment import plots, store

    try:
        typer.echo(str(plots.plot_runs(run_dirs, out)))
    except (FileNotFoundError, store.RunFolderError, ValueError) as err:
        _fail(str(err))


def _box(low, high) -> str:
    """An action box as its intervals, a run of n equal ones as `[low, high] x n`."""
    runs = ((interval, len(list(same))) for interval, same in
            itertools.groupby(zip(map(float, low), map(float, high))))
    return ", ".join(f"[{lo:g}, {hi:g}]" + (f" x {n}" if n > 1 else "") for (lo, hi), n in runs)


@_command
def tasks():
    """List the registered tasks, their parameters and action boxes.

    Actions outside the box are clipped before they are executed; the metric `clipped`
    counts them. A box of n equal intervals shows as [low, high] x n."""
    from hireps_jax import registry
    from hireps_jax.options.tabular_rl import TabularWorld
    from hireps_jax.step_task import StepTask

    for name, description in registry.list_tasks().items():
        params = ", ".join(registry.allowed_params(name)) or "-"
        try:
            task = registry.make(name)
        except (registry.TaskParamError, TypeError, ValueError) as err:
            typer.echo(f"{name:20s} {description}\n{'':20s} parameters: {params}\n"
                       f"{'':20s} (cannot be built with its defaults: {err})")
            continue
        if isinstance(task, TabularWorld):
            typer.echo(f"{name:20s} {description}\n{'':20s} tabular world ({task.n_states} states, "
                       f"{task.n_actions} actions; setting = \"options\"); parameters: {params}")
            continue
        kind = f"step task, {task.n_stages} stage(s)" if isinstance(task, StepTask) else "episodic"
        box = _box(task.action_low, task.action_high)
        typer.echo(f"{name:20s} {description}\n{'':20s} {kind}; parameters: {params}\n"
                   f"{'':20s} action box: {box}")


if __name__ == "__main__":
    app()
