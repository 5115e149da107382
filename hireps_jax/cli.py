"""The `hireps` command: run, sweep, plot, tasks."""

from __future__ import annotations

from hireps_jax import _xla

_xla.configure()

from pathlib import Path  # noqa: E402
from typing import Annotated, Optional  # noqa: E402

import typer  # noqa: E402

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)


def _fail(err: Exception) -> None:
    typer.secho(f"error: {err}", fg="red", err=True)
    raise typer.Exit(2)


def _parse_sets(sets: list[str]) -> dict[str, list]:
    from hireps_jax.experiment.config import ConfigError, parse_value

    sweep = {}
    for item in sets:
        key, sep, values = item.partition("=")
        if not sep or not key or not values:
            raise ConfigError(f"--set {item!r}: expected KEY=V1,V2,... e.g. hyperparameters.kappa=0.8,0.9")
        sweep[key.strip()] = [parse_value(v.strip()) for v in values.split(",")]
    return sweep


def _execute(config_path: Path, sweep: dict, seeds: Optional[int], out: Optional[Path], progress: bool):
    import tomllib

    from hireps_jax.experiment import config, plots, sweep as sweeps
    from hireps_jax.experiment.runner import PhysicsError, SolverError

    try:
        cfg = config.load(config_path)
        groups = sweeps.plan(cfg, sweep, source=str(config_path))
        out = out or Path("runs") / cfg.name
        base = {**tomllib.loads(config_path.read_text()), "sweep": sweep} if sweep else None
        base = base or tomllib.loads(config_path.read_text())
        _, record = sweeps.execute(groups, seeds or cfg.seeds, out, progress, base=base)
        png = plots.plot_runs([out])
    except (config.ConfigError, SolverError, PhysicsError, ValueError) as err:
        _fail(err)
    typer.echo(f"wrote {out} ({record['wall_time_s']:.1f} s); plot: {png}")


@app.command()
def run(
    config_path: Annotated[Path, typer.Argument(metavar="CONFIG", help="TOML experiment config")],
    seeds: Annotated[Optional[int], typer.Option(help="number of seeds (default: the config's)")] = None,
    out: Annotated[Optional[Path], typer.Option(help="run folder (default runs/<name>)")] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
):
    """Run an experiment (all its variants), every seed in one compiled program."""
    _execute(config_path, {}, seeds, out, progress)


@app.command()
def sweep(
    config_path: Annotated[Path, typer.Argument(metavar="CONFIG")],
    set_: Annotated[list[str], typer.Option("--set", help="KEY=V1,V2,... (repeatable)")],
    seeds: Annotated[Optional[int], typer.Option()] = None,
    out: Annotated[Optional[Path], typer.Option()] = None,
    progress: Annotated[bool, typer.Option()] = True,
):
    """Run a grid: numeric hyperparameters are batched, other keys compile once per value."""
    from hireps_jax.experiment.config import ConfigError

    try:
        grid = _parse_sets(set_)
    except ConfigError as err:
        _fail(err)
    _execute(config_path, grid, seeds, out, progress)


@app.command()
def plot(
    run_dirs: Annotated[list[Path], typer.Argument(metavar="RUN_DIR...")],
    out: Annotated[Optional[Path], typer.Option(help="output PNG")] = None,
):
    """Plot learning curves (mean ± std over seeds) of one or more run folders."""
    from hireps_jax.experiment import plots

    try:
        typer.echo(str(plots.plot_runs(run_dirs, out)))
    except FileNotFoundError as err:
        _fail(err)


@app.command()
def tasks():
    """List the registered tasks, their parameters and action boxes (actions outside
    the box are clipped before they are executed; the metric `clipped` counts them)."""
    from hireps_jax import registry
    from hireps_jax.step_task import StepTask

    for name, description in registry.list_tasks().items():
        params = ", ".join(registry.allowed_params(name)) or "-"
        task = registry.make(name)
        kind = f"step task, {task.n_stages} stage(s)" if isinstance(task, StepTask) else "episodic"
        box = ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(task.action_low, task.action_high))
        typer.echo(f"{name:20s} {description}\n{'':20s} {kind}; parameters: {params}\n"
                   f"{'':20s} action box: {box}")


if __name__ == "__main__":
    app()
