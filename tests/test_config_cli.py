"""Config validation messages, sweep planning, and a CLI run end to end."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hireps_jax.experiment import config, store, sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = """
name = "t"
seeds = 2
iterations = 4
samples_per_iteration = 10
chunk = 2
[task]
name = "bimodal"
[algorithm]
name = "hireps"
options = 2
[hyperparameters]
epsilon = 1.0
"""


def write(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(tmp_path, text, overrides=None):
    with pytest.raises(config.ConfigError) as err:
        config.load(write(tmp_path, text), overrides)
    return str(err.value)


def test_valid_config_loads(tmp_path):
    cfg = config.load(write(tmp_path, BASE))
    assert cfg.algorithm.options == 2 and cfg.task.name == "bimodal"


def test_malformed_toml(tmp_path):
    assert "malformed TOML" in error_of(tmp_path, "name = \n[task")


def test_missing_file(tmp_path):
    with pytest.raises(config.ConfigError, match="no such config file"):
        config.load(tmp_path / "nope.toml")


def test_unknown_task_lists_registered(tmp_path):
    msg = error_of(tmp_path, BASE.replace('name = "bimodal"', 'name = "bimodel"'))
    assert "task.name" in msg and "puddle" in msg and "bimodal" in msg


def test_unknown_task_param_named(tmp_path):
    msg = error_of(tmp_path, BASE.replace('name = "bimodal"', 'name = "bimodal"\nwobble = 3'))
    assert "wobble" in msg


def test_unknown_key_named(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", "options = 2\noptoins = 3"))
    assert "algorithm.optoins" in msg and "unknown key" in msg


def test_wrong_type_named(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", 'options = "two"'))
    assert "algorithm.options" in msg and "integer" in msg


def test_epsilon_must_be_positive(tmp_path):
    msg = error_of(tmp_path, BASE.replace("epsilon = 1.0", "epsilon = 0.0"))
    assert "hyperparameters.epsilon" in msg and "greater than 0" in msg


def test_zero_options(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", "options = 0"))
    assert "algorithm.options" in msg


def test_literal_lists_allowed_values(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", 'options = 2\nassignment = "fuzzy"'))
    assert "algorithm.assignment" in msg and "'soft'" in msg and "'hard'" in msg


def test_too_few_samples(tmp_path):
    msg = error_of(tmp_path, BASE.replace("options = 2", "options = 2\nmin_samples_per_option = 6"))
    assert "samples_per_iteration = 10" in msg and "min_samples_per_option" in msg


def test_bad_override_in_variant(tmp_path):
    text = BASE + '\n[variants.bad]\n"algorithm.solver" = "bfgs"\n'
    cfg = config.load(write(tmp_path, text))
    with pytest.raises(config.ConfigError, match=r"variants.bad.*algorithm.solver"):
        config.variants(cfg)


def test_parse_value():
    assert config.parse_value("0.5") == 0.5
    assert config.parse_value("inf") == float("inf")
    assert config.parse_value("3") == 3
    assert config.parse_value("hard") == "hard"
    assert config.parse_values("0.8,0.9") == [0.8, 0.9]
    assert config.parse_values("[0, 1],[1.5, 0]") == [[0, 1], [1.5, 0]]  # commas inside lists
    assert config.parse_values("soft,hard") == ["soft", "hard"]


def test_sweep_groups_numeric_values_together(tmp_path):
    cfg = config.load(write(tmp_path, BASE))
    groups = sweep.plan(cfg, {"hyperparameters.kappa": [0.8, 0.9], "algorithm.options": [1, 3]})
    assert len(groups) == 2  # one compiled program per options value
    assert [len(g.points) for g in groups] == [2, 2]
    assert {p.hp["kappa"] for p in groups[0].points} == {0.8, 0.9}
    assert {p.cfg.algorithm.options for p in groups[1].points} == {3}


def test_sweep_results_match_separate_runs(tmp_path):
    """A sweep point batched with others equals the same point run alone."""
    cfg = config.load(write(tmp_path, BASE))
    both = sweep.plan(cfg, {"hyperparameters.kappa": [0.8, float("inf")]})
    alone = sweep.plan(cfg, {"hyperparameters.kappa": [float("inf")]})
    (m_both,), _ = sweep.execute(both, 2, None, progress=False)
    (m_alone,), _ = sweep.execute(alone, 2, None, progress=False)
    np.testing.assert_allclose(m_both["reward"][1], m_alone["reward"][0], rtol=1e-6)


def test_resume_after_interrupt(tmp_path, monkeypatch):
    """Interrupt after the first chunk, rerun the same command: same numbers as uninterrupted."""
    cfg = config.load(write(tmp_path, BASE))
    (ref,), _ = sweep.execute(sweep.plan(cfg), 2, tmp_path / "ref", progress=False)

    real_save = store.save_checkpoint
    calls = {"n": 0}

    def save_then_die(*args, **kwargs):
        real_save(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(store, "save_checkpoint", save_then_die)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        sweep.execute(sweep.plan(cfg), 2, out, progress=False)
    assert (out / "group_000" / "checkpoint.npz").exists()
    assert not (out / "group_000" / "metrics.npz").exists()
    monkeypatch.setattr(store, "save_checkpoint", real_save)
    (resumed,), record = sweep.execute(sweep.plan(cfg), 2, out, progress=False)
    assert record["status"] == "complete"
    for key in ("reward", "reward_eval", "eta"):
        np.testing.assert_array_equal(resumed[key], ref[key])


def test_cli_run_end_to_end(tmp_path):
    path = write(tmp_path, BASE + '\n[variants.REPS]\n"algorithm.name" = "reps"\n'
                 '"algorithm.options" = 1\n[variants.HiREPS]\n')
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "hireps_jax.cli", "run", str(path), "--seeds", "2",
         "--out", str(out), "--no-progress"],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    record = json.loads((out / "record.json").read_text())
    assert record["status"] == "complete" and record["seeds"] == 2
    assert record["versions"]["jax"] and "commit" in record and "wall_time_s" in record
    assert (out / "learning_curves.png").stat().st_size > 0
    points = store.load_run(out)
    assert [p["label"] for p in points] == ["REPS", "HiREPS"]
    assert points[0]["metrics"]["reward_eval"].shape == (2, 4)


def test_cli_reports_config_error(tmp_path):
    path = write(tmp_path, BASE.replace("epsilon = 1.0", "epsilon = -1.0"))
    proc = subprocess.run(
        [sys.executable, "-m", "hireps_jax.cli", "run", str(path), "--no-progress"],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "hyperparameters.epsilon" in proc.stderr and "Traceback" not in proc.stderr


def test_cli_tasks_lists_registry():
    proc = subprocess.run(
        [sys.executable, "-m", "hireps_jax.cli", "tasks"], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.returncode == 0
    for name in ("bimodal", "puddle", "tetherball-planar", "reaching"):
        assert name in proc.stdout


def _bo_direct_only(tmp_path, **top):
    """configs/arl_fivelink.toml with only its BO-direct variant (its own iterations = 50)."""
    import tomllib

    raw = tomllib.loads((ROOT / "configs" / "arl_fivelink.toml").read_text())
    raw["variants"] = {"BO-direct": raw["variants"]["BO-direct"]}
    raw.update(top)
    path = tmp_path / "bo.toml"
    store.write_toml(path, raw)
    return path, raw


def test_iterations_override_reaches_the_bo_direct_variant(tmp_path):
    """--iterations (an override of `iterations`) sets every variant's iterations, also a
    variant's own `"iterations" = 50` (BO-direct), in the plan, the run and the stored config."""
    fivelink = ROOT / "configs" / "arl_fivelink.toml"
    assert config.variants(config.load(fivelink))["BO-direct"].iterations == 50
    assert {v.iterations for v in config.variants(config.load(fivelink, {"iterations": 5})).values()} == {5}
    path, raw = _bo_direct_only(tmp_path, seeds=1, samples_per_iteration=4)
    overrides = {"iterations": 2}
    cfg = config.load(path, overrides)
    groups = sweep.plan(cfg)
    assert [p.label for g in groups for p in g.points] == ["BO-direct"] and groups[0].cfg.iterations == 2
    for key, value in overrides.items():  # the config the CLI writes to RUN_DIR/config.toml
        config.set_dotted(raw, key, value)
    (metrics,), record = sweep.execute(groups, 1, tmp_path / "run", progress=False, base=raw)
    assert metrics["queries"].shape == (1, 1, 2)  # 2 iterations, one rating each
    np.testing.assert_array_equal(metrics["queries"][0, 0], [1, 2])
    assert record["groups"][0]["iterations_done"] == 2
    stored = config.load(tmp_path / "run" / "config.toml")
    assert config.variants(stored)["BO-direct"].iterations == 2


