"""Run folders: atomic writes, checkpoints, the JSON record, and loading back.

    RUN_DIR/
      config.toml            the config as given, with the sweep that was run
      record.json            versions, git commit, device, wall time, the points
      group_000/config.toml  the resolved config of one compiled group
      group_000/metrics.npz  metrics (P, S, T, ...) for the group's sweep points
      group_000/checkpoint.npz  while running: carry + metrics so far
      learning_curves.png    mean ± std over seeds
"""

from __future__ import annotations

import io
import json
import os
import platform
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path

import jax
import numpy as np

PACKAGES = ("jax", "jaxlib", "optax", "jaxopt", "evosax", "chex", "numpy", "scipy", "mujoco", "mujoco-mjx")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_jsonable) + "\n").encode())


def write_toml(path: Path, obj: dict) -> None:
    import tomli_w  # only needed here (keeps the runner importable without it)

    atomic_write_bytes(path, tomli_w.dumps(_drop_none(obj)).encode())


def write_npz(path: Path, arrays: dict) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def read_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def save_checkpoint(path: Path, start: int, carry, metrics: dict, seeds, hp: dict) -> None:
    leaves = jax.tree.leaves(carry)
    arrays = {f"carry_{i}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update({f"metric_{k}": v for k, v in metrics.items()})
    arrays.update({f"hp_{k}": np.asarray(v) for k, v in hp.items()})
    arrays["start"] = np.asarray(start)
    arrays["seeds"] = np.asarray(seeds)
    write_npz(path, arrays)


def load_checkpoint(path: Path, template, seeds, hp: dict):
    """(start, carry, metrics) from a checkpoint written for the same seeds and hp."""
    data = read_npz(path)
    same = np.array_equal(data["seeds"], np.asarray(seeds)) and all(
        f"hp_{k}" in data and np.array_equal(data[f"hp_{k}"], np.asarray(v)) for k, v in hp.items()
    )
    if not same:
        raise ValueError(
            f"{path} was written for other seeds or hyperparameters; delete it or choose "
            "another --out directory"
        )
    treedef = jax.tree.structure(template)
    leaves = [data[f"carry_{i}"] for i in range(treedef.num_leaves)]
    metrics = {k[len("metric_"):]: v for k, v in data.items() if k.startswith("metric_")}
    return int(data["start"]), jax.tree.unflatten(treedef, leaves), metrics


def environment_record() -> dict:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    device = jax.devices()[0]
    return {
        "versions": versions,
        "python": platform.python_version(),
        "commit": git_commit(),
        "device": {"platform": device.platform, "kind": device.device_kind, "count": jax.device_count()},
        "host": {"machine": platform.machine(), "cpus": os.cpu_count(), "cpu": cpu_model()},
    }


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parent,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def load_run(run_dir: Path) -> list[dict]:
    """The points of a finished run: [{label, group, hp, metrics (S, T, ...)}]."""
    run_dir = Path(run_dir)
    record_path = run_dir / "record.json"
    if not record_path.exists():
        raise FileNotFoundError(f"{run_dir}: no record.json; is this a run folder?")
    record = json.loads(record_path.read_text())
    points = []
    for group in record["groups"]:
        path = run_dir / group["dir"] / "metrics.npz"
        if not path.exists():
            continue
        metrics = read_npz(path)
        for i, point in enumerate(group["points"]):
            points.append(
                {**point, "group": group["dir"], "metrics": {k: v[i] for k, v in metrics.items()}}
            )
    return points


def _jsonable(x):
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _drop_none(obj):
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj]
    return obj


def load_run_record(run_dir: Path) -> dict:
    return json.loads((Path(run_dir) / "record.json").read_text())
