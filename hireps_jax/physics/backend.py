"""The two simulation backends behind one `Simulator.run` (MJX and native MuJoCo)."""

from __future__ import annotations

import concurrent.futures
import math
import os
import threading
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

BACKENDS = ("mjx", "mujoco", "auto")

# Rows per mujoco.rollout call, so that the returned (rows, nstep, nstate) float64
# block stays below ~32 MB for long rollouts of large batches.
_MAX_ROLLOUT_DOUBLES = 4_000_000


class PhysicsTimeoutError(RuntimeError):
    """A native rollout ran longer than the simulator's time limit."""


class SimState(NamedTuple):
    """Plain-array simulator state shared by both backends."""

    qpos: jax.Array  # (..., nq)
    qvel: jax.Array  # (..., nv)
    time: jax.Array  # (...)


def resolve_backend(physics: str) -> str:
    """"mjx" | "mujoco" as given; "auto" = mujoco on the CPU backend, mjx elsewhere."""
    if physics not in BACKENDS:
        raise ValueError(f"physics must be one of {', '.join(BACKENDS)}; got {physics!r}")
    if physics == "auto":
        return "mujoco" if jax.default_backend() == "cpu" else "mjx"
    return physics


class Simulator:
    """One MjModel stepped by MJX or by native MuJoCo; see hireps_jax.physics.

    Build it once per model (it holds the device model and the native thread
    data) and reuse it: `run` is pure, jittable and vmappable on both backends.
    `timeout_s` bounds each native rollout call (PhysicsTimeoutError beyond it).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        physics: str = "auto",
        *,
        source: str = "<model>",
        timeout_s: float = 120.0,
        n_threads: int | None = None,
    ):
        self.model = model
        self.backend = resolve_backend(physics)
        self.source = source
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive; got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.nq, self.nv, self.nu = model.nq, model.nv, model.nu
        if self.backend == "mjx":
            from hireps_jax.physics.mjcf import validate_mjx

            self._mx = validate_mjx(model, source)
        else:
            self.n_threads = n_threads or max(1, os.cpu_count() or 1)
            self._datas = [mujoco.MjData(model) for _ in range(self.n_threads)]
            spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
            self._nstate = mujoco.mj_stateSize(model, spec)
            template = np.empty(self._nstate)
            mujoco.mj_getState(model, mujoco.MjData(model), template, spec)
            self._template = template  # time, qpos, qvel come first in the layout
            from mujoco import rollout

            # nthread=0 runs on the calling (watchdog worker) thread
            self._rollout = rollout.Rollout(nthread=self.n_threads if self.n_threads > 1 else 0)
            self._lock = threading.Lock()
            self._pool = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="mujoco-rollout"
            )

    def __repr__(self) -> str:
        return f"Simulator({self.source}, backend={self.backend})"

    def initial_state(self, qpos, qvel=None, time=None) -> SimState:
        qpos = jnp.asarray(qpos, jnp.float32)
        if qpos.shape[-1:] != (self.nq,):
            raise ValueError(f"{self.source}: qpos must end in nq={self.nq}; got {qpos.shape}")
        batch = qpos.shape[:-1]
        qvel = jnp.zeros(batch + (self.nv,)) if qvel is None else jnp.asarray(qvel, jnp.float32)
        if qvel.shape[-1:] != (self.nv,):
            raise ValueError(f"{self.source}: qvel must end in nv={self.nv}; got {qvel.shape}")
        time = jnp.zeros(batch) if time is None else jnp.asarray(time, jnp.float32)
        return SimState(qpos, qvel, time)

    def run(
        self, state: SimState, ctrl, n_steps: int, record_every: int | None = None
    ) -> tuple[SimState, SimState]:
        """Advance n_steps physics steps; returns (final state, recorded states)."""
        n_steps = int(n_steps)
        k = n_steps if record_every is None else int(record_every)
        if n_steps < 1 or k < 1 or n_steps % k:
            raise ValueError(
                f"n_steps ({n_steps}) must be a positive multiple of record_every ({k})"
            )
        ctrl = jnp.zeros((self.nu,)) if ctrl is None else jnp.asarray(ctrl, jnp.float32)
        if ctrl.shape not in ((self.nu,), (n_steps, self.nu)):
            raise ValueError(
                f"{self.source}: ctrl must have shape ({self.nu},) or ({n_steps}, {self.nu});"
                f" got {ctrl.shape}"
            )
        state = SimState(*(jnp.asarray(x, jnp.float32) for x in state))
        if self.backend == "mjx":
            return self._run_mjx(state, ctrl, n_steps, k)
        return self._run_native(state, ctrl, n_steps, k)

    # -- MJX ---------------------------------------------------------------------

    def _run_mjx(self, state, ctrl, n_steps, k):
        from mujoco import mjx

        mx = self._mx
        d = mjx.make_data(mx).replace(qpos=state.qpos, qvel=state.qvel, time=state.time)
        held = ctrl.ndim == 1
        if held:
            d = d.replace(ctrl=ctrl)
            blocks = None
        else:
            blocks = ctrl.reshape(n_steps // k, k, self.nu)

        def record(d, block):
            def body(i, d):
                if block is not None:
                    d = d.replace(ctrl=block[i])
                return mjx.step(mx, d)

            d = jax.lax.fori_loop(0, k, body, d)
            return d, SimState(d.qpos, d.qvel, d.time)

        d, traj = jax.lax.scan(record, d, blocks, length=n_steps // k)
        return SimState(d.qpos, d.qvel, d.time), traj

    # -- native MuJoCo -----------------------------------------------------------

    def _run_native(self, state, ctrl, n_steps, k):
        n_rec = n_steps // k
        batch = state.qpos.shape[:-1]
        f32 = jnp.float32
        out = (
            jax.ShapeDtypeStruct(batch + (self.nq,), f32),
            jax.ShapeDtypeStruct(batch + (self.nv,), f32),
            jax.ShapeDtypeStruct(batch, f32),
            jax.ShapeDtypeStruct(batch + (n_rec, self.nq), f32),
            jax.ShapeDtypeStruct(batch + (n_rec, self.nv), f32),
            jax.ShapeDtypeStruct(batch + (n_rec,), f32),
        )

        held = ctrl.ndim == 1  # (nu,) or (n_steps, nu) before any vmap batching

        def host(qpos, qvel, time, ctrl):
            return self._rollout_host(qpos, qvel, time, ctrl, n_steps, k, held)

        qp, qv, t, tqp, tqv, tt = jax.pure_callback(
            host, out, state.qpos, state.qvel, state.time, ctrl, vmap_method="broadcast_all"
        )
        return SimState(qp, qv, t), SimState(tqp, tqv, tt)

    def _rollout_host(self, qpos, qvel, time, ctrl, n_steps, k, held=None):
        """The callback: whole batch (leading axes) through mujoco.rollout."""
        qpos = np.asarray(qpos)
        batch = qpos.shape[:-1]
        b = math.prod(batch)
        qvel = np.broadcast_to(np.asarray(qvel), batch + (self.nv,))
        time = np.broadcast_to(np.asarray(time), batch)
        ctrl = np.asarray(ctrl, np.float64)
        if held is None:
            held = ctrl.shape[-2:-1] != (n_steps,)
        if self.nu == 0:
            ctrl = np.zeros((b, 1, 0))
        else:
            per_row = (1 if held else n_steps) * self.nu
            ctrl = np.broadcast_to(ctrl.reshape(-1, per_row), (b, per_row))
            ctrl = ctrl.reshape(b, 1 if held else n_steps, self.nu)
        init = np.tile(self._template, (b, 1))
        init[:, 0] = time.reshape(b)
        init[:, 1 : 1 + self.nq] = qpos.reshape(b, self.nq)
        init[:, 1 + self.nq : 1 + self.nq + self.nv] = qvel.reshape(b, self.nv)
        future = self._pool.submit(self._rollout_chunks, init, ctrl, n_steps, k)
        try:
            rec = future.result(timeout=self.timeout_s)  # (b, n_rec, nstate)
        except concurrent.futures.TimeoutError:
            raise PhysicsTimeoutError(
                f"{self.source}: native MuJoCo rollout ({b} x {n_steps} steps) exceeded the "
                f"time limit of {self.timeout_s:g} s"
            ) from None
        final = rec[:, -1]
        nq, nv = self.nq, self.nv

        def split(s, lead):
            return (
                s[..., 1 : 1 + nq].reshape(lead + (nq,)).astype(np.float32),
                s[..., 1 + nq : 1 + nq + nv].reshape(lead + (nv,)).astype(np.float32),
                s[..., 0].reshape(lead).astype(np.float32),
            )

        return (*split(final, batch), *split(rec, batch + (n_steps // k,)))

    def _rollout_chunks(self, init, ctrl, n_steps, k):
        b = init.shape[0]
        rows = min(b, max(1, _MAX_ROLLOUT_DOUBLES // (n_steps * self._nstate)))
        keep = np.empty((b, n_steps // k, self._nstate))
        buf = np.empty((rows, n_steps, self._nstate))
        spec = mujoco.mjtState.mjSTATE_CTRL.value
        with self._lock:
            for lo in range(0, b, rows):
                hi = min(b, lo + rows)
                control = np.ascontiguousarray(
                    np.broadcast_to(ctrl[lo:hi], (hi - lo, n_steps, self.nu))
                )
                out = buf[: hi - lo]
                self._rollout.rollout(
                    [self.model] * (hi - lo), self._datas, np.ascontiguousarray(init[lo:hi]),
                    control, control_spec=spec, skip_checks=True, nstep=n_steps, state=out,
                )
                keep[lo:hi] = out[:, k - 1 :: k]
        return keep
