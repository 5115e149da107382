"""The rating page (hireps_jax.arl.web, `hireps rate`): bad input, loopback only, replay
after a restart, a rating that survives a kill right after its acknowledgement, and the
whole loop in a real headless browser (Debian's chromium driven by Playwright)."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from hireps_jax.arl import web
from hireps_jax.arl.ratings import RatingError, RatingStore

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
OUTCOME = np.array([0.1, -0.2, 0.3], np.float32)
POINTS = np.zeros((4, 2, 2), np.float32)
MARKS = np.ones((1, 2), np.float32)


def session(tmp_path, **kw) -> web.RatingSession:
    return web.RatingSession(RatingStore(tmp_path / "r.sqlite"), "run/a", 0, 0.0, 1000.0, **kw)


def asking(s: web.RatingSession, count=0, outcome=OUTCOME):
    """ask() in a thread (it blocks until answered); returns (thread, box with the answer)."""
    box = {}

    def go():
        try:
            box["rating"] = float(s.ask(3, count, True, outcome, POINTS, MARKS))
        except Exception as err:  # noqa: BLE001 - the test inspects it
            box["error"] = err

    t = threading.Thread(target=go, daemon=True)
    t.start()
    for _ in range(200):
        if s.pending() is not None or not t.is_alive():
            break
        time.sleep(0.01)
    return t, box


def test_bad_ratings_and_duplicates_are_refused_and_nothing_is_stored(tmp_path):
    s = session(tmp_path)
    client = web.app(s).test_client()
    t, box = asking(s)
    assert client.get("/api/query").json["query"]["id"] == 0
    for body, status in [({"id": 0, "rating": "abc"}, 400), ({"id": 0, "rating": None}, 400),
                         ({"id": 0, "rating": ""}, 400), ({"id": 0, "rating": 1000.5}, 400),
                         ({"id": 0, "rating": -1}, 400), ({"id": 0}, 400), ({"id": 1, "rating": 10}, 409)]:
        reply = client.post("/api/rate", json=body)
        assert reply.status_code == status, (body, reply.json)
        assert reply.json["error"]
    nan = client.post("/api/rate", data='{"id": 0, "rating": NaN}', content_type="application/json")
    assert nan.status_code == 400 and "outside" in nan.json["error"]
    assert s.stored() == [] and t.is_alive()
    ok = client.post("/api/rate", json={"id": 0, "rating": 640})
    assert ok.status_code == 200 and ok.json == {"stored": 0, "rating": 640.0, "ratings": 1}
    t.join(5)
    assert box == {"rating": 640.0}
    again = client.post("/api/rate", json={"id": 0, "rating": 100})
    assert again.status_code == 409 and "already rated" in again.json["error"]
    [(iteration, o, r)] = s.stored()
    assert (iteration, r) == (3, 640.0) and np.allclose(o, OUTCOME)
    assert client.get("/api/query").json["query"] is None


def test_requests_from_another_host_are_refused_when_bound_to_loopback(tmp_path):
    client = web.app(session(tmp_path)).test_client()
    assert client.get("/api/query").status_code == 200
    assert client.get("/api/query", environ_base={"REMOTE_ADDR": "10.1.2.3"}).status_code == 403
    assert client.get("/api/query", headers={"Host": "evil.example:8765"}).status_code == 403
    assert client.post("/api/rate", json={"id": 0, "rating": 1},
                       environ_base={"REMOTE_ADDR": "192.168.0.7"}).status_code == 403
    lan = web.app(session(tmp_path), loopback_only=False).test_client()
    assert lan.get("/api/query", environ_base={"REMOTE_ADDR": "10.1.2.3"}).status_code == 200


def test_ask_replays_stored_ratings_and_refuses_ratings_of_other_outcomes(tmp_path):
    s = session(tmp_path)
    s.store.add(s.run, 0, 0, OUTCOME, 512.0)
    assert float(s.ask(0, 0, True, OUTCOME, POINTS, MARKS)) == 512.0  # no page involved
    assert s.pending() is None
    assert float(s.ask(0, 5, False, OUTCOME, POINTS, MARKS)) == 0.0  # not asked: nobody is asked
    with pytest.raises(RatingError, match="another version of the run"):
        s.ask(0, 0, True, OUTCOME + 1, POINTS, MARKS)
    with pytest.raises(RatingError, match="only 1 ratings are stored"):
        s.ask(0, 3, True, OUTCOME, POINTS, MARKS)


def test_a_query_nobody_answers_stops_with_a_timeout_and_keeps_the_ratings(tmp_path):
    s = session(tmp_path, timeout_s=0.2)
    s.store.add(s.run, 0, 0, OUTCOME, 1.0)
    with pytest.raises(web.RaterTimeout, match=r"no rating of query 1 .* within 0.2 s; the 1 ratings"):
        s.ask(2, 1, True, OUTCOME, POINTS, MARKS)
    assert s.pending() is None and len(s.stored()) == 1


def test_bad_scales_are_refused(tmp_path):
    with pytest.raises(ValueError, match="low < high"):
        web.RatingSession(RatingStore(tmp_path / "r.sqlite"), "r", 0, 5.0, 5.0)
    from hireps_jax.experiment import config

    with pytest.raises(config.ConfigError, match="rating_low"):
        config.load(ROOT / "configs" / "arl_fivelink_person.toml", {"arl.rating_low": 2000.0})


SERVE = """
import sys, numpy as np
from hireps_jax.arl import web
from hireps_jax.arl.ratings import RatingStore
s = web.RatingSession(RatingStore(sys.argv[1]), "run/a", 0, 0.0, 1000.0)
with web.RatingServer(s, "127.0.0.1", 0) as server:
    print(server.url, flush=True)
    s.ask(0, 0, True, np.array([1.0, 2.0], np.float32), np.zeros((2, 1, 2)), np.zeros((0, 2)))
    print("answered", flush=True)
    sys.stdin.read()  # a server that stays up: the test kills it
