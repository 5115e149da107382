"""Plots: colours per algorithm, line styles per variant, integer ticks, clipped
bands, titles from the config, default paths and file modes (no jax programs)."""

import json
import os

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_hex
from matplotlib.ticker import MaxNLocator

from hireps_jax.experiment import plots, store

S, T = 4, 12


def _metrics(n, options, rng, offset=0.0):
    active = rng.integers(1, options + 1, size=(n, S, T)).astype(np.int32)
    active[:, 0] = options  # all options at the start, some seeds drop to 1
    return {
        "reward_eval": (rng.normal(size=(n, S, T)) + offset).astype(np.float32),
        "reward": rng.normal(size=(n, S, T)).astype(np.float32),
        "active_options": active,
        "clipped": rng.uniform(0, 1, size=(n, S, T)).astype(np.float32) ** 4,
    }


def make_run(root, name, description="Fig 9.9: a test", with_group_configs=True, seed=0, task=None):
    """A run folder: hireps (2 variants, 5 options) and reps (2 variants), of `task`
    (a name; None: no task table)."""
    rng = np.random.default_rng(seed)
    run = root / name
    groups = [
        ("hireps", 5, ["alpha κ=0.8", "alpha κ=∞"]),  # labels that name no algorithm
        ("reps", 1, ["beta 1", "beta 2"]),
    ]
    record = {"status": "complete", "groups": []}
    for i, (alg, options, labels) in enumerate(groups):
        gdir = run / f"group_{i:03d}"
        store.write_npz(gdir / "metrics.npz", _metrics(len(labels), options, rng, offset=i))
        if with_group_configs:
            store.write_toml(gdir / "config.toml", {
                "name": name, "samples_per_iteration": 10,
                "algorithm": {"name": alg, "options": options},
                **({"task": {"name": task}} if task else {}),
            })
        record["groups"].append(
            {"dir": gdir.name, "points": [{"label": lab, "hp": {"kappa": 0.9}} for lab in labels]})
    store.write_toml(run / "config.toml", {"name": name, "description": description})
    store.write_json(run / "record.json", record)
    return run


def _points(run):
    return plots.annotate(store.load_run(run), run)


def test_line_styles_one_colour_per_algorithm_distinct_lines(tmp_path):
    points = _points(make_run(tmp_path, "exp"))
    styles = plots.line_styles(points)
    assert len(styles) == 4 and len(set(styles.values())) == 4
    assert styles["alpha κ=0.8"].color == styles["alpha κ=∞"].color == plots.PALETTE["hireps"]
    assert styles["beta 1"].color == styles["beta 2"].color == plots.PALETTE["reps"]
    assert styles["alpha κ=0.8"].linestyle != styles["alpha κ=∞"].linestyle
    assert styles["beta 1"].linestyle != styles["beta 2"].linestyle


def test_line_styles_many_variants_stay_distinct():
    points = [{"label": f"HiREPS kappa={k}", "metrics": {}} for k in range(11)]
    points += [{"label": "REPS", "metrics": {}}, {"label": "CMA-ES", "metrics": {}}]
    styles = plots.line_styles(points)
    assert len(set(styles.values())) == len(points)
    assert len({s.color for s in styles.values()}) == 3
    assert styles["HiREPS kappa=4"].marker is not None  # fifth variant: markers start


def test_algorithm_from_config_else_from_label(tmp_path):
    pts = _points(make_run(tmp_path, "a"))
    assert [plots.algorithm_of(p) for p in pts] == ["hireps", "hireps", "reps", "reps"]
    pts = _points(make_run(tmp_path, "b", with_group_configs=False))
    assert [plots.algorithm_of(p) for p in pts] == ["?"] * 4  # labels name none
    for label, alg in [("HiREPS κ=0.9", "hireps"), ("REPS", "reps"), ("CMA-ES init_std=1", "cma_es"),
                       ("NES init_std=0.1", "xnes"), ("PI^BB init_std=0.3", "pibb"), ("sNES", "snes")]:
        assert plots.parse_algorithm(label) == alg, label


def test_figure_lines_ticks_bands_title(tmp_path):
    run = make_run(tmp_path, "exp")
    points = _points(run)
    fig = plots.figure(points, title=plots.run_title(run),
                       metrics=["reward_eval", "active_options", "clipped"])
    try:
        assert fig._suptitle.get_text() == "Fig 9.9: a test"
        styles = plots.line_styles(points)
        for ax, metric in zip(fig.axes, ["reward_eval", "active_options", "clipped"]):
            assert isinstance(ax.xaxis.get_major_locator(), MaxNLocator)
            assert ax.xaxis.get_major_locator()._integer
            lines = ax.get_lines()
            assert len(lines) == 4
            seen = {(to_hex(ln.get_color()), ln.get_linestyle(), ln.get_marker()) for ln in lines}
            assert len(seen) == 4
            for ln, p in zip(lines, points):
                s = styles[p["label"]]
                assert to_hex(ln.get_color()) == s.color.lower()
                np.testing.assert_array_equal(ln.get_xdata(), np.arange(1, T + 1))
            bands = ax.collections
            assert len(bands) == 4
            for coll, p in zip(bands, points):
                y = plots.per_seed(p, metric)
                verts = coll.get_paths()[0].vertices[:, 1]
                if metric == "reward_eval":  # returns: not clipped, the full mean ± std
                    assert verts.max() == pytest.approx((y.mean(0) + y.std(0)).max(), rel=1e-6)
                else:
                    assert verts.min() >= y.min() - 1e-9 and verts.max() <= y.max() + 1e-9
                    if metric == "active_options":
                        assert verts.min() >= 1 and verts.max() <= p["options"]
                    else:
                        assert verts.min() >= 0 and verts.max() <= 1
        legend = fig.legends[0]
        assert len({t.get_text() for t in legend.get_texts()}) == 4
    finally:
        plt.close(fig)


