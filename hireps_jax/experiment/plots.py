"""Learning-curve plots: mean ± std over seeds, as in the thesis figures."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hireps_jax.experiment import store  # noqa: E402

METRICS = {
    "reward_eval": "return of the mean policy",
    "reward": "mean return of the samples",
    "active_options": "active options (mean over stages)",
}


def learning_curves(points: list[dict], path: Path, title: str = "") -> Path:
    """One panel per metric present; one line per point (label)."""
    shown = [m for m in METRICS if all(m in p["metrics"] for p in points)]
    fig, axes = plt.subplots(1, len(shown), figsize=(5.2 * len(shown), 3.8), squeeze=False)
    for ax, metric in zip(axes[0], shown):
        for p in points:
            y = np.asarray(p["metrics"][metric], float)  # (S, T) or (S, T, stages)
            y = y.reshape(y.shape[:2] + (-1,)).mean(axis=-1)
            mean, std = y.mean(axis=0), y.std(axis=0)
            x = np.arange(1, y.shape[-1] + 1)
            ax.plot(x, mean, label=p["label"])
            ax.fill_between(x, mean - std, mean + std, alpha=0.2)
        ax.set_xlabel("iteration")
        ax.set_ylabel(METRICS[metric])
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_runs(run_dirs: list[Path], out: Path | None = None) -> Path:
    """Plot one or several run folders into one figure (default: in the first folder)."""
    points = []
    for d in run_dirs:
        prefix = f"{Path(d).name}: " if len(run_dirs) > 1 else ""
        points += [{**p, "label": prefix + p["label"]} for p in store.load_run(Path(d))]
    if not points:
        raise FileNotFoundError(f"no finished results in {', '.join(map(str, run_dirs))}")
    out = out or Path(run_dirs[0]) / "learning_curves.png"
    return learning_curves(points, out, title=", ".join(Path(d).name for d in run_dirs))