def test_a_variant_keeps_its_own_value_of_an_overridden_key_and_is_warned_of(tmp_path):
    text = BASE + '\n[variants."κ=∞"]\n"hyperparameters.kappa" = inf\n[variants.plain]\n'
    cfg = config.load(write(tmp_path, text), {"hyperparameters.kappa": 0.5})
    points = {p.label: p.cfg for g in sweep.plan(cfg) for p in g.points}
    assert {k: p.hyperparameters.kappa for k, p in points.items()} == {"κ=∞": float("inf"), "plain": 0.5}
    (msg,) = [w for w in config.warnings(points) if "override" in w]
    assert "hyperparameters.kappa = 0.5" in msg and "'κ=∞' (inf)" in msg and "plain" not in msg
    assert not config.warnings({p.label: p.cfg for g in sweep.plan(config.load(write(tmp_path, text)))
                                for p in g.points})


def test_labels_state_the_values_the_points_have(tmp_path):
    """A variant named by a value of the base config (puddle's "HiREPS bounded (κ=0.9)") is
    renamed by the value it runs with; names that state their own values stay."""
    text = BASE.replace("epsilon = 1.0", "epsilon = 1.0\nkappa = 0.9") + (
        '\n[variants."HiREPS bounded (κ=0.9)"]\n[variants."HiREPS κ=∞, λ = 1.1"]\n'
        '"hyperparameters.kappa" = inf\n[variants."ε=1.0"]\n')
    labels = lambda cfg, grid=None: [p.label for g in sweep.plan(cfg, grid) for p in g.points]  # noqa: E731
    path = write(tmp_path, text)
    assert labels(config.load(path)) == ["HiREPS bounded (κ=0.9)", "HiREPS κ=∞, λ = 1.1", "ε=1.0"]
    assert labels(config.load(path, {"hyperparameters.kappa": 1.5, "hyperparameters.epsilon": 0.5})) == [
        "HiREPS bounded (κ=1.5)", "HiREPS κ=∞, λ = 1.1", "ε=0.5"]
    assert labels(config.load(path), {"hyperparameters.kappa": [0.7]}) == [
        "HiREPS bounded (κ=0.7) kappa=0.7", "HiREPS κ=0.7, λ = 1.1 kappa=0.7", "ε=1.0 kappa=0.7"]
    arl = config.load(ROOT / "configs" / "arl_fivelink.toml")  # κ: hyperparameters.kappa or arl.epd_kappa
    assert config.relabel("EPD κ=0.02", arl) == "EPD κ=0.02"  # states epd_kappa
    assert config.relabel("EPD κ=0.05", arl) == "EPD κ=0.05"  # neither: ambiguous, left alone
    assert config.relabel("λ=2.0 epd_kappa=0.1", arl) == "λ=1.1 epd_kappa=0.02"


