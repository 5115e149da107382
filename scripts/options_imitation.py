"""Imitation of the underpowered pendulum swing-up with the option HMM (thesis §3.5.1,
Figs 3.2-3.3), on the chapter-3 code (`hireps_jax.options`, "pendulum-torque").

Setting (thesis): 5 demonstrations of the three-band demonstrator (`three_band_torque`,
commanded torques within ±300 N m; the motor clips to ±30 N m), 3 options; activation
soft-max and sigmoid terminations on the squared expansion of the state
(features.Concat(Constant, Linear, Squared), i.e. [1, s, s, s², cross terms] — `Squared`
already holds the linear terms, so with Linear they appear twice, which only doubles
their L2 prior weight; pass --no-extra-linear for [1, Squared]); linear-Gaussian
sub-policies on the state with a constant offset (N(a | μ_o + F_o s, Σ_o)). The observed
actions are the demonstrator's commanded torques.

State ("a periodic representation of the angle"): --angle wrapped (default) uses the
task's observation (wrap(θ) ∈ [-π, π), θ̇), the angle the demonstrator's bands are cut in;
--angle sincos uses (cos θ, sin θ, θ̇), continuous across the bottom.

Per trial (seed = base seed folded with the trial index): a fresh demonstration set, a
random EM initialisation (sub-policy means ~ N(0, --init-scale²), Σ = --init-scale², uniform
activation, termination 0.1), --iterations Baum-Welch steps (`options.run`, vmapped over
trials, float64), then --rollouts rollouts of the imitated policy from the start state
(hanging down at rest) through the pendulum's dynamics (`OptionModel.sample_trajectory`).

Measured (claims of §3.5.1):
- convergence: the first iteration k after which the log-likelihood gains less than 1 %
  of its total rise, max_{j>=k} LL_j - LL_k < 0.01 (max_j LL_j - LL_0); median and range
  over trials ("convergence typically reached after about five EM iterations": holds if
  the median lies in 3..7);
- swing-up: a rollout swings up and holds if |θ| < 0.3 over its last 30 steps; a trial
  succeeds if most of its rollouts do ("the imitated policy swings up": holds if the
  Wilson 95 % interval of the share of successful trials lies above 50 %, fails if below);
- option usage: share of steps each option is active in the imitated rollouts (and the
  posterior occupancy on the demonstrations); options used > 5 % counted per trial ("uses
  2 of the 3 options": the share of trials with exactly 2, Wilson 95 %, same rule);
- the penalised log-likelihood never decreases (EM's guarantee).

Outputs under --out (default runs/options_imitation of the repository, never the
committed results/, which scripts/reproduce.py writes with an explicit --out):
summary.json (atomic), imitation.png (Fig 3.2c/d-like: phase plane of demonstrations and
imitated rollouts by option, θ(t), LL curves of all trials), terminations.png (Fig 3.3-like:
β_o(θ, θ̇) of trial 0).

    PYTHONPATH=$PWD:$PWD/.pp .venv/bin/python scripts/options_imitation.py \
        --trials 10 --iterations 30 --out runs/options_imitation
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hireps_jax import compile_cache  # noqa: E402
from hireps_jax import features as F  # noqa: E402
from hireps_jax import options as H  # noqa: E402
from hireps_jax import registry  # noqa: E402
from hireps_jax.experiment.verdicts import print_claims, verdict, wilson  # noqa: E402
from hireps_jax.physics import SimState  # noqa: E402

HOLD_STEPS = 30  # swing-up and hold: |θ| < HOLD_ANGLE over the last HOLD_STEPS steps
HOLD_ANGLE = 0.3
USED = 0.05  # an option is "used" if active on more than 5 % of the steps
CONVERGED = 0.01  # convergence: less than 1 % of the total rise still to come


# --- state representation ---------------------------------------------------------------

def state_dim(angle: str) -> int:
    return {"wrapped": 2, "sincos": 3}[angle]


def to_model(obs, angle: str):
    """Task observation(s) (wrap(θ), θ̇) [..., 2] -> the model's state [..., state_dim]."""
    if angle == "wrapped":
        return obs
    return jnp.stack([jnp.cos(obs[..., 0]), jnp.sin(obs[..., 0]), obs[..., 1]], axis=-1)


def to_obs(s, angle: str):
    """The model's state [..., state_dim] -> (wrap(θ), θ̇) [..., 2]."""
    if angle == "wrapped":
        return s
    return jnp.stack([jnp.arctan2(s[..., 1], s[..., 0]), s[..., 2]], axis=-1)


