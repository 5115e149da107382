"""MuJoCo physics for the step-based robot tasks (§2.9.3-§2.9.5), two backends, one API.

    from hireps_jax.physics import load_model, Simulator, SimState

    model = load_model(path, actuators=("torque",))           # MJX-checked
    sim   = Simulator(model, physics="auto", source=str(path))   # build once, cache it
    s0    = sim.initial_state(qpos, qvel)       # SimState(qpos, qvel, time): plain arrays
    s1, traj = sim.run(s0, ctrl, n_steps, record_every=k)

`run` advances `n_steps` physics steps with `ctrl` held ((nu,)) or given per step
((n_steps, nu)); `traj` is a SimState whose arrays gain a leading axis of
n_steps // k: the state after every k-th step (n_steps must be a multiple of k).
It is pure and works under jit and vmap on both backends (vmap over the leading
axes of the state and ctrl arrays); the state is plain arrays, so the backends
share it and a task's env state can hold it.

physics: "mjx" (mjx.step in lax loops: jit/vmap-native, float32, fast on GPU),
"mujoco" (the C `mujoco.rollout`, float64, multi-threaded, reached through
jax.pure_callback(vmap_method="broadcast_all") so one callback receives the whole
batch; fastest on a few CPU cores), or "auto" (mujoco on the CPU backend, mjx on
GPU/TPU: `jax.default_backend()`). `resolve_backend` gives the choice.

Errors: `load_model` raises PhysicsModelError (a ValueError) naming the file and
the reason for an unreadable MJCF, a model MJX cannot run (unsupported geom pair,
integrator, ...) or a missing actuator. A native rollout running longer than
`timeout_s` raises PhysicsTimeoutError (under jit it arrives wrapped in jax's
runtime error, with the same message). MJX cannot be interrupted; the known hang
(XLA's concurrency-optimised CPU scheduler on contact models at batch >= 256) is
avoided by hireps_jax/_xla.py, which turns that scheduler off.

Model notes (measured on 2 CPU cores): the native backend beats MJX 3-40x on the
CPU for contact-rich or many-DoF models, MJX wins on GPU. MJX collides boxes as
meshes (use capsules) and cylinders through slow SDF code (use spheres); see each
task for the solver settings it validates.
"""

from hireps_jax.physics.backend import (
    BACKENDS,
    PhysicsTimeoutError,
    SimState,
    Simulator,
    resolve_backend,
)
from hireps_jax.physics.mjcf import PhysicsModelError, load_model, validate_mjx

__all__ = [
    "BACKENDS",
    "PhysicsModelError",
    "PhysicsTimeoutError",
    "SimState",
    "Simulator",
    "load_model",
    "resolve_backend",
    "validate_mjx",
]
