"""Tabular gridworlds of §3.5.2 (Fig 3.4b, d, f): two rooms, corridors, obstacle world.

Dynamics and rewards, as the thesis states them (§3.5.2, "Discrete Grid World Tasks"):

* 4 actions, up, down, left, right (indices 0-3). The chosen action is executed with
  probability 0.8 ("Transitions were successful with a probability of 0.8 and randomly
  sampled otherwise").
* A move into an obstacle or off the field leaves the agent where it is.
* Every transition into a field other than the goal gives -1; reaching the goal at step t
  (t = 1, ..., T) gives +1 for each remaining step, T - t, and ends the episode; T = 500.
  An episode that reaches the goal at step t therefore returns -(t - 1) + (T - t), one that
  never does returns -T.
* The agent starts in the lower left corner and the goal lies at the opposite end.

Where the thesis is silent (its figures are not in the text; these are our choices):

* Sizes and exact shapes of the maps: "fields of varying sizes". The maps in `LAYOUTS`
  follow the verbal description (see each map's comment).
* What "randomly sampled otherwise" draws from: by default (`slip="other"`) one of the
  three other actions, uniformly, so the chosen action runs with probability exactly 0.8;
  `slip="any"` draws from all four (the chosen one then runs with probability 0.85).
* The vertical orientation. Maps are printed with row 0 at the top, "up" decreases the
  row, the start is at the bottom left and the goal at the top right. The thesis says the
  obstacle world can be solved "with only two options, where one will always go right and
  one will always go down": in our orientation those are right and up (its figure
  presumably draws row 0 at the bottom).
* The thesis says its reward functions "also punish 'falling off' the board"; the only
  such punishment it specifies is the -1 of a step spent in place, and that is all we give.

States are the free cells, numbered row-major (`state_of`, `cell_of`); the goal is
absorbing in `transition_matrix`. `GridWorld` is a frozen, hashable dataclass, so it can
be closed over or passed as a static argument to `jax.jit`; `reset`, `step`, `move` and
`rollout` are pure and vmap over keys, states and actions.

The built-in maps are registered as the task "gridworld" (`GridWorldTask`, parameter
`world`), which the engine runs with setting = "options" (configs/gridworld_*.toml):

    from hireps_jax import registry
    world = registry.make("gridworld", world="two-rooms")   # or gridworld.make("two-rooms")
"""

from __future__ import annotations

import dataclasses
import functools
from collections import deque
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

ACTIONS = ("up", "down", "left", "right")
MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]])  # (d row, d col) of each action
FREE, WALL, START, GOAL = ".", "#", "S", "G"

# `.` free, `#` obstacle, `S` start, `G` goal; the border of the field is a wall too.
LAYOUTS: dict[str, tuple[str, ...]] = {
    # Fig 3.4b, the two rooms of McGovern and Barto (2001): two 9 x 9 rooms side by side,
    # joined by a single doorway in the middle of the wall between them. 9 x 19, 163 states.
    "two-rooms": (
        ".........#........G",
        ".........#.........",
        ".........#.........",
        ".........#.........",
        "...................",
        ".........#.........",
        ".........#.........",
        ".........#.........",
        "S........#.........",
    ),
    # Fig 3.4d: "traverse two elongated corridors before entering a big room in which the
    # target is located". Corridor 1 (2 wide) runs right from the start, corridor 2 (2 wide)
    # runs up into the big room (6 x 20) along the top; the two obstacles are the blocks
    # between them. 14 x 20, 152 states.
    "corridors": (
        "...................G",
        "....................",
        "....................",
        "....................",
        "....................",
        "....................",
        "########..##########",
        "########..##########",
        "########..##########",
        "########..##########",
        "########..##########",
        "########..##########",
        "..........##########",
        "S.........##########",
    ),
    # Fig 3.4f: an open field with two obstacles and no bottleneck. The first obstacle sits
    # on the start-goal diagonal, symmetric about it, so that optimal paths lead around
    # either side of it; the border rows and columns are free, so a path of one straight run
    # right and one straight run up is optimal. 12 x 12, 127 states.
    "obstacles": (
        "...........G",
        "............",
        "......####..",
        "......####..",
        "............",
        "............",
        "...###......",
        "...###......",
        "...###......",
        "............",
        "............",
        "S...........",
    ),
}


