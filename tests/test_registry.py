"""Tasks are plugins of the core: they register through the `hireps_jax.tasks`
entry point group, the core never imports the built-in task package, and a
user's own package shows up in `hireps tasks` and configs without editing ours."""

import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hireps_jax import registry

ROOT = Path(__file__).resolve().parents[1]


def test_core_never_imports_the_task_package():
    offenders = []
    for path in (ROOT / "hireps_jax").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.relative_to(ROOT)}: {n}" for n in names
                          if n.split(".")[0] in ("envs", "hireps_envs")]
    assert not offenders


def test_builtin_tasks_come_from_the_entry_point():
    from importlib import metadata

    (ep,) = [e for e in metadata.entry_points(group=registry.ENTRY_POINT_GROUP) if e.name == "builtin"]
    assert ep.value == "hireps_envs:register_tasks"
    assert {"puddle", "pendulum", "hockey"} <= set(registry.list_tasks())


def test_wrong_typed_and_unknown_parameters_name_the_field():
    with pytest.raises(registry.TaskParamError, match=r"parameter 'sigma_r' must be tuple.*got 'abc'"):
        registry.make("bimodal", sigma_r="abc")
    with pytest.raises(registry.TaskParamError, match=r"no parameter 'sigmar'.*allowed: .*sigma_r"):
        registry.make("bimodal", sigmar=(1.0, 1.0))
    assert registry.make("bimodal", sigma_r=[2, 1]).sigma_r == (2.0, 1.0)  # TOML lists, ints


def test_a_builtin_name_cannot_be_taken_over():
    """register() loads the plugins first: taking a built-in name fails at once
    instead of knocking the built-in tasks registered after it out of the registry."""
    before = set(registry.list_tasks())
    with pytest.raises(ValueError, match="'pendulum' is already registered"):
        registry.register("pendulum", object)
    assert set(registry.list_tasks()) == before


@pytest.fixture
def user_package(tmp_path):
    """An installed-looking distribution `mytasks` with one episodic task, declared
    through the entry point group (a dist-info folder on sys.path)."""
    (tmp_path / "mytasks.py").write_text(textwrap.dedent('''
        import dataclasses
        import jax.numpy as jnp
        from hireps_jax import EpisodicTask

        @dataclasses.dataclass(frozen=True)
        class Target(EpisodicTask):
            """Reach a user-chosen target."""
            action_dim: int = 2
            target: float = 0.5

            def reward(self, key, task_state, context, action, iteration):
                return -jnp.sum((action - self.target) ** 2)

        def register_tasks():
            from hireps_jax.registry import register
            register("user-target", Target)
    '''))
    dist = tmp_path / "mytasks-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mytasks\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[hireps_jax.tasks]\nmine = mytasks:register_tasks\n")
    return tmp_path


def test_user_package_appears_in_hireps_tasks_and_runs(user_package, tmp_path):
    env = {**os.environ, "PYTHONPATH": f"{user_package}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    tasks = subprocess.run([sys.executable, "-m", "hireps_jax.cli", "tasks"], capture_output=True,
                           text=True, env=env, cwd=tmp_path)
    assert tasks.returncode == 0, tasks.stderr
    assert "user-target" in tasks.stdout and "Reach a user-chosen target." in tasks.stdout
    assert "puddle" in tasks.stdout  # the built-in tasks are still there
    cfg = tmp_path / "c.toml"
    cfg.write_text('name = "u"\nseeds = 1\niterations = 2\nsamples_per_iteration = 8\n'
                   '[task]\nname = "user-target"\ntarget = 1\n[algorithm]\nname = "reps"\n')
    run = subprocess.run([sys.executable, "-m", "hireps_jax.cli", "run", str(cfg), "--out",
                          str(tmp_path / "out"), "--no-progress"], capture_output=True, text=True,
                         env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "group_000" / "metrics.npz").exists()


def test_gymnasium_finds_the_envs_without_a_prior_import(tmp_path):
    code = ("import gymnasium; env = gymnasium.make('hireps_jax.gym:hireps/Pendulum-v0'); "
            "obs, _ = env.reset(seed=0); print(type(env.unwrapped).__name__, obs.shape)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["StepTaskEnv", "(2,)"]
