"""The rating page: a person rates the learner's queries in a browser (§4.6.1's interface).

`hireps rate CONFIG` runs one seed of a `setting = "arl"` config with this page as the
rater. The learner's query loop calls `RatingSession.ask` (a host callback, see
`arl.runner`), which publishes the query and blocks until the page answers. The page
(`rate.html`, served by Flask on 127.0.0.1 by default) polls `GET /api/query`, draws the
queried rollout from the task's `scene` (the arm's joints over the movement and the
goal; a bar plot of the outcome for a task without one), and sends the vertical
slider's value with `POST /api/rate`. The rating is committed to SQLite
(`ratings.RatingStore`) before the page gets its acknowledgement, so a closed browser, a
killed server or a crash loses no rating.

A restarted run replays: the learner is deterministic given its seed, so it asks the
same queries again, and `ask` answers query k from the k-th stored rating of the run
(after checking that its outcome is the stored one) until the stored ratings run out;
then it asks the page again. Runs are told apart by `run` (the config's name and a hash
of its identity: another config never reuses these ratings).

Refused, with a message and nothing stored: a rating outside [low, high], NaN or
empty; a second answer to the same query; an answer to a query that is not pending;
requests from another host than this one when the server is bound to loopback (and
requests naming another Host, against DNS rebinding). A query that nobody answers within
`timeout_s` stops the run with `RaterTimeout`; the run's checkpoint and every stored
rating stay, and the same command resumes it. `RatingSession.stop` (Ctrl-C, SIGTERM, the
server's shutdown) wakes a waiting `ask` at once (`RatingStopped`), and no query is asked
or rating taken after it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import ipaddress
import json
import logging
import math
import threading
import time
from importlib import resources
from pathlib import Path

import numpy as np
from flask import Flask, abort, jsonify, request
from werkzeug.serving import make_server

from hireps_jax.arl.ratings import RatingError, RatingStore


class RaterTimeout(RuntimeError):
    """Nobody rated the pending query in time."""


class RatingStopped(RuntimeError):
    """The session was stopped (Ctrl-C, SIGTERM) while a query waited for its rating."""


WAKE_S = 0.25  # a waiting `ask` returns to Python this often, so that signal handlers run


class _QuietStop(logging.Filter):
    """Drops jax's log of a callback that raised RatingStopped (a stopped run's last query:
    no error of the run, and the traceback would follow the stop's message)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.exc_info and isinstance(record.exc_info[1], RatingStopped))