def _cli(*args, columns=200):
    from typer.testing import CliRunner

    from hireps_jax.cli import app

    result = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": str(columns)})
    return result.exit_code, result.output


def test_rate_refuses_a_config_that_is_not_a_rating_config_by_name(tmp_path):
    code, output = _cli("rate", ROOT / "configs" / "puddle.toml")
    assert code == 2
    assert f"{ROOT / 'configs' / 'puddle.toml'}: not a rating config" in output
    assert 'setting = "arl"' in output and '"episodic"' in output and "[arl] table" not in output


def test_rate_needs_a_known_variant_of_a_config_with_several(tmp_path):
    path = ROOT / "configs" / "arl_fivelink.toml"
    code, output = _cli("rate", path)
    assert code == 2 and "pass --variant with one of: EPD, PI, EI, GP-UCB, GP-Hedge, BO-direct" in output
    code, output = _cli("rate", path, "--variant", "made-up")
    assert code == 2 and "--variant 'made-up' is not one of the config's variants: EPD, PI" in output
    assert "bo-direct" not in output  # no other variant is checked
    code, output = _cli("rate", ROOT / "configs" / "arl_fivelink_person.toml", "--variant", "PI")
    assert code == 2 and "the config has no variants" in output


def test_rate_plans_only_the_chosen_variant(tmp_path):
    """`hireps rate configs/arl_fivelink.toml --variant PI` (the README's command): the
    BO-direct variant, which refuses a person as its rater, is neither checked nor built."""
    import tomllib

    from hireps_jax.arl import web

    path = ROOT / "configs" / "arl_fivelink.toml"
    overrides = {"arl.rater": "person", "chunk": 1}  # what `hireps rate` sets
    raw = web.rated_config(tomllib.loads(path.read_text()), overrides, "PI", str(path))
    groups = sweep.plan(config.validate(raw, overrides, source=str(path)), source=str(path))
    groups, server = web.attach(groups, tmp_path, port=0)
    server._server.server_close()
    [group] = groups
    assert [p.label for p in group.points] == ["PI"]
    assert group.cfg.arl.rater == "person" and group.cfg.arl.acquisition == "pi"
    assert group.experiment.ask == server.session.ask and server.session.run.startswith("arl_fivelink/PI/")