def names() -> tuple[str, ...]:
    """The names of the built-in layouts."""
    return tuple(LAYOUTS)


def make(name: str, **kwargs) -> GridWorld:
    """The built-in layout `name` (a key of `LAYOUTS`); `kwargs` go to `GridWorld`."""
    if name not in LAYOUTS:
        raise ValueError(f"unknown gridworld layout {name!r}; known layouts: {', '.join(LAYOUTS)}")
    return GridWorld(LAYOUTS[name], name=name, **kwargs)


class GridState(NamedTuple):
    """One episode's state: the agent's state index, the steps taken, whether it is over."""

    pos: jax.Array  # int32 ()
    t: jax.Array  # int32 ()
    done: jax.Array  # bool (): goal reached or T steps taken


class Trajectory(NamedTuple):
    """One episode, padded to T steps; `valid` marks the steps taken before it ended."""

    states: jax.Array  # int32 (T,)
    actions: jax.Array  # int32 (T,)
    rewards: jax.Array  # float32 (T,)
    next_states: jax.Array  # int32 (T,)
    valid: jax.Array  # bool (T,)


@dataclasses.dataclass(frozen=True)
class GridWorld:
    """A tabular gridworld (§3.5.2) given by its map.

    Attributes:
      rows: the map, one string per row, of `.` (free), `#` (obstacle), one `S` (start)
        and one `G` (goal).
      name: a label.
      success_prob: probability that the chosen action is executed (0.8 in the thesis).
      slip: what runs otherwise: "other" (one of the other three actions, uniformly) or
        "any" (one of all four, uniformly).
      horizon: episode length T (500 in the thesis).
    """

    rows: tuple[str, ...]
    name: str = "custom"
    success_prob: float = 0.8
    slip: str = "other"
    horizon: int = 500

    def __post_init__(self):
        rows = tuple(self.rows)
        object.__setattr__(self, "rows", rows)
        if not rows or len({len(r) for r in rows}) != 1 or not rows[0]:
            raise ValueError("a gridworld map needs rows of equal, non-zero length")
        chars = set("".join(rows))
        if not chars <= {FREE, WALL, START, GOAL}:
            raise ValueError(f"unknown map characters {sorted(chars - {FREE, WALL, START, GOAL})}")
        text = "".join(rows)
        if text.count(START) != 1 or text.count(GOAL) != 1:
            raise ValueError("a gridworld map needs exactly one start 'S' and one goal 'G'")
        if self.slip not in ("other", "any"):
            raise ValueError(f"slip must be 'other' or 'any', got {self.slip!r}")
        if not 0.0 <= self.success_prob <= 1.0:
            raise ValueError(f"success_prob must lie in [0, 1], got {self.success_prob}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {self.horizon}")
        if self.distances(self.start)[self.goal] < 0:
            raise ValueError("the goal cannot be reached from the start")

    # --- the map and its indexing (NumPy, static) ------------------------------------

    @functools.cached_property
    def layout(self) -> np.ndarray:
        """The map as an int8 array (H, W): 0 free, 1 obstacle."""
        return np.array([[c == WALL for c in r] for r in self.rows], dtype=np.int8)

    @property
    def shape(self) -> tuple[int, int]:
        return self.layout.shape

    @functools.cached_property
    def cells(self) -> np.ndarray:
        """(row, col) of every state, (n_states, 2), row-major."""
        return np.argwhere(self.layout == 0)

    @functools.cached_property
    def index(self) -> np.ndarray:
        """State index of every cell, (H, W); -1 on obstacles."""
        idx = -np.ones(self.shape, dtype=np.int32)
        idx[tuple(self.cells.T)] = np.arange(len(self.cells))
        return idx

    @property
    def n_states(self) -> int:
        return len(self.cells)

    @property
    def n_actions(self) -> int:
        return len(ACTIONS)

    def state_of(self, row: int, col: int) -> int:
        """The state index of cell (row, col); ValueError on obstacles or off the field."""
        h, w = self.shape
        if not (0 <= row < h and 0 <= col < w) or self.index[row, col] < 0:
            raise ValueError(f"cell ({row}, {col}) is not a free cell of {self.name}")
        return int(self.index[row, col])

    def cell_of(self, state: int) -> tuple[int, int]:
        """The (row, col) of state index `state`."""
        r, c = self.cells[state]
        return int(r), int(c)

    def _find(self, char: str) -> int:
        r = next(i for i, row in enumerate(self.rows) if char in row)
        return self.state_of(r, self.rows[r].index(char))

    @functools.cached_property
    def start(self) -> int:
        return self._find(START)

    @functools.cached_property
    def goal(self) -> int:
        return self._find(GOAL)

    @functools.cached_property
    def next_cell(self) -> np.ndarray:
        """Where each action leads if executed, (n_states, 4); the same state at a wall."""
        h, w = self.shape
        to = np.empty((self.n_states, 4), dtype=np.int32)
        for s, (r, c) in enumerate(self.cells):
            for a, (dr, dc) in enumerate(MOVES):
                rr, cc = r + dr, c + dc
                ok = 0 <= rr < h and 0 <= cc < w and self.layout[rr, cc] == 0
                to[s, a] = self.index[rr, cc] if ok else s
        return to

    @functools.cached_property
    def executed_probs(self) -> np.ndarray:
        """(4, 4): probability that chosen action a (row) executes action b (column)."""
        p = self.success_prob
        if self.slip == "other":
            m = np.full((4, 4), (1.0 - p) / 3.0)
            np.fill_diagonal(m, p)
        else:
            m = np.full((4, 4), (1.0 - p) / 4.0)
            m += np.eye(4) * p
        return m

    def transition_matrix(self) -> np.ndarray:
        """P[s, a, s'] (n_states, 4, n_states), float64; the goal is absorbing."""
        n = self.n_states
        P = np.zeros((n, 4, n))
        for b in range(4):
            np.add.at(P, (np.arange(n)[:, None], np.arange(4)[None, :], self.next_cell[:, b][:, None]),
                      self.executed_probs[None, :, b])
        P[self.goal] = 0.0
        P[self.goal, :, self.goal] = 1.0
        return P

    def distances(self, source: int) -> np.ndarray:
        """Breadth-first move counts from state `source` to every state (-1: unreachable)."""
        dist = -np.ones(self.n_states, dtype=np.int64)
        dist[source] = 0
        queue = deque([source])
        while queue:
            s = queue.popleft()
            for s2 in self.next_cell[s]:
                if dist[s2] < 0:
                    dist[s2] = dist[s] + 1
                    queue.append(int(s2))
        return dist

    def render(self, marks: dict[int, str] | None = None) -> str:
        """The map as text, with `marks` (state -> character) drawn over it."""
        grid = [list(r) for r in self.rows]
        for s, ch in (marks or {}).items():
            r, c = self.cell_of(s)
            grid[r][c] = ch
        return "\n".join("".join(r) for r in grid)

    # --- dynamics (JAX, pure) ---------------------------------------------------------

    def move(self, key: jax.Array, state: jax.Array, action: jax.Array) -> jax.Array:
        """The next state index when `action` is chosen in `state`, with the slips of
        `slip`; no goal, rewards or time (the cell dynamics that options learn on)."""
        logits = jnp.log(jnp.asarray(self.executed_probs, jnp.float32))[action]
        executed = jax.random.categorical(key, logits)
        return jnp.asarray(self.next_cell)[state, executed]

    def init(self, key: jax.Array) -> tuple:
        """The per-seed task state of the engine's task protocol: a gridworld has none."""
        return ()

    def reset(self, key: jax.Array | None = None) -> GridState:
        """The start of an episode (deterministic: the start cell)."""
        del key
        return GridState(jnp.int32(self.start), jnp.int32(0), jnp.bool_(False))

    def step(self, key: jax.Array, state: GridState, action: jax.Array) -> tuple[GridState, jax.Array]:
        """One step: the new state and the reward (-1, or T - t on reaching the goal at
        step t). Once `state.done`, the state stays as it is and the reward is 0."""
        nxt = self.move(key, state.pos, action)
        t = state.t + 1
        at_goal = nxt == self.goal
        live = ~state.done
        reward = jnp.where(at_goal, (self.horizon - t).astype(jnp.float32), -1.0)
        new = GridState(
            pos=jnp.where(live, nxt, state.pos).astype(jnp.int32),
            t=jnp.where(live, t, state.t).astype(jnp.int32),
            done=state.done | at_goal | (t >= self.horizon),
        )
        return new, jnp.where(live, reward, 0.0)

    def rollout(self, key: jax.Array, policy: jax.Array) -> tuple[Trajectory, GridState]:
        """One episode of T steps (lax.scan) under the tabular policy `policy`, the action
        probabilities of each state (n_states, 4). Returns the padded trajectory and the
        final state: `final.t` is the number of steps to the goal (T if not reached;
        `final.pos == goal` tells), `trajectory.rewards.sum()` the return."""
        logp = jnp.log(jnp.asarray(policy, jnp.float32))

        def body(state, k):
            k_act, k_step = jax.random.split(k)
            action = jax.random.categorical(k_act, logp[state.pos]).astype(jnp.int32)
            new, reward = self.step(k_step, state, action)
            return new, Trajectory(state.pos, action, reward, new.pos, ~state.done)

        final, traj = jax.lax.scan(body, self.reset(), jax.random.split(key, self.horizon))
        return traj, final


