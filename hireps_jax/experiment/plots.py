"""Learning-curve plots: mean ± std over seeds, as in the thesis figures.

Style rules (`line_styles`): one colour per algorithm from a fixed colour-blind-safe
palette (Okabe-Ito; the same algorithm has the same colour in every figure), and one
line style per point (variant) of the same algorithm: '-', '--', ':', '-.', then the
same four with markers. The algorithm of a point is read from its group's resolved
config (`RUN_DIR/<group>/config.toml`, `algorithm.name`), or parsed from the label
when that file is missing.
"""

from __future__ import annotations

import io
import re
import textwrap
import tomllib
import warnings
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from hireps_jax.experiment import store  # noqa: E402

# metric -> y label; DEFAULT_METRICS are the default panels (those a run has)
METRICS = {
    "reward_eval": "return of the mean policy",
    "reward": "mean return of the samples",
    "active_options": "active options (mean over stages)",
    "reward_eval_end": "return of the mean policy, last fifth of the evaluation",
    "final_reward": "final (zone) reward of the samples",
    "clipped": "fraction of clipped actions",
    "steps": "steps to the goal (tabular worlds)",
    "queries": "ratings asked for so far",
}
DEFAULT_METRICS = ("reward_eval", "reward", "active_options", "steps", "queries")
# metrics with a bounded range (counts, fractions): their band is clipped, see `band`
BOUNDED = {"active_options", "clipped", "clipped_fraction", "physics_ok", "converged"}

# Okabe & Ito's colour-blind-safe palette, in a fixed order per algorithm name
PALETTE = {
    "hireps": "#0072B2",  # blue
    "reps": "#D55E00",  # vermillion
    "cma_es": "#009E73",  # bluish green
    "xnes": "#CC79A7",  # reddish purple
    "snes": "#56B4E9",  # sky blue
    "pibb": "#E69F00",  # orange
    "bpg": "#332288",  # indigo (Tol)
}
EXTRA_COLORS = ("#000000", "#999999", "#F0E442", "#8C564B")  # algorithms not listed above
NAMES = {"hireps": "HiREPS", "reps": "REPS", "cma_es": "CMA-ES", "xnes": "xNES", "snes": "sNES",
         "pibb": "PI^BB", "bpg": "BPG"}
# how a label names an algorithm (fallback when the group config is missing)
_PATTERNS = (
    ("hireps", r"hireps"),
    ("reps", r"\breps\b"),
    ("cma_es", r"cma"),
    ("snes", r"\bsnes\b"),
    ("xnes", r"\bx?nes\b"),
    ("pibb", r"pi\s*\^?\s*\{?bb\}?|\bpibb\b|\bpi2\b"),
    ("bpg", r"\bbpg\b"),
)
LINESTYLES = ("-", "--", ":", "-.")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
UNKNOWN = "?"


class MixedTasksWarning(UserWarning):
    """`plot_runs` was given run folders of different tasks: one axis, incomparable returns."""


class Style(NamedTuple):
    color: str
    linestyle: str
    marker: str | None


def parse_algorithm(label: str) -> str:
    """The algorithm a label names (first match of hireps, reps, cma_es, snes, xnes,
    pibb, bpg), else "?"."""
    low = label.lower()
    for name, pattern in _PATTERNS:
        if re.search(pattern, low):
            return name
    return UNKNOWN


def algorithm_of(point: dict) -> str:
    return point.get("algorithm") or parse_algorithm(point["label"])