"""


def post(url, body) -> tuple[int, dict]:
    req = urllib.request.Request(url + "api/rate", json.dumps(body).encode(),
                                 {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.load(r)
    except urllib.error.HTTPError as err:
        return err.code, json.load(err)


def test_a_rating_survives_the_server_being_killed_right_after_the_acknowledgement(tmp_path):
    db = tmp_path / "r.sqlite"
    p = subprocess.Popen([sys.executable, "-c", SERVE, str(db)], stdout=subprocess.PIPE,
                         stdin=subprocess.PIPE, text=True)
    try:
        url = p.stdout.readline().strip()
        for _ in range(100):
            if json.load(urllib.request.urlopen(url + "api/query"))["query"] is not None:
                break
            time.sleep(0.05)
        status, reply = post(url, {"id": 0, "rating": 777})
        p.send_signal(signal.SIGKILL)  # no chance to flush or close anything
        p.wait(10)
    finally:
        p.kill()
    assert status == 200 and reply["stored"] == 0
    with RatingStore(db) as store:
        [(_, o, r)] = store.ratings("run/a", 0)
    assert r == 777.0 and o.tolist() == [1.0, 2.0]


CONFIG = """
name = "rate_e2e"
setting = "arl"
seeds = 1
iterations = 4
samples_per_iteration = 5
eval_contexts = 1

[task]
name = "fivelink"

[algorithm]
name = "reps"

[hyperparameters]
epsilon = 1.0
init_std = 0.3