def value_iteration(
    P: np.ndarray, goal: int, tol: float = 1e-10, max_iter: int = 100_000
) -> tuple[np.ndarray, np.ndarray]:
    """Expected steps to the goal under the optimal policy, by value iteration on
    P[s, a, s'] (the stochastic shortest path problem, one per step).

    The return of §3.5.2 is T + 1 - 2 (steps to goal) for every episode that reaches the
    goal, so these policies also maximise it. Returns (V (n_states,), Q (n_states, 4))
    with V = min_a Q; the optimal actions in s are those with Q[s, a] == V[s].
    """
    cost = np.ones(P.shape[:2])
    cost[goal] = 0.0
    V = np.zeros(P.shape[0])
    for _ in range(max_iter):
        Q = cost + P @ V
        V_new = Q.min(axis=1)
        if np.max(np.abs(V_new - V)) < tol:
            return V_new, Q
        V = V_new
    raise RuntimeError(f"value iteration did not converge in {max_iter} iterations")


__all__ = [
    "ACTIONS",
    "LAYOUTS",
    "GridState",
    "GridWorld",
    "Trajectory",
    "make",
    "names",
    "value_iteration",
]


@dataclasses.dataclass(frozen=True)
class GridWorldTask(GridWorld):
    """Gridworld of §3.5.2 by name (world: two-rooms, corridors, obstacles); run with setting = "options".

    The registered form of the built-in maps (`LAYOUTS`): `world` picks the map, the
    other parameters are those of `GridWorld`.
    """

    rows: tuple[str, ...] = dataclasses.field(default=(), init=False)
    name: str = dataclasses.field(default="", init=False)
    world: str = "two-rooms"

    def __post_init__(self):
        if self.world not in LAYOUTS:
            raise ValueError(f"unknown gridworld layout world = {self.world!r}; known layouts: "
                             f"{', '.join(LAYOUTS)}")
        object.__setattr__(self, "rows", LAYOUTS[self.world])
        object.__setattr__(self, "name", self.world)
        super().__post_init__()
