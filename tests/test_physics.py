"""The physics backends: MJX and native MuJoCo agree, errors are clear."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hireps_envs import ASSETS
from hireps_jax.physics import (
    PhysicsModelError,
    PhysicsTimeoutError,
    Simulator,
    load_model,
    resolve_backend,
)


def _pair(name, actuators=()):
    model = load_model(ASSETS / name, actuators=actuators)
    return Simulator(model, "mujoco", source=name), Simulator(model, "mjx", source=name)


def test_backends_agree_on_pendulum_and_ball_beam():
    """float32 MJX vs float64 C MuJoCo: the same trajectories within 1e-3 over 1 s."""
    for name, act, qpos, qvel in [
        ("pendulum.xml", "torque", [[0.3], [2.9], [-1.0]], [[0.0], [1.0], [-2.0]]),
        ("ball_beam.xml", "beam", [[0.0, 0.2], [0.05, -0.1], [-0.1, 0.0]], [[0.0, 0.1]] * 3),
    ]:
        native, mjx_sim = _pair(name, (act,))
        n = 500 if name == "pendulum.xml" else 250
        ctrl = jnp.stack([
            jnp.full((n, 1), 5.0), jnp.linspace(-20.0, 20.0, n)[:, None], jnp.zeros((n, 1))
        ]) if name == "pendulum.xml" else jnp.array([[0.1], [-0.15], [0.0]])
        s0 = native.initial_state(jnp.asarray(qpos), jnp.asarray(qvel))

        def roll(sim, n=n, s0=s0, ctrl=ctrl):
            return jax.jit(jax.vmap(lambda s, u: sim.run(s, u, n, 10)))(s0, ctrl)

        (fa, ta), (_, tb) = roll(native), roll(mjx_sim)
        assert ta.qpos.shape == (3, n // 10, native.nq)
        np.testing.assert_allclose(ta.qpos, tb.qpos, atol=1e-3, err_msg=name)
        np.testing.assert_allclose(ta.qvel, tb.qvel, atol=2e-3, err_msg=name)
        np.testing.assert_allclose(fa.time, n * native.model.opt.timestep, rtol=1e-5)
        # something actually moved
        assert float(jnp.max(jnp.abs(ta.qpos[:, -1] - s0.qpos))) > 0.05


def test_native_batch_equals_single_calls_and_shares_unbatched_ctrl():
    native, _ = _pair("pendulum.xml", ("torque",))
    s0 = native.initial_state(jnp.array([[0.1], [0.5], [3.0], [-2.0]]))
    ctrl = jnp.array([4.0])
    batched, _ = jax.jit(jax.vmap(lambda s: native.run(s, ctrl, 50)))(s0)
    for i in range(4):
        single, _ = native.run(jax.tree.map(lambda x, i=i: x[i], s0), ctrl, 50)
        np.testing.assert_array_equal(batched.qpos[i], single.qpos)
    # a held ctrl is the same as the per-step repetition of it
    per_step, _ = native.run(jax.tree.map(lambda x: x[0], s0), jnp.full((50, 1), 4.0), 50)
    np.testing.assert_array_equal(per_step.qpos, batched.qpos[0])


def test_watchdog_raises_instead_of_hanging():
    model = load_model(ASSETS / "pendulum.xml", actuators=("torque",))
    sim = Simulator(model, "mujoco", source="pendulum.xml", timeout_s=1e-3)
    s0 = sim.initial_state(jnp.zeros((8, 1)))
    with pytest.raises(PhysicsTimeoutError, match="exceeded the time limit"):
        sim._rollout_host(s0.qpos, s0.qvel, s0.time, jnp.zeros((8, 1)), 100_000, 100_000)
    with pytest.raises(Exception, match="exceeded the time limit"):
        jax.block_until_ready(jax.jit(lambda s: sim.run(s, None, 100_000))(s0))
    with pytest.raises(ValueError, match="timeout_s"):
        Simulator(model, "mujoco", timeout_s=0)


def test_bad_models_raise_physics_model_error(tmp_path):
    with pytest.raises(PhysicsModelError, match=r"pendulum\.xml.*missing actuator.*'elbow'"):
        load_model(ASSETS / "pendulum.xml", actuators=("torque", "elbow"))
    bad = tmp_path / "box_cylinder.xml"
    bad.write_text(
        """<mujoco><worldbody>
        <body><freejoint/><geom type="box" size="0.1 0.1 0.1"/></body>
        <body pos="0 0 1"><freejoint/><geom type="cylinder" size="0.1 0.1"/></body>
        </worldbody></mujoco>"""
    )
    with pytest.raises(PhysicsModelError, match=r"box_cylinder\.xml: MJX cannot run.*collisions not implemented"):
        load_model(bad)
    load_model(bad, check_mjx=False)  # fine for native MuJoCo
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body><geom type='sphere'/></worldbody></mujoco>")
    with pytest.raises(PhysicsModelError, match=r"broken\.xml: cannot load MJCF"):
        load_model(broken)
    with pytest.raises(PhysicsModelError, match="no such MJCF file"):
        load_model(tmp_path / "missing.xml")


def test_backend_choice_and_argument_checks():
    assert resolve_backend("auto") == ("mujoco" if jax.default_backend() == "cpu" else "mjx")
    assert resolve_backend("mjx") == "mjx"
    with pytest.raises(ValueError, match="physics must be one of"):
        resolve_backend("bullet")
    native, _ = _pair("pendulum.xml", ("torque",))
    s0 = native.initial_state(jnp.zeros(1))
    with pytest.raises(ValueError, match="multiple of record_every"):
        native.run(s0, None, 10, 3)
    with pytest.raises(ValueError, match="ctrl must have shape"):
        native.run(s0, jnp.zeros((2,)), 10)
    with pytest.raises(ValueError, match="qpos must end in nq=1"):
        native.initial_state(jnp.zeros(2))