def line_styles(points: list[dict]) -> dict[str, Style]:
    """{label: Style(color, linestyle, marker)}: one colour per algorithm, and the
    points of one algorithm numbered in order, the i-th getting LINESTYLES[i % 4] and,
    from the fifth on, a marker as well, so every (colour, linestyle, marker) differs."""
    styles, count, extra = {}, {}, {}
    for p in points:
        alg = algorithm_of(p)
        if alg in PALETTE:
            color = PALETTE[alg]
        else:
            color = extra.setdefault(alg, EXTRA_COLORS[len(extra) % len(EXTRA_COLORS)])
        i = count.get(alg, 0)
        count[alg] = i + 1
        marker = None if i < len(LINESTYLES) else MARKERS[(i // len(LINESTYLES) - 1) % len(MARKERS)]
        styles[p["label"]] = Style(color, LINESTYLES[i % len(LINESTYLES)], marker)
    return styles


def legend_label(point: dict, algorithms: set[str]) -> str:
    """The point's label, with its algorithm appended when the figure has several
    algorithms and the label does not name it (e.g. "1 sub-policy (REPS)")."""
    alg = algorithm_of(point)
    if len(algorithms) < 2 or alg == UNKNOWN or parse_algorithm(point["label"].split(": ")[-1]) == alg:
        return point["label"]
    return f"{point['label']} ({NAMES.get(alg, alg)})"


def per_seed(point: dict, metric: str) -> np.ndarray:
    """(S, T): the metric per seed and iteration, averaged over any trailing axes
    (stages, options)."""
    y = np.asarray(point["metrics"][metric], float)
    return y.reshape(y.shape[:2] + (-1,)).mean(axis=-1)


def clip_range(metric: str, y: np.ndarray) -> tuple[float, float] | None:
    """The range the band of `metric` is clipped to, from the per-seed data y (S, T):
    for bounded metrics (BOUNDED: active options, clip and success fractions) the
    [min, max] of y over seeds and iterations, which lies inside the feasible range
    ([1, options] for active options, [0, options] if the data has zeros; [0, 1] for
    fractions); None (no clip) for returns and everything else."""
    if metric in BOUNDED or np.asarray(y).dtype == bool:
        return float(np.min(y)), float(np.max(y))
    return None


def band(point: dict, metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, low, high) over seeds: mean ± std, clipped to `clip_range`."""
    y = per_seed(point, metric)
    mean, std = y.mean(axis=0), y.std(axis=0)
    lo, hi = mean - std, mean + std
    rng = clip_range(metric, y)
    if rng is not None:
        lo, hi = np.clip(lo, *rng), np.clip(hi, *rng)
    return mean, lo, hi


def _x(point: dict, T: int, unit: str) -> np.ndarray:
    it = np.arange(1, T + 1)
    return it * int(point["episodes_per_iteration"]) if unit == "episode" else it


def figure(points: list[dict], title: str = "", metrics=None, x: str = "iteration"):
    """The matplotlib Figure: one panel per metric (default: DEFAULT_METRICS present in
    every point; given: those present in some point), one line per point with its
    mean ± std band over seeds, x = 1..T iterations (or, with x="episode", episodes
    done = iteration × the point's `episodes_per_iteration`), integer x ticks."""
    if x == "episode" and not all("episodes_per_iteration" in p for p in points):
        x = "iteration"
    if metrics is None:
        shown = [m for m in DEFAULT_METRICS if all(m in p["metrics"] for p in points)]
    else:
        shown = [m for m in metrics if any(m in p["metrics"] for p in points)]
    if not shown:
        raise ValueError(f"none of the metrics {list(metrics or DEFAULT_METRICS)} in the points")
    styles = line_styles(points)
    algorithms = {algorithm_of(p) for p in points}
    fig, axes = plt.subplots(1, len(shown), figsize=(5.2 * len(shown), 3.9), squeeze=False)
    handles = {}
    for ax, metric in zip(axes[0], shown):
        for p in points:
            if metric not in p["metrics"]:
                continue
            s = styles[p["label"]]
            mean, lo, hi = band(p, metric)
            xs = _x(p, len(mean), x)
            (line,) = ax.plot(xs, mean, color=s.color, linestyle=s.linestyle, marker=s.marker,
                              markevery=max(1, len(xs) // 10), markersize=4, linewidth=1.6,
                              label=legend_label(p, algorithms))
            ax.fill_between(xs, lo, hi, color=s.color, alpha=0.13, linewidth=0)
            handles.setdefault(line.get_label(), line)
        for name, at in _events(points, x).items():
            ax.axvline(at, color="0.4", linestyle=(0, (1, 3)), linewidth=1)
            ax.annotate(name, (at, 1), xycoords=("data", "axes fraction"), xytext=(3, -3),
                        textcoords="offset points", va="top", fontsize=7, color="0.3")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if metric == "active_options":
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel(x)
        ax.set_ylabel(_ylabel(metric, points))
        ax.grid(alpha=0.3)
    ncol = min(len(handles), 4 if max(map(len, handles)) < 28 else 3)
    fig.legend(list(handles.values()), list(handles), loc="upper center", ncol=ncol,
               bbox_to_anchor=(0.5, 0.0), fontsize=8, handlelength=3.2, frameon=False)
    if title:
        fig.suptitle(textwrap.fill(title, width=int(70 * len(shown) ** 0.8)), fontsize=11)
    fig.tight_layout()
    return fig


def _ylabel(metric: str, points: list[dict]) -> str:
    label = METRICS.get(metric, metric)
    if metric.startswith("reward_eval") and points and all(p.get("setting") == "infinite" for p in points):
        label = "mean reward per decision, " + (
            "mean policy" if metric == "reward_eval" else "mean policy, last fifth of the evaluation")
    return textwrap.fill(label, width=34)


def _events(points: list[dict], unit: str) -> dict[str, float]:
    """Vertical marks shared by the points' configs (today: `task.block_at`)."""
    marks = {}
    for p in points:
        if p.get("block_at") is not None:
            it = float(p["block_at"]) + 0.5
            at = it * p["episodes_per_iteration"] if unit == "episode" else it
            marks.setdefault("blocked", at)
    return marks


def save_figure(fig, path: Path) -> Path:
    """Write `fig` as PNG to `path` with `store.atomic_write_bytes` (temp file in the
    same folder, then rename; permissions 0666 & ~umask)."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, dpi=110, format="png", bbox_inches="tight")
    finally:
        plt.close(fig)
    store.atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def learning_curves(points: list[dict], path: Path, title: str = "", metrics=None,
                    x: str = "iteration") -> Path:
    """Write `figure(points, title, metrics, x)` to `path` (PNG, atomic)."""
    return save_figure(figure(points, title=title, metrics=metrics, x=x), path)


def _read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def annotate(points: list[dict], run_dir: Path) -> list[dict]:
    """Add what the points' group configs say: algorithm (name; parsed from the
    label if the config is missing), options, setting, episodes_per_iteration
    (samples_per_iteration: episodes or rollouts), block_at and task (its name)."""
    out, cache = [], {}
    for p in points:
        if p["group"] not in cache:
            cache[p["group"]] = _read_toml(Path(run_dir) / p["group"] / "config.toml")
        cfg = cache[p["group"]]
        alg = cfg.get("algorithm", {})
        extra = {
            "algorithm": alg.get("name") or parse_algorithm(p["label"]),
            "options": alg.get("options"),
            "setting": cfg.get("setting", "episodic") if cfg else None,
            "episodes_per_iteration": cfg.get("samples_per_iteration"),
            "block_at": cfg.get("task", {}).get("block_at"),
            "task": cfg.get("task", {}).get("name"),
        }
        out.append({**p, **{k: v for k, v in extra.items() if v is not None}})
    return out


def run_title(run_dir: Path) -> str:
    """`description` (else `name`) of RUN_DIR/config.toml; where that file has neither
    (scripts/reproduce.py writes only the config file's name and the sweep there),
    those of the first group's resolved config; else the folder name."""
    run_dir = Path(run_dir)
    candidates = [run_dir / "config.toml"] + sorted(run_dir.glob("group_*/config.toml"))[:1]
    for path in candidates:
        cfg = _read_toml(path)
        if cfg.get("description") or cfg.get("name"):
            return str(cfg.get("description") or cfg.get("name"))
    return run_dir.name


def default_out(run_dirs: list[Path]) -> Path:
    """RUN_DIR/learning_curves.png for one folder; for several, a new file beside the
    first: PARENT/<name1>+<name2>....png (never over a folder's own figure)."""
    run_dirs = [Path(d) for d in run_dirs]
    if len(run_dirs) == 1:
        return run_dirs[0] / "learning_curves.png"
    return run_dirs[0].parent / ("+".join(d.name for d in run_dirs) + ".png")


def plot_runs(run_dirs: list[Path], out: Path | None = None, *, metrics=None,
              x: str = "iteration") -> Path:
    """Plot one or several run folders into one figure, titled by their configs'
    descriptions (joined by " vs "); default `out`: `default_out(run_dirs)`. With
    several folders each label starts with the folder name; folders of different tasks
    are plotted too, with a MixedTasksWarning (`warnings.warn`) naming each one's task."""
    points, tasks = [], {}
    for d in run_dirs:
        prefix = f"{Path(d).name}: " if len(run_dirs) > 1 else ""
        mine = annotate(store.load_run(Path(d)), Path(d))
        tasks[str(d)] = {p["task"] for p in mine if p.get("task")} or (
            {_read_toml(Path(d) / "config.toml").get("task", {}).get("name")} - {None})
        points += [{**p, "label": prefix + p["label"]} for p in mine]
    known = {d: t for d, t in tasks.items() if t}
    if len({frozenset(t) for t in known.values()}) > 1:
        shown = "; ".join(f"{d}: {', '.join(sorted(map(str, t)))}" for d, t in known.items())
        warnings.warn(f"the run folders are of different tasks ({shown}); their curves share one "
                      "axis per metric, though returns of different tasks are not comparable: plot "
                      "each folder on its own", MixedTasksWarning, stacklevel=2)
    if not points:
        raise FileNotFoundError(f"no finished results in {', '.join(map(str, run_dirs))}")
    title = " vs ".join(run_title(d) for d in run_dirs)
    return learning_curves(points, Path(out) if out else default_out(run_dirs), title=title,
                           metrics=metrics, x=x)
