"""Run folders: atomic writes, checkpoints, the JSON record, and loading back.

    RUN_DIR/
      config.toml              the config as given, with the sweep and overrides run
      record.json              status, versions, git commit, device, wall time, the groups
      group_000/config.toml    the resolved config of one compiled group
      group_000/identity.json  everything that determines its numbers (see sweep.identity)
      group_000/metrics.npz    metrics (P, S, T, ...) for the group's sweep points
      group_000/checkpoint.npz while running: carry + metrics so far, with the identity
      group_000/seeds_LLLLL-HHHHH/  the ray backend's seed parts of a split group (the
                               same files), until joined into group_000/metrics.npz
      learning_curves.png      mean ± std over seeds

Every file is written to a temporary file in the same folder and renamed, with
the permissions the umask gives; a write that fails raises RunFolderError
naming the file.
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

# the packages whose versions can change a run's numbers (part of a group's identity)
PACKAGES = (
    "jax", "jaxlib", "jax-cuda12-plugin", "jax-cuda12-pjrt", "jax-cuda13-plugin", "jax-cuda13-pjrt",
    "optax", "jaxopt", "evosax", "chex", "numpy", "scipy", "mujoco", "mujoco-mjx",
)


class RunFolderError(RuntimeError):
    """A run folder cannot be written, or holds another run."""


def _umask() -> int:
    """The process umask, read without changing it (another thread may be creating
    files); os.umask's set-and-restore only where /proc does not say."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~_umask())  # mkstemp's 0600 would hide results
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise RunFolderError(f"cannot write {path}: {err.strerror or err}") from None
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, obj) -> None:
    """Strict JSON: ±inf and nan become the strings "inf", "-inf", "nan"."""
    text = json.dumps(jsonable(obj), indent=2, allow_nan=False)
    atomic_write_bytes(path, (text + "\n").encode())


def jsonable(obj):
    """obj with numpy scalars/arrays as Python values, tuples as lists and
    non-finite floats as strings (what write_json stores)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return "nan" if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)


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


def save_checkpoint(path: Path, start: int, carry, metrics: dict, identity: dict) -> None:
    leaves = jax.tree.leaves(carry)
    arrays = {f"carry_{i}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update({f"metric_{k}": v for k, v in metrics.items()})
    arrays["start"] = np.asarray(start)
    arrays["identity"] = np.asarray(canonical(identity))
    write_npz(path, arrays)


def load_checkpoint(path: Path, treedef, identity: dict):
    """(start, carry leaves as a pytree of `treedef`, metrics) of a checkpoint
    written by the run of exactly this identity (RunFolderError otherwise)."""
    data = read_npz(path)
    stored = json.loads(str(data["identity"])) if "identity" in data else {}
    diff = differences(stored, jsonable(identity))
    if diff or treedef.num_leaves != sum(k.startswith("carry_") for k in data):
        shown = "; ".join(diff) or "its state has another structure"
        raise RunFolderError(f"{path} belongs to another run ({shown})")
    leaves = [data[f"carry_{i}"] for i in range(treedef.num_leaves)]
    metrics = {k[len("metric_"):]: v for k, v in data.items() if k.startswith("metric_")}
    return int(data["start"]), jax.tree.unflatten(treedef, leaves), metrics


def checkpoint_start(path: Path) -> int:
    """The iteration a checkpoint resumes at (0 if there is none)."""
    try:
        with np.load(path) as f:
            return int(f["start"])
    except (OSError, KeyError, ValueError):
        return 0


def canonical(obj) -> str:
    """A JSON text of obj that is equal for equal content."""
    return json.dumps(jsonable(obj), sort_keys=True, allow_nan=False)


def differences(stored, now, prefix="") -> list[str]:
    """'key: stored → now' for every leaf that differs between two JSON values."""
    if isinstance(stored, dict) and isinstance(now, dict):
        out = []
        for k in sorted(set(stored) | set(now), key=str):
            key = f"{prefix}.{k}" if prefix else str(k)
            if k not in stored:
                out.append(f"{key}: (absent) → {now[k]!r}")
            elif k not in now:
                out.append(f"{key}: {stored[k]!r} → (absent)")
            else:
                out += differences(stored[k], now[k], key)
        return out
    if isinstance(stored, list) and isinstance(now, list) and any(
        isinstance(x, (dict, list)) for x in stored + now
    ):
        out = [d for i, (a, b) in enumerate(zip(stored, now)) for d in differences(a, b, f"{prefix}[{i}]")]
        out += [f"{prefix}[{i}]: (absent) → {_short(b)}" for i, b in enumerate(now) if i >= len(stored)]
        out += [f"{prefix}[{i}]: {_short(a)} → (absent)" for i, a in enumerate(stored) if i >= len(now)]
        return out
    return [] if stored == now else [f"{prefix or '<root>'}: {_short(stored)} → {_short(now)}"]


def _short(x) -> str:
    text = repr(x)
    return text if len(text) <= 60 else text[:57] + "..."


def environment_record() -> dict:
    device = jax.devices()[0]
    return {
        "versions": package_versions(),
        "python": platform.python_version(),
        "commit": git_commit(),
        "device": {"platform": device.platform, "kind": device.device_kind, "count": jax.device_count()},
        "host": {"machine": platform.machine(), "cpus": os.cpu_count(), "cpu": cpu_model()},
    }


def package_versions() -> dict[str, str | None]:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def git_commit() -> str:
    """$HIREPS_JAX_COMMIT if set (an installed copy run from another tree, whose git
    metadata would name the wrong commit), else the checkout's short commit
    (+"-dirty"), else "unknown"."""
    if os.environ.get("HIREPS_JAX_COMMIT"):
        return os.environ["HIREPS_JAX_COMMIT"]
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
    record = load_run_record(run_dir)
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


def _drop_none(obj):
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj]
    return obj


def load_run_record(run_dir: Path) -> dict:
    path = Path(run_dir) / "record.json"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir}: no record.json; is this a run folder?")
    return json.loads(path.read_text())