[arl]
acquisition = "ucb"
lam = 0.0
sparse = true
max_queries = 2
capacity = 20
rater = "person"
rater_timeout_s = 120
"""


def start_rate(cfg, out) -> tuple[subprocess.Popen, str]:
    p = subprocess.Popen([str(Path(sys.executable).parent / "hireps"), "rate", str(cfg), "--port", "0",
                          "--out", str(out), "--no-progress"], stderr=subprocess.PIPE, text=True,
                         cwd=ROOT, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    for line in p.stderr:
        found = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if found:
            return p, found.group(1)
    raise AssertionError(f"hireps rate printed no address (rc {p.wait()})")


@pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("HIREPS_REQUIRE_BROWSER"),
                    reason="needs Debian's chromium (apt-get install chromium; `make test` does it as root)")
@pytest.mark.slow
def test_rating_page_end_to_end_in_a_headless_browser(tmp_path):
    """Rate in chromium: the page shows the rollout, the slider moves, the rating is stored
    and acknowledged, the learner goes on; the run is killed after two ratings and the
    same command resumes it from the stored ratings (no query is asked twice)."""
    from playwright.sync_api import expect, sync_playwright

    cfg, out = tmp_path / "rate.toml", tmp_path / "run"
    cfg.write_text(textwrap.dedent(CONFIG))
    given = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"])
        try:
            for attempt in range(2):
                p, url = start_rate(cfg, out)
                threading.Thread(target=p.stderr.read, daemon=True).start()  # keep the pipe flowing
                page = browser.new_page()
                page.goto(url)
                while p.poll() is None:
                    try:
                        expect(page.locator("#submit")).to_be_enabled(timeout=1000)
                    except AssertionError:
                        continue
                    canvas = page.locator("#scene")
                    assert int(canvas.get_attribute("data-frames")) == 101  # the DMP's 101 steps
                    qid = int(canvas.get_attribute("data-query"))
                    value = 300 + 50 * qid
                    page.locator("#rating").fill(str(value))
                    expect(page.locator("#value")).to_have_text(str(value))
                    page.locator("#submit").click()
                    expect(page.locator("#status")).to_contain_text(f"Stored rating {value} of query {qid + 1}")
                    given.append((qid, float(value)))
                    if attempt == 0 and len(given) == 2:
                        p.send_signal(signal.SIGKILL)  # right after the acknowledgement
                        break
                p.wait(300)
                page.close()
        finally:
            browser.close()
    assert p.returncode == 0
    with RatingStore(web.ratings_path(out)) as store:
        stored = store.ratings(store._db.execute("SELECT run FROM ratings LIMIT 1").fetchone()[0], 0)
    assert [r for _, _, r in stored] == [r for _, r in given]  # every rating once, in order
    assert [q for q, _ in given] == list(range(len(given))) and len(given) > 2
    from hireps_jax.experiment import store as runs

    metrics = runs.read_npz(out / "group_000" / "metrics.npz")
    assert metrics["queries"][0, 0, -1] == len(given)
    assert json.loads((out / "record.json").read_text())["status"] == "complete"
    assert math.isfinite(float(metrics["reward_eval"][0, 0, -1]))


def test_stop_wakes_a_waiting_query_at_once_and_refuses_later_ratings_and_queries(tmp_path):
    s = session(tmp_path)
    s.store.add(s.run, 0, 0, OUTCOME, 1.0)
    t, box = asking(s, count=1)
    assert s.pending()["id"] == 1
    t0 = time.monotonic()
    s.stop()
    t.join(2)
    assert not t.is_alive() and time.monotonic() - t0 < 1.0
    assert isinstance(box["error"], web.RatingStopped) and "the 1 ratings so far are stored" in str(box["error"])
    assert s.pending() is None and s.done
    status, reply = s.submit(1, 500)
    assert status == 409 and "stopped" in reply["error"]
    with pytest.raises(web.RatingStopped):  # no new query is published
        s.ask(4, 1, True, OUTCOME, POINTS, MARKS)
    assert float(s.ask(0, 0, True, OUTCOME, POINTS, MARKS)) == 1.0  # stored ones still replay
    assert len(s.stored()) == 1


SIGNAL_CONFIG = """
name = "rate_signal"
setting = "arl"
seeds = 1
iterations = 3
samples_per_iteration = 3
eval_contexts = 1

[task]
name = "viapoint-dmp"

[algorithm]
name = "reps"

[hyperparameters]
epsilon = 1.0
init_std = 0.3

[arl]
acquisition = "ucb"
lam = 0.0
max_queries = 1
capacity = 8
restarts = 1
gp_solver = "newton"
rater = "person"
rater_timeout_s = 300
"""


def pending_query(url, p, deadline_s=120) -> dict:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline and p.poll() is None:
        query = json.load(urllib.request.urlopen(url + "api/query", timeout=10))["query"]
        if query is not None:
            return query
        time.sleep(0.05)
    raise AssertionError(f"no query pending (rc {p.poll()})")


@pytest.mark.slow
def test_sigterm_stops_hireps_rate_while_a_rating_is_due_and_keeps_the_ratings(tmp_path):
    """SIGTERM (a batch system's stop, like Ctrl-C) while a query waits for its rating: the
    command exits at once with 130 (not after rater_timeout_s), every given rating is
    stored and the record says where to resume."""
    cfg, out = tmp_path / "rate.toml", tmp_path / "run"
    cfg.write_text(SIGNAL_CONFIG)
    p, url = start_rate(cfg, out)
    err = []
    reader = threading.Thread(target=lambda: err.extend(p.stderr), daemon=True)
    reader.start()
    try:
        assert pending_query(url, p)["id"] == 0
        assert post(url, {"id": 0, "rating": 640}) == (200, {"stored": 0, "rating": 640.0, "ratings": 1})
        assert pending_query(url, p)["id"] == 1  # the next iteration's query waits
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        rc = p.wait(30)
        took = time.monotonic() - t0
    finally:
        p.kill()
    reader.join(5)
    text = "".join(err)
    assert rc == 130 and took < 3.0, (rc, took, text)
    assert "rerun the same command to resume" in text and "Traceback" not in text, text
    with RatingStore(web.ratings_path(out)) as store:
        [run] = {r for (r,) in store._db.execute("SELECT run FROM ratings")}
        assert [r for _, _, r in store.ratings(run, 0)] == [640.0]
    record = json.loads((out / "record.json").read_text())
    assert record["status"] == "interrupted" and record["groups"][0]["iterations_done"] == 1
