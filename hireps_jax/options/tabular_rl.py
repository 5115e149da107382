"""Option discovery by probabilistic reinforcement learning on tabular worlds (thesis §3.3,
Table 3.1; the discrete experiments of §3.5.2, Figs 3.4-3.6).

The hierarchical policy (§3.5.2, "For the hierarchical policy, we used the tabular
features for the activation and termination policies. The sub-policies were
state-independent multinomial distributions over the four actions"):

- activation π(o|s) = softmax_o(θ_O[:, s]), `StateIndex` features (one-hot of s);
- terminations β_o(s) = sigmoid(θ_B[o, s]), the same features;
- sub-policies π(a|o), `Multinomial(4)` without a state index.

The model's state vector is (state index, steps taken, done, return so far): the first
coordinate is what `StateIndex` reads, the others let `OptionModel.sample_trajectory`
run on `GridWorld.step` unchanged (its reward is the return's increment).

One iteration (Table 3.1), vmappable over seeds and over the traced `Hyper`:

1. sample `Config.episodes` episodes with the option policy (`sample_episodes`: the
   option model samples b_t, o_t, a_t, the gridworld steps);
2. estimate Q from the experienced transitions (`Config.estimator`):
   - "q-learning": tabular Q-learning, `q_sweeps` passes over the new transitions in
     the order they happened (step size `Hyper.q_step`, discount `Hyper.gamma`), Q
     carried over from the previous iteration (`q_learning`);
   - "lspi": least-squares policy iteration (Lagoudakis and Parr 2003) with tabular
     features φ(s, a) = e_{(s,a)} on all transitions seen so far (`Stats`),
     `lstdq_iterations` LSTDQ solves with greedy improvement between them, starting
     from the greedy policy of the previous iteration's Q (`lspi`, `lstdq`);
   a transition into the goal does not bootstrap; the time-out at T does (the step
   count is not part of the state);
3. RL weights w_t = exp((Q(s_t, a_t) − V(s_t)) / η) with η = 1 (`rl_weights`);
4. `Config.em_iterations` EM iterations on the sampled trajectories, every M-step weight
   multiplied by w_t (§3.3.2), from the current parameters (`em_fit`);
5. the policy learning rate of §3.5.2: π̃ = α π_EM + (1 − α) π_old, α = 0.1 (`mix`).

V(s): the soft value V(s) = η log Σ_a exp(Q(s, a) / η), so w_t = softmax(Q(s_t, ·)/η)[a_t]
(the Boltzmann probability of the action taken). Any V that depends on s only gives the
same per-state target p(a|s) ∝ q(a|s) exp(Q(s, a)/η) of eq. 3.18; V decides how much
each visit of a state counts relative to visits of other states, which matters here
because the sub-policies are shared by all states. With the soft value every visit
carries weight ≤ 1 and the weights of the actions of a state sum to 1; with V = E_π[Q]
the weights exp(Q − E_π Q) are unbounded (Q spans several hundred in these worlds:
rewards −1 per step, up to +499 at the goal), overflow float32 (e^{88}) and let a
few states dominate the shared sub-policies. Both equal exp(advantage) up to a
per-state factor.

The M-step (`Config.mstep`):
- "tabular" (default): the E-step of `em` (`em.posteriors`) and, for the one-hot
  features, the closed-form maximiser of the weighted objectives of eqs. 3.14-3.16 plus a
  Dirichlet / Beta prior: π(o|s) ∝ C(s, o) + O κ m(o|s) with
  C(s, o) = Σ_t w_t w_O(t) t_O(t, o) [s_t = s], and β_o(s) = (B¹ + 2κ m_β) / (B¹ + B⁰ + 2κ)
  with B¹ = Σ_t w_t w_B(t, o) t_B(t, o) [s_{t+1} = s] (B⁰ with 1 − t_B); the sub-policies
  by `Multinomial.fit` (weighted counts w_t p(o_t = o | τ) plus κ per cell).
  κ = `Hyper.pseudo_count`; the prior means m, m_β are the previous tables
  (`Config.prior_mean` "previous", default: a state the batch does not reach keeps its
  tables) or uniform / 0.5 ("uniform": such a state drifts towards the uniform
  activation and β = 0.5 by α per iteration, as with the "newton" M-step).
- "newton": `em.run` with `sample_weights`, the generic M-step (Newton on θ_O, θ_B
  with L2 priors). It maximises the same objectives up to the prior (L2 on the logits:
  states without data go to the uniform activation and β = 0.5, as with prior_mean
  "uniform") but builds the dense Hessian of all O·S activation parameters: 4 s per EM
  iteration for O = 8 on the obstacle world on 2 CPU cores, against milliseconds for
  the closed form. The tests check that both agree.

With `Config.learn_terminations` False ("terminations disabled", Fig 3.6b) β ≡ 1: the
termination logits are fixed at `NO_TERMINATION_LOGIT` and never fitted, so an option is
drawn afresh from π(o|s) at every step.

The α-mixing (`mix`) acts on the probabilities of each table, then goes back to the
parameters:
    π̃(o|s)  = α π_EM(o|s) + (1 − α) π_old(o|s),      θ_O[:, s] ← log π̃(·|s);
    β̃_o(s) = α β_EM,o(s) + (1 − α) β_old,o(s),       θ_B[o, s] ← log β̃ − log(1 − β̃);
    π̃(a|o)  = α π_EM(a|o) + (1 − α) π_old(a|o),      log_probs[o] ← log π̃(·|o);
each computed in log space (logaddexp of log α + log p_EM and log(1 − α) + log p_old,
and the same for 1 − β), so saturated tables stay finite. softmax(log π̃) = π̃ because
π̃ sums to one, so the new activation is exactly the mixture. This mixes each component
of the hierarchical policy (the thesis' π̃(a|s, ō)), not the marginal flat policy.

Initialisation: uniform activation, β_o(s) = `Hyper.termination_prior` everywhere (the
"termination prior" of Fig 3.6a), sub-policy logits ~ N(0, `Hyper.init_scale`²); Q and
the LSTDQ ridge target are `Hyper.q_init` = 0, as in the Q-learning baselines
(`qlearning.init_q`): optimistic against the −1 per step, so the weights favour actions
and paths towards pairs never tried (state-action pairs without data get exactly
q_init from LSTDQ). `q_never(γ)` = −1/(1 − γ), the discounted value of never arriving,
is the pessimistic alternative. Choices the thesis does not state
(episodes per iteration, γ, Q-learning step, sweeps, LSTDQ iterations, ridge,
pseudo-counts, sub-policy initialisation) are ours and listed in `Config` and `Hyper`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from hireps_jax import features as F
from hireps_jax.options import em as EM
from hireps_jax.options.model import Multinomial, OptionModel, OptionParams, Prior, StateIndex, state_index

ESTIMATORS = ("q-learning", "lspi")
MSTEPS = ("tabular", "newton")
PRIOR_MEANS = ("previous", "uniform")
NO_TERMINATION_LOGIT = 50.0  # β = sigmoid(50) = 1 in float32: terminations disabled
N_ACTIONS = 4
STATE_DIM = 4  # (state index, steps taken, done, return so far)


@dataclasses.dataclass(frozen=True)
class Config:
    """Static structure of a run (hashable; changes recompile)."""

    n_options: int = 8
    em_iterations: int = 3
    episodes: int = 1  # M, episodes sampled per iteration
    estimator: str = "lspi"
    learn_terminations: bool = True
    lstdq_iterations: int = 5
    q_sweeps: int = 1
    mstep: str = "tabular"
    newton_steps: int = 5  # mstep "newton" only
    prior_mean: str = "previous"  # tabular M-step: pseudo-counts κ around the previous tables or "uniform"

    def __post_init__(self):
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.prior_mean not in PRIOR_MEANS:
            raise ValueError(f"prior_mean must be one of {PRIOR_MEANS}, got {self.prior_mean!r}")
        if self.mstep not in MSTEPS:
            raise ValueError(f"mstep must be one of {MSTEPS}, got {self.mstep!r}")
        for name in ("n_options", "episodes", "lstdq_iterations", "q_sweeps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.em_iterations < 0:
            raise ValueError(f"em_iterations must be >= 0, got {self.em_iterations}")


class Hyper(NamedTuple):
    """Traced hyperparameters (vmappable)."""

    alpha: float = 0.1  # policy learning rate (§3.5.2)
    eta: float = 1.0  # temperature of the RL weights (§3.3.1: 1 in the discrete case)
    gamma: float = 0.99  # discount of Q-learning and LSTDQ
    q_step: float = 0.1  # Q-learning step size
    ridge: float = 1e-3  # LSTDQ ridge λ, towards q_init
    termination_prior: float = 0.5  # initial β_o(s)
    init_scale: float = 1.0  # sd of the initial sub-policy logits
    pseudo_count: float = 1e-2  # κ: Dirichlet / Beta prior of the tabular M-step
    q_init: float = 0.0  # initial Q and the LSTDQ ridge target (0: as the Q-learning baselines)


class Stats(NamedTuple):
    """LSTDQ sufficient statistics for tabular features (sums over transitions)."""

    count: jax.Array  # [S, A] n(s, a)
    reward: jax.Array  # [S, A] Σ r
    next: jax.Array  # [S, A, S] n(s, a, s') over transitions that bootstrap (s' not the goal)


class Batch(NamedTuple):
    """Sampled episodes, padded to T steps; `valid` marks the steps taken."""

    states: jax.Array  # [M, T, 4] model states (index, t, done, return)
    index: jax.Array  # [M, T] int32 s_t
    actions: jax.Array  # [M, T] int32
    rewards: jax.Array  # [M, T]
    next_index: jax.Array  # [M, T] int32 s_{t+1}
    valid: jax.Array  # [M, T] bool
    terminal: jax.Array  # [M, T] bool: valid and s_{t+1} is the goal
    options: jax.Array  # [M, T] int32 o_t as sampled
    terminations: jax.Array  # [M, T] bool b_t as sampled
    steps: jax.Array  # [M] int32 steps to the goal (T if not reached)
    returns: jax.Array  # [M]


class LearnerState(NamedTuple):
    params: OptionParams
    q: jax.Array  # [S, A]
    stats: Stats


class IterationStats(NamedTuple):
    steps: jax.Array  # [M] steps to the goal per episode
    returns: jax.Array  # [M]
    reached: jax.Array  # [M] bool
    weight_mean: jax.Array  # () mean RL weight over valid steps
    switches: jax.Array  # () share of valid steps t >= 1 where the option changed


@runtime_checkable
class TabularWorld(Protocol):
    """What the learner needs of a world (`hireps_envs.gridworld.GridWorld` is one):
    states 0..n_states-1, a start and an absorbing goal, episodes of `horizon` steps,
    and pure `reset() -> state` / `step(key, state, action) -> (state, reward)` on a
    state with fields `pos`, `t`, `done`. The engine runs such a task with
    setting = "options" (`TabularOptionRL`, `step_runner.TabularOptionsExperiment`)."""

    horizon: int

    @property
    def n_states(self) -> int: ...

    @property
    def start(self) -> int: ...

    @property
    def goal(self) -> int: ...

    def reset(self, key=None): ...

    def step(self, key, state, action): ...


@dataclasses.dataclass(frozen=True)
class TabularOptionRL:
    """Table 3.1 on a tabular world in the engine's learner form: `init(key, hp)` and
    `hyperparameters()` (the fields of `Hyper`, traced) as the other learners; one
    learning iteration is `iteration` with `config`."""

    n_states: int
    config: Config = Config()

    @property
    def n_options(self) -> int:
        return self.config.n_options

    def hyperparameters(self) -> dict[str, float]:
        return Hyper()._asdict()

    def init(self, key, hp) -> LearnerState:
        return init(key, self.n_states, self.config, Hyper(**hp))


# --- the model ------------------------------------------------------------------------


def model_for(n_states: int, n_options: int) -> OptionModel:
    """Tabular activation and terminations, state-independent multinomial sub-policies."""
    tab = F.Concat((StateIndex(n_states),))
    return OptionModel(n_options, STATE_DIM, Multinomial(N_ACTIONS), tab, tab)


def q_never(gamma):
    """−1 / (1 − γ): the discounted return of −1 per step forever."""
    return -1.0 / (1.0 - gamma)


def init(key, n_states: int, config: Config, hyper: Hyper = Hyper(), dtype=jnp.float32) -> LearnerState:
    model = model_for(n_states, config.n_options)
    p = jnp.asarray(hyper.termination_prior, dtype)
    logit = jnp.log(p) - jnp.log1p(-p) if config.learn_terminations else jnp.asarray(NO_TERMINATION_LOGIT, dtype)
    params = OptionParams(
        activation=jnp.zeros((config.n_options, n_states), dtype),
        termination=jnp.full((config.n_options, n_states), logit, dtype),
        policy=model.policy.init(key, config.n_options, STATE_DIM, hyper.init_scale, dtype),
    )
    q = jnp.full((n_states, N_ACTIONS), hyper.q_init, dtype)
    stats = Stats(jnp.zeros((n_states, N_ACTIONS), dtype), jnp.zeros((n_states, N_ACTIONS), dtype),
                  jnp.zeros((n_states, N_ACTIONS, n_states), dtype))
    return LearnerState(params, q, stats)


def tables(params: OptionParams):
    """(π(o|s) [S, O], β_o(s) [O, S], π(a|o) [O, A]) as probabilities."""
    return (jax.nn.softmax(params.activation, axis=0).T, jax.nn.sigmoid(params.termination),
            jnp.exp(params.policy.log_probs))


def flat_policy(params: OptionParams):
    """π(a|s) = Σ_o π(o|s) π(a|o) [S, A]: the action distribution right after a termination."""
    act, _, pol = tables(params)
    return act @ pol


# --- sampling -------------------------------------------------------------------------


def sample_episodes(key, world, model: OptionModel, params: OptionParams, n: int) -> Batch:
    """`n` episodes of the option policy on `world` (`OptionModel.sample_trajectory` for
    T + 1 decisions through `world.step`; the last decision only gives s_T)."""
    dtype = params.activation.dtype
    T = world.horizon

    def env_step(k, s, a):
        g = world.reset()._replace(pos=state_index(s), t=s[1].astype(jnp.int32), done=s[2] > 0.5)
        new, r = world.step(k, g, a)
        return jnp.stack([new.pos.astype(dtype), new.t.astype(dtype), new.done.astype(dtype), s[3] + r.astype(dtype)])

    s0 = jnp.array([world.start, 0.0, 0.0, 0.0], dtype)
    sample = jax.vmap(lambda k: model.sample_trajectory(k, params, s0, env_step, T + 1))
    traj = sample(jax.random.split(key, n))
    states, nxt = traj.states[:, :T], traj.states[:, 1:]
    valid = states[..., 2] < 0.5
    index, next_index = state_index(states), state_index(nxt)
    return Batch(
        states=states,
        index=index,
        actions=traj.actions[:, :T].astype(jnp.int32),
        rewards=jnp.where(valid, nxt[..., 3] - states[..., 3], 0.0),
        next_index=next_index,
        valid=valid,
        terminal=valid & (next_index == world.goal),
        options=traj.options[:, :T],
        terminations=traj.terminations[:, :T],
        steps=nxt[:, -1, 1].astype(jnp.int32),
        returns=nxt[:, -1, 3],
    )


# --- Q estimation ---------------------------------------------------------------------


def q_learning(q, batch: Batch, gamma, step, sweeps: int = 1):
    """Tabular Q-learning over the batch's transitions (episode by episode, in time
    order), `sweeps` passes: Q(s,a) += step (r + γ max_a' Q(s',a') − Q(s,a)), no
    bootstrap into the goal."""
    xs = tuple(x.reshape(-1) for x in (batch.index, batch.actions, batch.rewards, batch.next_index,
                                      batch.valid, batch.terminal))

    def update(q, x):
        s, a, r, s2, v, term = x
        target = r + gamma * jnp.where(term, 0.0, q[s2].max())
        return q.at[s, a].add(jnp.where(v, step * (target - q[s, a]), 0.0)), None

    def sweep(q, _):
        return jax.lax.scan(update, q, xs)[0], None

    return jax.lax.scan(sweep, q, None, length=sweeps)[0]


def accumulate(stats: Stats, batch: Batch) -> Stats:
    """Add the batch's valid transitions to the LSTDQ statistics."""
    S, A = stats.count.shape
    v = batch.valid.reshape(-1).astype(stats.count.dtype)
    s, a, s2 = batch.index.reshape(-1), batch.actions.reshape(-1), batch.next_index.reshape(-1)
    boot = v * (~batch.terminal.reshape(-1))
    return Stats(
        count=stats.count.at[s, a].add(v),
        reward=stats.reward.at[s, a].add(v * batch.rewards.reshape(-1)),
        next=stats.next.at[s, a, s2].add(boot),
    )


def lstdq(stats: Stats, policy, gamma, ridge, q_prior):
    """LSTDQ (Lagoudakis and Parr 2003) for the policy `policy` [S, A] (probabilities)
    with tabular features φ(s, a) = e_{(s,a)} and ridge λ towards `q_prior`:

        (Σ_n φ_n (φ_n − γ φ'_n)ᵀ + λ I) w = Σ_n φ_n r_n + λ w_0,
        φ'_n = Σ_a' π(a'|s'_n) φ(s'_n, a') (0 when s'_n is terminal).

    For tabular features Σ φ φᵀ = diag n(s, a) and Σ φ φ'ᵀ = n(s, a, s') π(a'|s'), so
    w = Q solves Q = c + G V, V(s) = Σ_a π(a|s) Q(s, a), with c = (Σ r + λ w_0) / (n + λ),
    G = γ n(s, a, s') / (n + λ): an S × S solve (I − Π G) V = Π c instead of the
    (S·A) × (S·A) one (`lstdq_dense` is the textbook form; the tests check they agree).
    Model-based: count 1, next = P(s'|s, a), reward R(s, a) and λ → 0 give Q^π exactly."""
    d = stats.count + ridge
    c = (stats.reward + ridge * q_prior) / d
    G = gamma * stats.next / d[..., None]
    pi_g = jnp.einsum("sa,sat->st", policy, G)
    pi_c = jnp.sum(policy * c, axis=-1)
    n = pi_g.shape[0]
    V = jnp.linalg.solve(jnp.eye(n, dtype=pi_g.dtype) - pi_g, pi_c)
    return c + jnp.einsum("sat,t->sa", G, V)


def lstdq_dense(phi, phi_next, rewards, gamma, ridge, w0):
    """Textbook LSTDQ: phi [N, k] features of (s_n, a_n), phi_next [N, k] the policy's
    expected features of s'_n (0 if terminal), rewards [N]; returns w [k]."""
    k = phi.shape[1]
    A = phi.T @ (phi - gamma * phi_next) + ridge * jnp.eye(k, dtype=phi.dtype)
    b = phi.T @ rewards + ridge * w0
    return jnp.linalg.solve(A, b)


def greedy(q):
    """The deterministic greedy policy [S, A] (first maximum)."""
    return jax.nn.one_hot(jnp.argmax(q, axis=-1), q.shape[-1], dtype=q.dtype)


def lspi(stats: Stats, q, gamma, ridge, q_prior, iterations: int):
    """`iterations` LSTDQ evaluations, each of the greedy policy of the previous Q."""

    def body(q, _):
        return lstdq(stats, greedy(q), gamma, ridge, q_prior), None

    return jax.lax.scan(body, q, None, length=iterations)[0]


def rl_weights(q, index, actions, eta=1.0):
    """w = exp((Q(s, a) − V(s)) / η) with the soft value V(s) = η log Σ_a exp(Q(s, a)/η)
    (module docstring): index, actions [...] -> [...] in (0, 1]."""
    qs = q[index]  # [..., A]
    z = (qs - jnp.max(qs, axis=-1, keepdims=True)) / eta  # differences first: exact where Q ~ 1e2
    za = jnp.take_along_axis(z, actions[..., None], axis=-1)[..., 0]
    return jnp.exp(za - jax.scipy.special.logsumexp(z, axis=-1))


# --- EM and the policy update -----------------------------------------------------------


def tabular_mstep(model: OptionModel, params: OptionParams, states, actions, post, mask, weights,
                  pseudo_count, learn_terminations: bool = True, prior_mean: str = "previous") -> OptionParams:
    """The closed-form weighted M-step for one-hot activation / termination features
    (module docstring); arguments as `mstep.mstep` ([N, T] batch, batched posterior)."""
    n_states = model.activation_features.parts[0].n_states
    dtype = post.occupancy.dtype
    w = jnp.where(mask, weights, 0.0).astype(dtype)
    idx = state_index(states).reshape(-1)
    idx = jnp.where(mask.reshape(-1), idx, 0)
    O = model.n_options
    seg = functools.partial(jax.ops.segment_sum, num_segments=n_states)

    act = seg((w * post.w_O)[..., None].reshape(-1, 1) * post.t_O.reshape(-1, O), idx)  # [S, O]
    if prior_mean == "previous":  # Dirichlet with mean π_old(·|s) and strength O κ
        act = act + O * pseudo_count * jax.nn.softmax(params.activation, axis=0).T
    else:
        act = act + pseudo_count
    log_act = jnp.log(act) - jnp.log(jnp.sum(act, axis=-1, keepdims=True))
    new = params._replace(activation=log_act.T)

    if learn_terminations:
        nxt = jnp.concatenate([state_index(states)[:, 1:], state_index(states)[:, -1:]], axis=1).reshape(-1)
        wb = (w[..., None] * post.w_B).reshape(-1, O)
        tb = post.t_B.reshape(-1, O)
        nxt = jnp.where(jnp.any(wb > 0, axis=-1), nxt, 0)
        b1, b0 = seg(wb * tb, nxt).T, seg(wb * (1.0 - tb), nxt).T  # [O, S]
        if prior_mean == "previous":  # Beta with mean β_old and strength 2 κ
            b1 = b1 + 2 * pseudo_count * jax.nn.sigmoid(params.termination)
            b0 = b0 + 2 * pseudo_count * jax.nn.sigmoid(-params.termination)
        else:
            b1, b0 = b1 + pseudo_count, b0 + pseudo_count
        new = new._replace(termination=jnp.log(b1) - jnp.log(b0))

    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    prior = Prior(dirichlet=pseudo_count)
    policy = model.policy.fit(params.policy, flat(states), flat(actions), flat(w[..., None] * post.occupancy), prior)
    return new._replace(policy=policy)


def em_fit(model: OptionModel, params: OptionParams, states, actions, mask, weights, config: Config,
           hyper: Hyper) -> OptionParams:
    """`config.em_iterations` weighted EM iterations from `params`."""
    if config.mstep == "newton":
        prior = Prior(dirichlet=hyper.pseudo_count)
        out = EM.run(model, params, states, actions, mask, config.em_iterations, prior, weights,
                     config.newton_steps).params
        return out if config.learn_terminations else out._replace(termination=params.termination)

    def body(p, _):
        post = EM.posteriors(model, p, states, actions, mask)
        return tabular_mstep(model, p, states, actions, post, mask, weights, hyper.pseudo_count,
                             config.learn_terminations, config.prior_mean), None

    return jax.lax.scan(body, params, None, length=config.em_iterations)[0]


def mix(old: OptionParams, new: OptionParams, alpha, learn_terminations: bool = True) -> OptionParams:
    """π̃ = α π_new + (1 − α) π_old for each table, back to parameters (module docstring)."""
    la, lb = jnp.log(alpha), jnp.log1p(-alpha)
    lse = jnp.logaddexp
    act = lse(la + jax.nn.log_softmax(new.activation, axis=0), lb + jax.nn.log_softmax(old.activation, axis=0))
    pol = lse(la + new.policy.log_probs, lb + old.policy.log_probs)
    out = old._replace(activation=act, policy=old.policy._replace(log_probs=pol))
    if learn_terminations:
        log_b = lse(la + jax.nn.log_sigmoid(new.termination), lb + jax.nn.log_sigmoid(old.termination))
        log_nb = lse(la + jax.nn.log_sigmoid(-new.termination), lb + jax.nn.log_sigmoid(-old.termination))
        out = out._replace(termination=log_b - log_nb)
    return out


# --- the learner ----------------------------------------------------------------------


def iteration(key, world, config: Config, hyper: Hyper, state: LearnerState):
    """One iteration of Table 3.1 -> (new state, IterationStats)."""
    model = model_for(world.n_states, config.n_options)
    dtype = state.q.dtype
    batch = sample_episodes(key, world, model, state.params, config.episodes)
    stats = state.stats
    if config.estimator == "lspi":
        stats = accumulate(stats, batch)
        q = lspi(stats, state.q, hyper.gamma, hyper.ridge, hyper.q_init, config.lstdq_iterations)
    else:
        q = q_learning(state.q, batch, hyper.gamma, hyper.q_step, config.q_sweeps)
    w = jnp.where(batch.valid, rl_weights(q, batch.index, batch.actions, hyper.eta), 0.0).astype(dtype)
    fitted = em_fit(model, state.params, batch.states, batch.actions, batch.valid, w, config, hyper)
    params = mix(state.params, fitted, hyper.alpha, config.learn_terminations)
    nv = jnp.maximum(batch.valid.sum(), 1)
    later = batch.valid[:, 1:]
    switched = (batch.options[:, 1:] != batch.options[:, :-1]) & later
    info = IterationStats(
        steps=batch.steps,
        returns=batch.returns,
        reached=batch.steps < world.horizon,
        weight_mean=w.sum() / nv,
        switches=switched.sum() / jnp.maximum(later.sum(), 1),
    )
    return LearnerState(params, q, stats), info


def train(key, world, config: Config = Config(), hyper: Hyper = Hyper(), n_iterations: int = 40):
    """`n_iterations` iterations from `init` -> (final LearnerState, IterationStats with a
    leading iteration axis: steps [L, M]). Pure; jit with world, config, n_iterations
    static and vmap over keys / hyper (`train_batch`)."""
    k_init, k_run = jax.random.split(key)
    state = init(k_init, world.n_states, config, hyper)

    def body(state, i):
        return iteration(jax.random.fold_in(k_run, i), world, config, hyper, state)

    return jax.lax.scan(body, state, jnp.arange(n_iterations))


@functools.lru_cache(maxsize=64)
def _batched(world, config: Config, n_iterations: int):
    return jax.jit(jax.vmap(lambda k, h: train(k, world, config, h, n_iterations)))


def train_batch(keys, world, config: Config = Config(), hyper: Hyper = Hyper(), n_iterations: int = 40):
    """`train` vmapped over keys [B] and a `Hyper` whose leaves are scalars (shared) or
    [B] arrays (one per run); jitted once per (world, config, n_iterations)."""
    b = keys.shape[0]
    hyper = Hyper(*(jnp.broadcast_to(jnp.asarray(x, jnp.float32), (b,)) for x in hyper))
    return _batched(world, config, n_iterations)(keys, hyper)


__all__ = [
    "Batch", "Config", "ESTIMATORS", "Hyper", "IterationStats", "LearnerState", "MSTEPS",
    "NO_TERMINATION_LOGIT", "Stats", "TabularOptionRL", "TabularWorld", "accumulate", "em_fit", "flat_policy", "greedy", "init",
    "iteration", "lspi", "lstdq", "lstdq_dense", "mix", "model_for", "q_learning", "q_never",
    "rl_weights", "sample_episodes", "tables", "tabular_mstep", "train", "train_batch",
]