def _loopback(host: str) -> bool:
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class RatingSession:
    """The pending query of one (run, seed) and the ratings given to it."""

    def __init__(self, store: RatingStore, run: str, seed: int = 0, low: float = 0.0,
                 high: float = 1000.0, timeout_s: float = 600.0):
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"the rating scale needs finite low < high; got [{low}, {high}]")
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive; got {timeout_s}")
        self.store, self.run, self.seed = store, run, int(seed)
        self.low, self.high, self.timeout_s = float(low), float(high), float(timeout_s)
        self._cond = threading.Condition()
        self._pending: dict | None = None
        self._answer: float | None = None
        self.iteration = 0
        self.done = False
        self._stopped = threading.Event()

    def stop(self) -> None:
        """End the session: a waiting `ask` raises RatingStopped at once, later ones
        before asking, and the page's answers are refused (the stored ratings stay)."""
        with self._cond:
            self._stopped.set()
            self.done = True
            self._cond.notify_all()

    @property
    def stopped(self) -> bool:
        return self._stopped.is_set()

    def stored(self) -> list:
        return self.store.ratings(self.run, self.seed)

    def ask(self, iteration, count, asked, outcome, points, marks) -> np.ndarray:
        """The rating of query `count` (host side of the learner's callback): replayed from
        the store if given before, else asked on the page; 0 when not `asked`."""
        outcome = np.asarray(outcome)
        self.iteration = int(iteration)
        if not bool(asked):
            return np.zeros((), outcome.dtype)
        count, stored = int(count), self.stored()
        if count < len(stored):
            _, o, r = stored[count]
            if o.shape != outcome.shape or not np.allclose(o, outcome, rtol=1e-4, atol=1e-4):
                raise RatingError(
                    f"stored rating {count} of run {self.run!r} was given to outcome {o.tolist()}, but the "
                    f"run now asks about {outcome.tolist()}: the ratings belong to another version of the "
                    f"run; rate into another --out folder")
            return np.asarray(r, outcome.dtype)
        if count > len(stored):
            raise RatingError(f"query {count} of run {self.run!r} but only {len(stored)} ratings are "
                              f"stored: the ratings file lost some; rate into another --out folder")
        query = {"id": count, "iteration": self.iteration, "outcome": outcome.tolist(),
                 "points": np.asarray(points).tolist(), "marks": np.asarray(marks).tolist()}
        stopped = RatingStopped(f"stopped while query {count} (iteration {self.iteration}) waited for "
                                f"its rating; the {count} ratings so far are stored in {self.store.path}")
        with self._cond:
            if self.stopped:
                raise stopped
            self._pending, self._answer = query, None
            deadline = time.monotonic() + self.timeout_s
            try:  # short waits: in the main thread, a signal's handler runs between them
                while self._answer is None and not self.stopped and (left := deadline - time.monotonic()) > 0:
                    self._cond.wait(min(left, WAKE_S))
            finally:
                self._pending = None
            if self._answer is not None:  # stored: it counts even if a stop came with it
                return np.asarray(self._answer, outcome.dtype)
            if self.stopped:
                raise stopped
            raise RaterTimeout(
                f"no rating of query {count} (iteration {self.iteration}) within {self.timeout_s:g} s; "
                f"the {count} ratings so far are stored in {self.store.path}")

    def pending(self) -> dict | None:
        with self._cond:
            return self._pending

    def submit(self, query_id, rating) -> tuple[int, dict]:
        """Store the rating of the pending query (commit, then acknowledge): (HTTP status, body)."""
        try:
            value = float(rating)
        except (TypeError, ValueError):
            return 400, {"error": f"rating {rating!r} is not a number; move the slider and submit again"}
        if not math.isfinite(value) or not self.low <= value <= self.high:
            return 400, {"error": f"rating {value:g} is outside the scale [{self.low:g}, {self.high:g}]"}
        with self._cond:
            n = len(self.stored())
            if self.stopped:
                return 409, {"error": f"the run has stopped; the {n} ratings given are stored, and "
                                      "rerunning the same command goes on from them"}
            if not isinstance(query_id, int) or query_id < n:
                return 409, {"error": f"query {query_id!r} is already rated; {n} ratings are stored"}
            if self._pending is None or self._pending["id"] != query_id:
                return 409, {"error": f"query {query_id!r} is not the pending query; reload the page"}
            try:
                self.store.add(self.run, self.seed, self._pending["iteration"], self._pending["outcome"], value)
            except RatingError as err:
                return 400, {"error": str(err)}
            self._answer, self._pending = value, None
            self._cond.notify_all()
        return 200, {"stored": query_id, "rating": value, "ratings": n + 1}


def app(session: RatingSession, loopback_only: bool = True) -> Flask:
    """The Flask app of the rating page."""
    web = Flask(__name__)
    page = resources.files("hireps_jax.arl").joinpath("rate.html").read_text(encoding="utf-8")

    @web.before_request
    def local_only():
        if loopback_only:
            if not _loopback(request.remote_addr or ""):
                abort(403, f"this page serves this machine only (bound to loopback); request from "
                           f"{request.remote_addr}")
            if not _loopback(request.host.rsplit(":", 1)[0]):
                abort(403, f"unexpected Host {request.host!r}; open the address `hireps rate` printed")

    @web.get("/")
    def index():
        return page

    @web.get("/api/query")
    def query():
        return jsonify(run=session.run, low=session.low, high=session.high, ratings=len(session.stored()),
                       iteration=session.iteration, done=session.done, query=session.pending())

    @web.post("/api/rate")
    def rate():
        body = request.get_json(silent=True)
        if not isinstance(body, dict) or "id" not in body or "rating" not in body:
            return jsonify(error='send JSON {"id": <query id>, "rating": <number>}'), 400
        status, reply = session.submit(body["id"], body["rating"])
        return jsonify(reply), status

    return web


