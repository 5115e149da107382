"""The interval and verdict helpers of scripts/reproduce.py against published values."""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import reproduce as R  # noqa: E402
from hireps_jax.experiment import verdicts as V  # noqa: E402


def seeds(k, n):
    return np.arange(n) < k


@pytest.mark.parametrize("k, n, lo, hi", [  # Newcombe (1998a), Stat. Med. 17, Table I, method 3
    (81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611), (1, 29, 0.0061, 0.1718)])
def test_wilson_matches_newcombe(k, n, lo, hi):
    est = V.wilson(k, n)
    assert est.value == pytest.approx(k / n)
    assert (est.lo, est.hi) == pytest.approx((lo, hi), abs=1e-4)


@pytest.mark.parametrize("a, b, lo, hi", [  # Newcombe (1998b), Stat. Med. 17, Table II, method 10
    ((56, 70), (48, 80), 0.0524, 0.3339), ((9, 10), (3, 10), 0.1705, 0.8090)])
def test_share_difference_matches_newcombe(a, b, lo, hi):
    est = V.share_diff(seeds(*a), seeds(*b))
    assert est.value == pytest.approx(a[0] / a[1] - b[0] / b[1])
    assert (est.lo, est.hi) == pytest.approx((lo, hi), abs=1e-4)


def test_mean_difference_is_welch():
    rng = np.random.default_rng(0)
    a, b = rng.normal(1.0, 1.0, 30), rng.normal(0.0, 3.0, 12)
    ref = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    est = V.mean_diff(a, b)
    assert (est.lo, est.hi) == pytest.approx((ref.low, ref.high), rel=1e-6)
    one = stats.ttest_1samp(a, 0.0).confidence_interval(0.95)
    assert (V.mean_diff(a).lo, V.mean_diff(a).hi) == pytest.approx((one.low, one.high), rel=1e-6)
    assert np.isnan(V.mean_diff(a[:1], b).lo)  # one seed decides nothing


def test_verdicts():
    est = V.Est(0.3, 0.1, 0.5)
    assert V.verdict(est, low=0) == V.HOLDS
    assert V.verdict(est, low=0.5) == V.FAILS
    assert V.verdict(est, low=0.2) == V.UNDECIDED
    assert V.verdict(est, -0.6, 0.6) == V.HOLDS and V.verdict(est, -0.4, 0.4) == V.UNDECIDED
    assert V.verdict(V.Est(0.0, float("nan"), float("nan")), low=0) == V.UNDECIDED
    assert V.all_of([V.HOLDS, V.HOLDS]) == V.HOLDS
    assert V.all_of([V.HOLDS, V.UNDECIDED]) == V.UNDECIDED
    assert V.all_of([V.UNDECIDED, V.FAILS]) == V.FAILS
    # 10 seeds cannot separate 60 % from 40 %, 100 seeds can
    assert V.verdict(V.share_diff(seeds(6, 10), seeds(4, 10)), low=0) == V.UNDECIDED
    assert V.verdict(V.share_diff(seeds(60, 100), seeds(30, 100)), low=0) == V.HOLDS


def test_changes_read_the_previous_table(tmp_path):
    report = tmp_path / "RESULTS.md"
    report.write_text("intro\n\n| experiment | claim | holds |\n|---|---|---|\n"
                      "| a | x | holds |\n| a | y | does not hold |\n| b | z | not run |\n\nend\n")
    previous = R.previous_verdicts(report)
    assert previous == {("a", 1): V.HOLDS, ("a", 2): V.FAILS, ("b", 1): R.NOT_RUN}
    part = R.part("p", V.Est(1.0, 0.5, 1.5), low=0)
    rows = [R.Row("a", "x", "", [part]), R.Row("a", "y", "", [part], note="check now counts q"),
            R.Row("c", "w", "", [part])]
    lines = R.changes(rows, previous)
    assert lines == ["- a #2: does not hold → holds (check now counts q)",
                     "- c #1: new row → holds", "- 1 row(s) keep their verdict."]


def test_no_script_writes_into_the_committed_results_by_default():
    """results/ is written by scripts/reproduce.py (which names --out) or when a user names it."""
    import re

    scripts = sorted((Path(__file__).resolve().parents[1] / "scripts").glob("*.py"))
    defaults = {p.name: re.findall(r'"--out"[^\n]*default=([^,\n]+)', p.read_text()) for p in scripts}
    assert sum(map(len, defaults.values())) >= 5  # the pattern finds the scripts' --out defaults
    assert not {name: d for name, d in defaults.items() if any('"results"' in x for x in d)}