def build_model(n_options: int = 3, angle: str = "wrapped", extra_linear: bool = True) -> H.OptionModel:
    """3 options; soft-max activation and sigmoid terminations on [1, s, Squared(s)]
    (or [1, Squared(s)]); linear-Gaussian sub-policies μ_o + F_o s on the commanded torque."""
    parts = (F.Constant(), F.Linear(), F.Squared()) if extra_linear else (F.Constant(), F.Squared())
    gate = F.Concat(parts)
    return H.OptionModel(n_options, state_dim(angle), H.LinearGaussian(1, F.Concat((F.Linear(),))), gate, gate)


def env_step_fn(task, angle: str):
    """env_step(key, s, a) -> s_next on the model's state: one 33 Hz step of the
    torque pendulum (the motor clips the command to ±max_torque)."""

    def env_step(key, s, a):
        obs = to_obs(s, angle)
        env = SimState(obs[:1], obs[1:], jnp.zeros((), obs.dtype))
        return to_model(task.observe(None, task.step(key, None, env, a)[0]), angle)

    return env_step


def start_state(task, angle: str):
    return to_model(task.observe(None, task.reset(jax.random.key(0), None)), angle)


# --- the experiment pieces (jitted, vmapped over trials) -------------------------------

def trial_keys(seed: int, trials: int):
    """Per trial: (demonstrations, initialisation, rollouts) keys."""
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(jax.random.key(seed), i), 3))(
        jnp.arange(trials))
    return keys[:, 0], keys[:, 1], keys[:, 2]


def make_demonstrations(task, keys, n_demos: int, angle: str = "wrapped"):
    """Per key, `n_demos` demonstrations: model states [K, n, T, ds], torques [K, n, T, 1]
    and the task observations [K, n, T, 2]."""
    from hireps_envs.pendulum import demonstrations

    obs, actions = jax.jit(jax.vmap(lambda k: demonstrations(task, k, n_demos)))(keys)
    return to_model(obs, angle), actions, obs


def fit_trials(model, init_keys, states, actions, iterations: int, init_scale: float, prior=H.Prior()):
    """Baum-Welch per trial, vmapped over (initialisation, demonstration set)."""
    dtype = states.dtype
    for s, a in zip(np.asarray(states), np.asarray(actions)):
        H.check_inputs(model, s, a)  # eager validation of every demonstration set
    mask = jnp.ones(states.shape[1:3], bool)

    def one(key, s, a):
        params = model.init(key, scale=init_scale, dtype=dtype)
        return H.run(model, params, s, a, mask, iterations, prior)

    return jax.jit(jax.vmap(one))(init_keys, states, actions)


def posterior_occupancy(model, params, states, actions):
    """p(o_t | τ) of every demonstration of every trial: [K, n, T, O]."""
    mask = jnp.ones(states.shape[1:3], bool)
    post = jax.jit(jax.vmap(lambda p, s, a: H.posteriors(model, p, s, a, mask)))(params, states, actions)
    return post.occupancy


def rollouts(model, params, task, keys, n: int, angle: str = "wrapped"):
    """`n` rollouts of the imitated policy per trial from the start state: batched
    `Trajectory` [K, n, T, ...]."""
    env_step, s0 = env_step_fn(task, angle), start_state(task, angle)

    def per_trial(p, key):
        roll = lambda k: model.sample_trajectory(k, p, s0.astype(p.activation.dtype), env_step, task.horizon)  # noqa: E731
        return jax.vmap(roll)(jax.random.split(key, n))

    return jax.jit(jax.vmap(per_trial))(params, keys)


# --- metrics -----------------------------------------------------------------------------

def convergence_iteration(ll, fraction: float = CONVERGED, start: int = 0) -> int:
    """First k >= start with max_{j>=k} LL_j - LL_k < fraction · (max_j LL_j - LL_start)."""
    ll = np.asarray(ll, float)
    rise = ll[start:].max() - ll[start]
    if not rise > 0:
        return start
    ahead = np.maximum.accumulate(ll[::-1])[::-1] - ll  # best later value minus the current
    ok = np.nonzero(ahead[start:] < fraction * rise)[0]
    return int(start + ok[0])