def test_band_clip_needed_and_applied():
    y = np.array([[1, 1, 10], [1, 9, 10], [10, 1, 10]], float)  # (S, T)
    p = {"label": "x", "metrics": {"active_options": y, "reward": y}}
    mean, lo, hi = plots.band(p, "active_options")
    assert lo.min() >= 1 and hi.max() <= 10
    _, lo_r, hi_r = plots.band(p, "reward")
    assert lo_r.min() < 1 or hi_r.max() > 10  # unclipped: the clip above did something


def test_legend_names_algorithm_when_label_does_not(tmp_path):
    points = _points(make_run(tmp_path, "exp"))
    algs = {plots.algorithm_of(p) for p in points}
    assert plots.legend_label(points[0], algs) == "alpha κ=0.8 (HiREPS)"
    assert plots.legend_label({"label": "REPS", "algorithm": "reps"}, algs) == "REPS"
    assert plots.legend_label(points[0], {"hireps"}) == "alpha κ=0.8"


def test_plot_runs_one_folder_default_and_mode(tmp_path):
    run = make_run(tmp_path, "exp")
    old = os.umask(0o022)
    try:
        png = plots.plot_runs([run])
    finally:
        os.umask(old)
    assert png == run / "learning_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_mode & 0o777 == 0o644
    assert not list(run.glob(".*tmp*"))  # no temp file left behind


def test_plot_runs_several_folders_new_file_title(tmp_path, monkeypatch):
    a = make_run(tmp_path, "exp_a", description="Fig 1: A")
    b = make_run(tmp_path, "exp_b", description="Fig 2: B", seed=1)
    first = plots.plot_runs([a])
    before = (first.read_bytes(), first.stat().st_mtime_ns)
    titles = []
    real = plots.figure

    def spy(points, title="", **kw):
        titles.append(title)
        fig = real(points, title=title, **kw)
        titles.append([ln.get_label() for ln in fig.axes[0].get_lines()])
        return fig

    monkeypatch.setattr(plots, "figure", spy)
    old = os.umask(0o022)
    try:
        png = plots.plot_runs([a, b])
    finally:
        os.umask(old)
    assert png == tmp_path / "exp_a+exp_b.png" and png.exists()
    assert png.stat().st_mode & 0o777 == 0o644
    assert (first.read_bytes(), first.stat().st_mtime_ns) == before
    assert titles[0] == "Fig 1: A vs Fig 2: B"
    labels = titles[1]
    assert len(labels) == 8 and len(set(labels)) == 8
    assert all(lab.startswith(("exp_a: ", "exp_b: ")) for lab in labels)


def test_plot_runs_of_different_tasks_warns_naming_them(tmp_path):
    import warnings

    a = make_run(tmp_path, "a", task="puddle")
    b = make_run(tmp_path, "b", task="puddle", seed=1)
    c = make_run(tmp_path, "c", task="fivelink", seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", plots.MixedTasksWarning)
        plots.plot_runs([a, b])  # one task: no warning
    with pytest.warns(plots.MixedTasksWarning, match="different tasks") as caught:
        png = plots.plot_runs([a, c])
    assert png.exists()  # still plotted
    message = str(caught[0].message)
    assert f"{a}: puddle" in message and f"{c}: fivelink" in message


def test_run_title_falls_back(tmp_path):
    run = make_run(tmp_path, "exp")
    store.write_toml(run / "config.toml", {"config": "x.toml"})  # as scripts/reproduce.py writes it
    store.write_toml(run / "group_000" / "config.toml", {"name": "exp", "description": "Fig 2.9: G"})
    assert plots.run_title(run) == "Fig 2.9: G"
    (run / "config.toml").unlink()
    for g in run.glob("group_*/config.toml"):
        g.unlink()
    assert plots.run_title(run) == "exp"


def test_episode_axis(tmp_path):
    points = _points(make_run(tmp_path, "exp"))
    fig = plots.figure(points, metrics=["reward_eval"], x="episode")
    try:
        ax = fig.axes[0]
        np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), np.arange(1, T + 1) * 10)
        assert ax.get_xlabel() == "episode"
        assert ax.xaxis.get_major_locator()._integer
    finally:
        plt.close(fig)


def test_record_format_matches_store(tmp_path):
    run = make_run(tmp_path, "exp")
    record = json.loads((run / "record.json").read_text())
    assert [len(g["points"]) for g in record["groups"]] == [2, 2]
    assert store.load_run(run)[0]["metrics"]["reward"].shape == (S, T)