def test_rate_takes_a_variant_whose_label_an_override_corrects(tmp_path):
    """`--variant "λ=1.1" --set arl.lam=1.7`: the variant is picked by its name in the file,
    and the point it plans is called by the value it runs."""
    import tomllib

    from hireps_jax.arl import web

    path = ROOT / "configs" / "arl_fivelink_pi.toml"
    overrides = {"arl.rater": "person", "chunk": 1, "arl.lam": 1.7}
    raw = web.rated_config(tomllib.loads(path.read_text()), overrides, "λ=1.1", str(path))
    groups = sweep.plan(config.validate(raw, overrides, source=str(path)), source=str(path))
    groups, server = web.attach(groups, tmp_path, port=0)
    server._server.server_close()
    [group] = groups
    assert [p.label for p in group.points] == ["λ=1.7"] and group.cfg.arl.lam == 1.7


def test_help_shows_brackets_and_whole_sentences():
    for command in ("run", "sweep"):
        code, output = _cli(command, "--help")
        assert code == 0 and "pip install 'hireps-jax[ray]'" in output, output
    code, output = _cli("--help")
    line = next(x for x in output.splitlines() if " rate " in x)
    assert "Active reward learning rated by a person on a local web page (one seed)." in line
    code, output = _cli("rate", "--help")  # the details as paragraphs, not the source's lines
    assert "Prints the page's address. A config with several variants needs --variant" in output


def test_tasks_shows_a_repeated_interval_once_with_its_count():
    from hireps_jax.cli import _box

    assert _box([-1.0] * 3 + [0.0], [1.0] * 3 + [2.0]) == "[-1, 1] x 3, [0, 2]"
    assert _box([-1.0], [1.0]) == "[-1, 1]"
    code, output = _cli("tasks")
    assert code == 0
    lines = output.splitlines()
    box = lines[next(i for i, x in enumerate(lines) if x.startswith("fivelink ")) + 2]
    assert box.strip() == "action box: [-3.14159, 3.14159] x 100"  # the 100 DMP weights


def test_the_cli_starts_without_jax(tmp_path):
    """`hireps --help`, a typo or a missing config answer without importing jax (seconds of
    start-up); `from hireps_jax import EpisodicTask` still works."""
    code = ("import sys; from typer.testing import CliRunner; import hireps_jax.cli as cli; "
            "assert 'jax' not in sys.modules, 'import'; r = CliRunner(); "
            "assert r.invoke(cli.app, ['--help']).exit_code == 0; "
            "x = r.invoke(cli.app, ['run', 'nonexistent.toml']); "
            "assert x.exit_code == 2 and 'no such config file' in x.output, x.output; "
            "assert r.invoke(cli.app, ['rnu']).exit_code == 2; "
            "assert 'jax' not in sys.modules, 'commands'; "
            "from hireps_jax import EpisodicTask; print(EpisodicTask.__module__)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "hireps_jax.task"


def test_a_failed_host_callback_is_reported_by_its_own_exception():
    import jax
    import jax.numpy as jnp

    from hireps_jax import cli

    def rater(x):
        raise TimeoutError("no rating of query 3 within 300 s; the 3 ratings so far are stored")

    f = jax.jit(lambda x: jax.pure_callback(rater, jax.ShapeDtypeStruct((), jnp.float32), x))
    with pytest.raises(jax.errors.JaxRuntimeError) as err:
        f(1.0).block_until_ready()
    assert cli._runtime_cause(err.value) == "TimeoutError: no rating of query 3 within 300 s; the 3 ratings so far are stored"
    assert cli._runtime_cause(jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: out of memory\nmore")) == \
        "RESOURCE_EXHAUSTED: out of memory"