def swings_up(theta) -> np.ndarray:
    """theta [..., T] wrapped angles -> [...] True where |θ| < HOLD_ANGLE over the last
    HOLD_STEPS steps."""
    return (np.abs(np.asarray(theta))[..., -HOLD_STEPS:] < HOLD_ANGLE).all(axis=-1)


def first_upright(theta) -> np.ndarray:
    """First step with |θ| < HOLD_ANGLE (T if none): [...]."""
    up = np.abs(np.asarray(theta)) < HOLD_ANGLE
    return np.where(up.any(-1), np.argmax(up, axis=-1), up.shape[-1])


def usage_counts(options, n_options: int) -> np.ndarray:
    """options [K, ...] int -> [K, O] share of steps each option is active."""
    o = np.asarray(options).reshape(options.shape[0], -1)
    return np.stack([np.bincount(row, minlength=n_options) / row.size for row in o])


def termination_grid(model, params, angle: str, v_max: float, n: int = 121):
    """β_o(θ, θ̇) on an n×n grid over [-π, π] × [-v_max, v_max]: (theta, omega, [O, n, n])."""
    theta = np.linspace(-np.pi, np.pi, n)
    omega = np.linspace(-v_max, v_max, n)
    tt, ww = np.meshgrid(theta, omega)  # rows: θ̇, columns: θ
    s = to_model(jnp.asarray(np.stack([tt, ww], -1).reshape(-1, 2), params.activation.dtype), angle)
    beta = jax.nn.sigmoid(model.termination_logits(params, s))  # [n·n, O]
    return theta, omega, np.asarray(beta).T.reshape(-1, n, n)


# --- figures -----------------------------------------------------------------------------

def _save(fig, path: Path) -> None:
    from hireps_jax.experiment import store

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=130, bbox_inches="tight")
    store.atomic_write_bytes(path, buf.getvalue())


def _option_colors(n):
    from hireps_jax.experiment import plots

    base = ["#0072B2", "#009E73", "#CC79A7", "#56B4E9", "#E69F00"] + list(plots.EXTRA_COLORS)  # not DEMO's
    return base[:n]


DEMO = "#D55E00"  # demonstrations: vermillion (the thesis' red circles)