class RatingServer:
    """The page served from a background thread: `with RatingServer(session) as s: s.url`."""

    def __init__(self, session: RatingSession, host: str = "127.0.0.1", port: int = 8765):
        logging.getLogger("werkzeug").setLevel(logging.WARNING)  # not a line per poll
        callbacks = logging.getLogger("jax._src.callback")
        if not any(isinstance(f, _QuietStop) for f in callbacks.filters):
            callbacks.addFilter(_QuietStop())
        self.session = session
        self._server = make_server(host, port, app(session, loopback_only=_loopback(host)), threaded=True)
        self.url = f"http://{host if ':' not in host else f'[{host}]'}:{self._server.server_port}/"
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="rating-page", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self.session.stop()  # wakes a query still waiting (an interrupted run)
        self._server.shutdown()
        self._thread.join()


def ratings_path(out: Path) -> Path:
    """Where a run folder keeps its ratings (never removed by --overwrite)."""
    return Path(out) / "ratings.sqlite"


def rated_config(raw: dict, overrides: dict, variant: str | None, source: str = "config") -> dict:
    """The raw config `hireps rate` runs: one of setting = "arl" (after `overrides`), cut to
    `variant` where it has variants (several need one), so that only the rated variant is
    checked and run with a person as its rater. ConfigError otherwise."""
    from hireps_jax.experiment.config import ConfigError

    setting = overrides.get("setting", raw.get("setting", "episodic"))
    if setting != "arl":
        raise ConfigError(f"{source}: not a rating config: `hireps rate` runs configs with setting = "
                          f"\"arl\" (this one has setting = {json.dumps(setting)}); `hireps run` runs it")
    variants = raw.get("variants")
    names = list(variants) if isinstance(variants, dict) else []
    if variant is not None:
        if not names:
            raise ConfigError(f"{source}: --variant {variant!r}: the config has no variants; leave --variant out")
        if variant not in names:
            raise ConfigError(f"{source}: --variant {variant!r} is not one of the config's variants: "
                              f"{', '.join(names)}")
        return {**raw, "variants": {variant: variants[variant]}}
    if len(names) > 1:
        raise ConfigError(f"{source}: a person rates one variant at a time; pass --variant with one of: "
                          f"{', '.join(names)}")
    return raw


def attach(groups: list, out: Path, host: str = "127.0.0.1", port: int = 8765) -> tuple[list, RatingServer]:
    """The one point of a planned run (plan the config of `rated_config`, cut to the rated
    variant) with a person as its rater: the groups to execute and the (not yet started)
    page."""
    from hireps_jax.experiment import sweep

    labels = [p.label for g in groups for p in g.points]
    if len(labels) != 1:
        raise ValueError(f"a person rates one run at a time; pick one of {labels} with --variant")
    (group,) = groups
    if group.cfg.setting != "arl":
        raise ValueError(f'hireps rate needs setting = "arl"; the config has setting = "{group.cfg.setting}"')
    r = group.cfg.arl
    ident = json.dumps(sweep.identity(group, 1, 1), sort_keys=True)
    run = f"{group.cfg.name}/{group.points[0].label}/{hashlib.sha256(ident.encode()).hexdigest()[:12]}"
    session = RatingSession(RatingStore(ratings_path(out)), run, 0, r.rating_low, r.rating_high,
                            r.rater_timeout_s)
    group = dataclasses.replace(group, experiment=dataclasses.replace(group.experiment, ask=session.ask))
    return [group], RatingServer(session, host, port)
