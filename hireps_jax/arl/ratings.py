"""Ratings that survive a crash: an SQLite store and a terminal rater (§4.6.1's human
expert, item 5 of the rating interface).

Every rating is committed to the database before it is acknowledged (the `add` call
returns only after the transaction is durable), so a closed or crashed session loses
none, and a restarted run rebuilds its reward model from what is stored
(`RatingStore.gp_data`). SQLite is the embedded default: one file, no server, safe for
one writer and concurrent readers (write-ahead log).

    store = RatingStore("runs/arl/ratings.sqlite")
    rate = terminal_rater(store, run="arl_fivelink", seed=0, low=0, high=1000)
    r = rate(iteration=3, outcome=np.array([...]), shown="final joint angles ...")
"""

from __future__ import annotations

import datetime
import json
import math
import sqlite3
import threading
from pathlib import Path
from typing import Callable

import jax.numpy as jnp
import numpy as np

from hireps_jax.arl import gp

SCHEMA = """
CREATE TABLE IF NOT EXISTS ratings (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run TEXT NOT NULL,
    seed INTEGER NOT NULL,
    iteration INTEGER NOT NULL,
    outcome TEXT NOT NULL,
    rating REAL NOT NULL,
    created TEXT NOT NULL
)
"""


class RatingError(ValueError):
    """A rating or outcome the store refuses; the message names it and the fix."""


class RatingStore:
    """Ratings of outcomes per (run, seed), in the order they were given. One store may
    be shared by threads (the web page's server and the learner's callback)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(self.path, check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")  # durable at commit
        self._db.execute(SCHEMA)
        self._db.commit()

    def close(self):
        self._db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def add(self, run: str, seed: int, iteration: int, outcome, rating: float) -> int:
        """Store one rating and commit it; returns its id. Refuses a non-finite rating
        and an outcome whose size differs from the run's earlier ones."""
        rating = float(rating)
        if not math.isfinite(rating):
            raise RatingError(f"rating {rating!r} is not a finite number; give a number")
        o = np.asarray(outcome, float).reshape(-1)
        if not np.isfinite(o).all():
            raise RatingError(f"outcome {o.tolist()} has non-finite entries; fix the task's outcome()")
        with self._lock, self._db:  # commits (or rolls back) before returning
            row = self._db.execute("SELECT outcome FROM ratings WHERE run = ? LIMIT 1", (run,)).fetchone()
            if row is not None and len(json.loads(row[0])) != o.size:
                raise RatingError(f"run {run!r} stores outcomes of size {len(json.loads(row[0]))}, got "
                                  f"{o.size}; use another run name for another task")
            cur = self._db.execute(
                "INSERT INTO ratings (run, seed, iteration, outcome, rating, created) VALUES (?, ?, ?, ?, ?, ?)",
                (run, int(seed), int(iteration), json.dumps(o.tolist()), rating,
                 datetime.datetime.now(datetime.timezone.utc).isoformat()))
        return int(cur.lastrowid)

    def ratings(self, run: str, seed: int | None = None) -> list[tuple[int, np.ndarray, float]]:
        """(iteration, outcome, rating) of a run (one seed, or all), oldest first."""
        q = "SELECT iteration, outcome, rating FROM ratings WHERE run = ?"
        args: tuple = (run,)
        if seed is not None:
            q, args = q + " AND seed = ?", (run, int(seed))
        with self._lock:
            rows = self._db.execute(q + " ORDER BY id", args).fetchall()
        return [(it, np.asarray(json.loads(o)), r) for it, o, r in rows]

    def gp_data(self, run: str, seed: int, capacity: int, dim: int, dtype=jnp.float32) -> gp.GPData:
        """The stored ratings of (run, seed) as padded `GPData`, in the order given."""
        rows = self.ratings(run, seed)
        if len(rows) > capacity:
            raise RatingError(f"run {run!r} seed {seed} has {len(rows)} stored ratings, more than the "
                              f"GP's capacity {capacity}; raise [arl] capacity")
        x = np.zeros((capacity, dim))
        y = np.zeros(capacity)
        for i, (_, o, r) in enumerate(rows):
            if o.size != dim:
                raise RatingError(f"run {run!r}: stored outcome of size {o.size}, the task's has {dim}")
            x[i], y[i] = o, r
        mask = np.arange(capacity) < len(rows)
        return gp.GPData(jnp.asarray(x, dtype), jnp.asarray(y, dtype), jnp.asarray(mask))


def terminal_rater(store: RatingStore, run: str, seed: int = 0, low: float | None = None,
                   high: float | None = None, ask: Callable[[str], str] = input,
                   say: Callable[[str], None] = print):
    """A rater that asks on the terminal: `rate(iteration, outcome, shown)` prints
    `shown`, asks for a number (within [low, high] if given) until it gets one, stores
    it and returns it only after the store has committed it."""
    span = f" in [{low:g}, {high:g}]" if low is not None and high is not None else ""

    def rate(iteration: int, outcome, shown: str = "") -> float:
        if shown:
            say(shown)
        while True:
            text = ask(f"rating{span}: ").strip()
            try:
                value = float(text)
            except ValueError:
                say(f"{text!r} is not a number; type a number{span}")
                continue
            if not math.isfinite(value) or (low is not None and value < low) or (high is not None and value > high):
                say(f"{value:g} is outside{span or ' the finite numbers'}; try again")
                continue
            store.add(run, seed, iteration, outcome, value)
            return value

    return rate