def plot_imitation(path, demo_obs, roll_obs, roll_options, ll, conv, trial: int, n_show: int = 5):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_options = int(roll_options.max()) + 1 if roll_options.size else 1
    colors = _option_colors(max(n_options, 3))
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.3))
    for r, o in zip(roll_obs[trial][:n_show], roll_options[trial][:n_show]):
        for j in range(max(n_options, 3)):
            sel = o == j
            ax[0].plot(r[sel, 0], r[sel, 1], "D", color=colors[j], ms=3.5, alpha=0.9)
    for d in demo_obs[trial]:
        ax[0].plot(d[:, 0], d[:, 1], "o", mfc="none", mec=DEMO, ms=7, mew=0.8, alpha=0.7)
    handles = [plt.Line2D([], [], ls="", marker="o", mfc="none", mec=DEMO, label="demonstrations")]
    handles += [plt.Line2D([], [], ls="", marker="D", color=colors[j], label=f"imitated, option {j + 1}")
                for j in range(max(n_options, 3))]
    ax[0].legend(handles=handles, fontsize=7, loc="upper right")
    ax[0].set(xlabel="θ (rad, 0 = upright)", ylabel="θ̇ (rad/s)",
              title=f"c) demonstrations vs {n_show} imitated rollouts (trial {trial})")
    t = np.arange(demo_obs.shape[2])
    for d in demo_obs[trial]:
        ax[1].plot(t, d[:, 0], color=DEMO, lw=1, alpha=0.7)
    for r in roll_obs[trial][:n_show]:
        ax[1].plot(t, r[:, 0], color="#0072B2", lw=1, alpha=0.7, ls="--")
    ax[1].axhspan(-HOLD_ANGLE, HOLD_ANGLE, color="0.9")
    ax[1].legend(handles=[plt.Line2D([], [], color=DEMO, label="demonstrations"),
                          plt.Line2D([], [], color="#0072B2", ls="--", label="imitated")], fontsize=7)
    ax[1].set(xlabel="control step (33 Hz)", ylabel="θ (rad)", title="angle over time")
    for k, (curve, c) in enumerate(zip(ll, conv)):
        ax[2].plot(np.arange(len(curve)), curve, lw=1, color="0.3" if k else "#0072B2")
        ax[2].plot([c], [curve[c]], "o", ms=4, color=DEMO)
    ax[2].set(xlabel="EM iteration", ylabel="log-likelihood of the demonstrations",
              title=f"d) {len(ll)} trials (dot: < 1 % of the rise to come)")
    ax[2].grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_terminations(path, theta, omega, beta, usage, demo_obs, trial: int, abs_theta=None, torque=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = beta.shape[0]
    fig, ax = plt.subplots(1, n, figsize=(5.4 * n, 4.2), squeeze=False)
    for j in range(n):
        im = ax[0, j].imshow(beta[j], origin="lower", aspect="auto", vmin=0, vmax=1, cmap="viridis",
                             extent=(theta[0], theta[-1], omega[0], omega[-1]))
        for d in demo_obs[trial]:
            ax[0, j].plot(d[:, 0], d[:, 1], ".", color="w", ms=1.5, alpha=0.6)
        title = f"β_{j + 1}(θ, θ̇): option {j + 1}, used {usage[j]:.0%}"
        if abs_theta is not None:
            title += f"\ndemos: mean |θ| {abs_theta[j]:.2f}, mean τ {torque[j]:+.0f} N m"
        ax[0, j].set(xlabel="θ (rad)", ylabel="θ̇ (rad/s)" if j == 0 else None, title=title)
    fig.colorbar(im, ax=ax[0].tolist(), label="termination probability")
    _save(fig, path)
    plt.close(fig)


# --- main ----------------------------------------------------------------------------------

DEFAULT_OUT = ROOT / "runs" / "options_imitation"  # not results/: that holds the committed run


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--demos", type=int, default=5)
    ap.add_argument("--options", type=int, default=3)
    ap.add_argument("--rollouts", type=int, default=20)
    ap.add_argument("--init-scale", type=float, default=100.0, help="sd of the initial sub-policy means and Σ (N m)")
    ap.add_argument("--cov-scale", type=float, default=H.Prior().cov_scale,
                    help="prior ψ on the sub-policy covariances (Prior.cov_scale)")
    ap.add_argument("--angle", choices=("wrapped", "sincos"), default="wrapped")
    ap.add_argument("--no-extra-linear", action="store_true", help="gating features [1, Squared(s)]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help="output folder (default: runs/options_imitation of the repository)")
    ap.add_argument("--no-figures", action="store_true")
    return ap


def main(argv=None) -> dict:
    args = parser().parse_args(argv)
    compile_cache.enable()  # reruns with the same shapes load their executables

    jax.config.update("jax_enable_x64", True)
    from hireps_jax.experiment import store

    t_start = time.perf_counter()
    task = registry.make("pendulum-torque")
    model = build_model(args.options, args.angle, not args.no_extra_linear)
    prior = H.Prior(cov_scale=args.cov_scale)
    k_demo, k_init, k_roll = trial_keys(args.seed, args.trials)

    states, actions, demo_obs = make_demonstrations(task, k_demo, args.demos, args.angle)
    fit = fit_trials(model, k_init, states, actions, args.iterations, args.init_scale, prior)
    traj = rollouts(model, fit.params, task, k_roll, args.rollouts, args.angle)
    occ = posterior_occupancy(model, fit.params, states, actions)
    jax.block_until_ready((fit, traj, occ))
    seconds = time.perf_counter() - t_start

    ll = np.asarray(fit.log_likelihood)
    pen = np.asarray(fit.penalised)
    demo_obs = np.asarray(demo_obs)
    roll_obs = np.asarray(to_obs(traj.states, args.angle))
    roll_options = np.asarray(traj.options)
    O, K = args.options, args.trials

    # convergence
    conv = np.array([convergence_iteration(c) for c in ll])
    conv_from1 = np.array([convergence_iteration(c, start=1) for c in ll]) if args.iterations >= 1 else conv
    tol = 1e-9 * np.abs(pen[:, :-1]) + 1e-9
    pen_monotone = (np.diff(pen, axis=1) >= -tol).all(axis=1)
    ll_monotone = (np.diff(ll, axis=1) >= -tol).all(axis=1)
    late_gain = (ll[:, -1] - ll[:, max(0, args.iterations - 5)]) / np.maximum(ll.max(1) - ll[:, 0], 1e-300)

    # swing-up
    roll_up = swings_up(roll_obs[..., 0])  # [K, R]
    demo_up = swings_up(demo_obs[..., 0])  # [K, n]
    trial_up = roll_up.mean(1) > 0.5
    up_share = wilson(int(trial_up.sum()), K)
    up_pooled = wilson(int(roll_up.sum()), roll_up.size)
    t_up_roll = first_upright(roll_obs[..., 0])
    t_up_demo = first_upright(demo_obs[..., 0])

    # option usage
    use_roll = usage_counts(roll_options, O)  # [K, O]
    use_post = np.asarray(occ).reshape(K, -1, O).mean(1)  # [K, O]
    n_used_roll = (use_roll > USED).sum(1)
    n_used_post = (use_post > USED).sum(1)
    two_roll = wilson(int((n_used_roll == 2).sum()), K)
    two_post = wilson(int((n_used_post == 2).sum()), K)

    # option roles in the demonstrations' posterior: where (|θ|) and what (torque) each option does
    w = np.asarray(occ)  # [K, n, T, O]
    abs_theta = np.abs(demo_obs[..., 0])[..., None]
    torque = np.asarray(actions)[..., 0][..., None]
    wsum = np.maximum(w.sum((1, 2)), 1e-300)
    role_theta = (w * abs_theta).sum((1, 2)) / wsum
    role_torque = (w * torque).sum((1, 2)) / wsum

    conv_verdict = "holds" if 3 <= np.median(conv) <= 7 else "does not hold"
    claims = [
        {
            "claim": "EM never lowers the (penalised) log-likelihood",
            "check": "penalised LL non-decreasing in every trial (float64, rel. tol 1e-9)",
            "number": f"{int(pen_monotone.sum())}/{K} trials monotone (unpenalised LL: {int(ll_monotone.sum())}/{K})",
            "verdict": "holds" if pen_monotone.all() else "does not hold",
        },
        {
            "claim": "convergence typically reached after about five EM iterations",
            "check": "first k with < 1 % of the total LL rise still to come; median in 3..7",
            "number": f"median {np.median(conv):g}, range {conv.min()}-{conv.max()} "
                      f"(rise counted from iteration 1: median {np.median(conv_from1):g}, "
                      f"range {conv_from1.min()}-{conv_from1.max()})",
            "verdict": conv_verdict,
        },
        {
            "claim": "the imitated policy swings up (and holds)",
            "check": f"|θ| < {HOLD_ANGLE} over the last {HOLD_STEPS} steps in most of a trial's "
                     f"{args.rollouts} rollouts; share of trials, Wilson 95 % > 50 %",
            "number": f"{int(trial_up.sum())}/{K} trials = {up_share[0]:.0%} [{up_share[1]:.0%}, {up_share[2]:.0%}]; "
                      f"pooled rollouts {up_pooled[0]:.0%} [{up_pooled[1]:.0%}, {up_pooled[2]:.0%}]; "
                      f"demonstrator {demo_up.mean():.0%}",
            "verdict": verdict(up_share, low=0.5),
        },
        {
            "claim": "the imitated policy uses 2 of the 3 options",
            "check": f"options active on > {USED:.0%} of the imitated rollouts' steps; share of trials with "
                     "exactly 2, Wilson 95 % > 50 %",
            "number": f"{int((n_used_roll == 2).sum())}/{K} = {two_roll[0]:.0%} [{two_roll[1]:.0%}, {two_roll[2]:.0%}] "
                      f"(counts {np.bincount(n_used_roll, minlength=O + 1).tolist()} for 0..{O}; "
                      f"posterior of the demos: {int((n_used_post == 2).sum())}/{K})",
            "verdict": verdict(two_roll, low=0.5),
        },
    ]

    per_trial = []
    for k in range(K):
        per_trial.append({
            "trial": k,
            "log_likelihood": ll[k],
            "penalised": pen[k],
            "convergence_iteration": int(conv[k]),
            "convergence_iteration_from_1": int(conv_from1[k]),
            "late_gain_share": float(late_gain[k]),
            "penalised_monotone": bool(pen_monotone[k]),
            "swing_up_rollouts": float(roll_up[k].mean()),
            "swing_up_demonstrations": float(demo_up[k].mean()),
            "first_upright_step_rollouts_median": float(np.median(t_up_roll[k])),
            "first_upright_step_demonstrations_median": float(np.median(t_up_demo[k])),
            "usage_rollouts": use_roll[k],
            "usage_posterior": use_post[k],
            "options_used_rollouts": int(n_used_roll[k]),
            "options_used_posterior": int(n_used_post[k]),
            "option_mean_abs_theta_posterior": role_theta[k],
            "option_mean_torque_posterior": role_torque[k],
            "policy_mean": np.asarray(fit.params.policy.mean[k, :, 0]),
            "policy_gain": np.asarray(fit.params.policy.gain[k, :, 0]),
            "policy_sd": np.sqrt(np.asarray(fit.params.policy.cov[k, :, 0, 0])),
        })

    summary = {
        "setting": {
            "task": "pendulum-torque", "demonstrator": "three_band_torque (commanded torques, ±300 N m)",
            "trials": K, "iterations": args.iterations, "demonstrations": args.demos, "options": O,
            "rollouts_per_trial": args.rollouts, "angle": args.angle,
            "state": "(wrap(θ), θ̇)" if args.angle == "wrapped" else "(cos θ, sin θ, θ̇)",
            "gating_features": "[1, s, Squared(s)]" if not args.no_extra_linear else "[1, Squared(s)]",
            "sub_policy": "N(a | μ_o + F_o s, Σ_o) on the commanded torque",
            "init_scale": args.init_scale, "prior": prior._asdict(), "seed": args.seed, "dtype": "float64",
            "swing_up": f"|θ| < {HOLD_ANGLE} over the last {HOLD_STEPS} steps",
            "used_option": f"active on > {USED:.0%} of the steps",
            "convergence": "first k with max_{j>=k} LL_j - LL_k < 0.01 (max LL - LL_0)",
        },
        "claims": claims,
        "aggregate": {
            "convergence_iteration": {"median": float(np.median(conv)), "min": int(conv.min()), "max": int(conv.max()),
                                      "values": conv},
            "convergence_iteration_from_1": {"median": float(np.median(conv_from1)), "min": int(conv_from1.min()),
                                             "max": int(conv_from1.max())},
            "final_log_likelihood_per_step": {"median": float(np.median(ll[:, -1]) / (args.demos * task.horizon)),
                                              "min": float(ll[:, -1].min() / (args.demos * task.horizon)),
                                              "max": float(ll[:, -1].max() / (args.demos * task.horizon))},
            "swing_up_trials": {"share": up_share[0], "wilson95": up_share[1:3]},
            "swing_up_rollouts_pooled": {"share": up_pooled[0], "wilson95": up_pooled[1:3]},
            "swing_up_demonstrations": float(demo_up.mean()),
            "options_used_rollouts_counts": np.bincount(n_used_roll, minlength=O + 1),
            "options_used_posterior_counts": np.bincount(n_used_post, minlength=O + 1),
            "exactly_two_used_rollouts": {"share": two_roll[0], "wilson95": two_roll[1:3]},
            "exactly_two_used_posterior": {"share": two_post[0], "wilson95": two_post[1:3]},
            "demo_torque_at_limit_share": float((np.abs(np.asarray(actions)) >= 300.0 - 1e-9).mean()),
        },
        "per_trial": per_trial,
        "seconds": seconds,
        "figures_trial": 0,
        "environment": store.environment_record(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.no_figures:
        v_max = float(np.ceil(1.2 * np.abs(demo_obs[0, ..., 1]).max()))  # the demonstrations' box
        plot_imitation(args.out / "imitation.png", demo_obs, roll_obs, roll_options, ll, conv, trial=0)
        theta, omega, beta = termination_grid(model, jax.tree.map(lambda x: x[0], fit.params), args.angle, v_max)
        plot_terminations(args.out / "terminations.png", theta, omega, beta, use_roll[0], demo_obs, trial=0,
                          abs_theta=role_theta[0], torque=role_torque[0])
    store.write_json(args.out / "summary.json", summary)

    print(f"{K} trials, {args.iterations} EM iterations, {args.demos} demonstrations, {O} options, "
          f"angle {args.angle}; {seconds:.1f} s (fit + rollouts incl. compilation)")
    print("per trial: conv | swing-up | usage rollouts | usage posterior | final LL")
    for k in range(K):
        print(f"  {k:2d}: {conv[k]:2d} | {roll_up[k].mean():4.0%} | "
              f"{' '.join(f'{u:.2f}' for u in use_roll[k])} | {' '.join(f'{u:.2f}' for u in use_post[k])} | "
              f"{ll[k, -1]:.1f}")
    print()
    print_claims(claims, 58)
    print(f"-> {args.out}")
    return summary


if __name__ == "__main__":
    main()
