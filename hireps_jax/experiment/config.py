"""Experiment configs: TOML files validated with pydantic.

A config names a task, an algorithm with its static settings, the traced
hyperparameters (batched by sweeps) and optional named variants, each a table of
dotted overrides of the base config (e.g. ``"algorithm.name" = "reps"``). Every
error names the file, the field and the allowed values.

Overrides (the command line's ``--set``, ``--iterations``) change the base config: a
variant that sets a key itself keeps its own value (`warnings` says so), except the
run-wide keys of `RUN_WIDE` (``iterations``, ``seeds``, ``chunk``), which an override
sets for every variant.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path
from typing import Any, ClassVar, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_serializer, model_validator

ALGORITHMS = ("hireps", "reps", "cma_es", "xnes", "snes", "pibb", "bpg")
# keys of the run rather than of a variant: an override of one (`--iterations 5`) applies
# to every variant, replacing a variant's own value (see `set_dotted`)
RUN_WIDE = ("iterations", "seeds", "chunk")


class ConfigError(ValueError):
    """An invalid config; the message names each bad field and the fix."""


class _Strict(BaseModel):
    # strict: no coercion (`seeds = true` or `epsilon = "1"` are errors; ints pass as floats)
    model_config = ConfigDict(extra="forbid", strict=True)


class TaskConfig(BaseModel):
    """`name` picks a registered task; every other key is a task parameter
    (checked against the task's fields by the registry)."""

    model_config = ConfigDict(extra="allow", strict=True)
    name: str

    @property
    def params(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class _AddedWhenSet(_Strict):
    """Fields named in `ADDED` came after runs were saved: they default to None and are
    dumped only when set, so the identities of those runs (`sweep.identity`) still
    compare equal."""

    ADDED: ClassVar[tuple[str, ...]] = ()

    @model_serializer(mode="wrap")
    def _dump_set_additions(self, handler):
        d = handler(self)
        for key in self.ADDED:
            if d.get(key) is None:
                d.pop(key, None)
        return d


class AlgorithmConfig(_AddedWhenSet):
    name: Literal["hireps", "reps", "cma_es", "xnes", "snes", "pibb", "bpg", "bo-direct"] = "hireps"
    options: int = Field(1, ge=1, description="number of sub-policies O")
    entropy: Literal["relative", "absolute", "off"] = "relative"
    assignment: Literal["soft", "hard"] = "soft"
    reuse: int = Field(1, ge=1, description="keep samples of the last `reuse` iterations")
    prune_threshold: float = Field(1e-4, ge=0.0, lt=1.0)
    min_options: int = Field(1, ge=1)
    min_samples_per_option: int = Field(0, ge=0)
    cov_prior: float = Field(1.0, ge=0.0)
    cov_floor: float = Field(1e-8, ge=0.0)
    solver: Literal["optax", "lbfgsb", "newton"] = Field(
        "newton", description="dual minimiser: fixed-step Newton, optax L-BFGS, or jaxopt L-BFGS-B"
    )
    solver_maxiter: int = Field(200, ge=1)
    value_features: list[dict[str, Any]] = Field(default_factory=list)
    gating_features: list[dict[str, Any]] = Field(default_factory=lambda: [{"type": "constant"}])
    init_mean: list[float] | None = None
    policy_features: list[dict[str, Any]] | None = Field(
        None, description="sub-policy input features φ_P(s); default: the raw state"
    )
    gating: Literal["learned", "kmeans"] = Field(
        "learned", description="kmeans: constant nearest-centroid gating (Fig 2.17)"
    )
    kmeans_points: int = Field(1000, ge=1, description="states uniform in the box for K-means")
    kmeans_box: list[float] | None = Field(
        None, description="K-means box ±kmeans_box per state dim; default: the task's state box"
    )
    value_l2: float | None = Field(
        None, ge=0.0, description="ridge on θ; default 0 (episodic) or 1e-3 (sequencing, infinite)"
    )
    shared_options: bool = Field(False, description="sequencing: sub-policies shared by all stages")
    final_stage: bool = Field(True, description="sequencing: r_{K+1} as its own dual stage (A.26)")
    reset_probability: float = Field(0.02, gt=0.0, le=1.0, description="infinite: ρ per decision")
    max_steps: int = Field(150, ge=1, description="infinite, options: decisions per rollout array")
    em_iterations: int | None = Field(
        None, ge=1, description="options: Baum-Welch steps per policy update; default 5 (3 on a tabular world)"
    )
    fit_executed: bool | None = Field(
        None, description="options: EM fits the executed (clipped) actions, not the sampled ones; default false"
    )
    estimator: Literal["lspi", "q-learning"] | None = Field(
        None, description="options on a tabular world: Q for the RL weights by LSPI (default) or Q-learning"
    )
    learn_terminations: bool | None = Field(
        None, description="options on a tabular world: false fixes β ≡ 1 (Fig 3.6b); default true"
    )

    ADDED = ("em_iterations", "fit_executed", "estimator", "learn_terminations")


class Hyperparameters(_AddedWhenSet):
    """Traced, vmappable numbers. Which ones an algorithm reads: see `hireps tasks`."""

    epsilon: float = Field(1.0, gt=0.0, description="KL bound ε")
    kappa: float = Field(0.9, gt=0.0, description="entropy bound κ (relative) or κ̃; inf = off")
    init_std: float = Field(1.0, gt=0.0, description="initial exploration std")
    init_mean_std: float = Field(0.0, ge=0.0, description="std of initial option means, Σ_μ")
    h: float = Field(10.0, gt=0.0, description="PI^BB eliteness")
    min_var: float = Field(1e-6, gt=0.0, description="PI^BB covariance floor")
    # options on a tabular world (`hireps_jax.options.tabular_rl.Hyper`; unset: its defaults)
    alpha: float | None = Field(None, gt=0.0, le=1.0, description="policy learning rate α (§3.5.2: 0.1)")
    eta: float | None = Field(None, gt=0.0, description="temperature η of the weights exp((Q - V)/η)")
    gamma: float | None = Field(None, gt=0.0, lt=1.0, description="discount of LSPI and Q-learning")
    q_step: float | None = Field(None, gt=0.0, le=1.0, description="Q-learning step size")
    ridge: float | None = Field(None, gt=0.0, description="LSTDQ ridge")
    termination_prior: float | None = Field(None, gt=0.0, lt=1.0, description="initial β_o(s) (Fig 3.6a)")
    init_scale: float | None = Field(None, ge=0.0, description="sd of the initial sub-policy logits")
    pseudo_count: float | None = Field(None, gt=0.0, description="Dirichlet/Beta prior of the M-step")
    q_init: float | None = Field(None, description="initial Q and LSTDQ ridge target")

    ADDED = ("alpha", "eta", "gamma", "q_step", "ridge", "termination_prior", "init_scale",
             "pseudo_count", "q_init")


class ArlConfig(_AddedWhenSet):
    """Active reward learning (setting = "arl", chapter 4): the reward learner."""

    ADDED = ("reward", "demonstrations", "irl_samples", "irl_l2", "gp_solver")

    reward: Literal["ratings", "maxent-irl"] | None = Field(
        None, description="ratings (default): a GP on the rater's ratings; maxent-irl: MaxEnt IRL from "
        "`demonstrations` imperfect demonstrations (Table 4.2), no rater")
    demonstrations: int | None = Field(None, ge=1, description="maxent-irl: demonstrations (default 10)")
    irl_samples: int | None = Field(None, ge=2, description="maxent-irl: reference trajectories of the "
                                    "partition function, explored around the demonstrations (default 10000)")
    irl_l2: float | None = Field(None, ge=0.0, description="maxent-irl: ridge on the reward weights "
                                 "(default 0.001)")
    acquisition: Literal["pi", "ei", "ucb", "hedge", "epd"] = Field(
        "epd", description="generic acquisition function with the rules of §4.3.1, or EPD (§4.4)")
    lam: float = Field(1.1, ge=0.0, description="generic AFs: query only if σ/√β > λ")
    xi: float = Field(0.01, description="PI / EI: ξ added to the incumbent")
    sparse: bool = Field(True, description="generic AFs: stop when the maximiser is already rated")
    epd_kappa: float = Field(0.02, ge=0.0, description="EPD: query if EPD ≥ κ (eq. 4.4)")
    epd_mode: Literal["sigma", "ucb", "lcb", "draws"] = "sigma"
    epd_draws: int = Field(10, ge=1)
    noise_correction: bool = Field(True, description="EPD: spread σ - √β (§4.4.1)")
    history: int | None = Field(None, ge=1, description="candidates kept; default: all outcomes")
    max_queries: int = Field(20, ge=1, description="ratings per iteration at most")
    capacity: int = Field(150, ge=1, description="ratings the GP holds (every fit step factorises all)")
    rater_sd: float = Field(20.0, ge=0.0, description="programmed expert's noise sd (§4.6.1)")
    ard: bool = Field(False, description="one GP length scale per outcome dimension")
    restarts: int | None = Field(None, ge=1, description="GP fit restarts (the first from the last fit); "
                                 "default 20 ARD, 5 isotropic")
    gp_mean: Literal["constant", "centred", "zero"] = "constant"
    gp_solver: Literal["lbfgs", "newton"] | None = Field(
        None, description="GP hyperparameter solver: lbfgs (default; optax L-BFGS, 30 steps) or newton "
        "(damped Newton on the analytic Hessian, 10 steps: the same optima, ~45x faster)")
    fit_window: int = Field(50, ge=2, description="the GP hyperparameters are fitted to the latest ratings")
    min_ratings: int = Field(5, ge=2, description="ratings before the first hyperparameter fit (fewer "
                             "make an ill-conditioned likelihood)")
    rater: Literal["programmed", "person"] = Field(
        "programmed", description="programmed: true reward + N(0, rater_sd²); person: the web page of "
        "`hireps rate CONFIG` (one seed)")
    rating_low: float = Field(0.0, description="person: the bottom of the rating slider")
    rating_high: float = Field(1000.0, description="person: the top of the rating slider")
    rater_timeout_s: float = Field(600.0, gt=0.0, description="person: seconds to wait for a rating "
                                   "before the run stops (checkpointed; rerun to resume)")

    @model_validator(mode="after")
    def _scale(self):
        irl = [k for k in ("demonstrations", "irl_samples", "irl_l2") if getattr(self, k) is not None]
        if irl and self.reward != "maxent-irl":
            raise ValueError(f"arl.{', arl.'.join(irl)}: read only by arl.reward = \"maxent-irl\"; "
                             "set it or remove them")
        if self.reward == "maxent-irl" and self.rater != "programmed":
            raise ValueError("arl.reward = \"maxent-irl\" learns from demonstrations, not a rater: "
                             "remove arl.rater")
        if not self.rating_low < self.rating_high:
            raise ValueError(f"arl.rating_low ({self.rating_low}) must be below arl.rating_high "
                             f"({self.rating_high})")
        return self


class ExperimentConfig(_AddedWhenSet):
    ADDED = ("arl",)

    name: str
    description: str = ""
    setting: Literal["episodic", "sequencing", "infinite", "options", "arl"] = Field(
        "episodic",
        description="episodic (Table 2.1), sequencing (2.2), infinite horizon (2.3), "
        "RL with options learned by weighted EM (§3.3.2) or active reward learning (Table 4.1)",
    )
    seeds: int = Field(10, ge=1)
    iterations: int = Field(50, ge=1)
    samples_per_iteration: int = Field(10, ge=1)
    chunk: int = Field(10, ge=1, description="iterations per compiled chunk (progress, checkpoint)")
    eval_contexts: int = Field(10, ge=1)
    task: TaskConfig
    algorithm: AlgorithmConfig = Field(default_factory=AlgorithmConfig)
    hyperparameters: Hyperparameters = Field(default_factory=Hyperparameters)
    variants: dict[str, dict[str, Any]] = Field(default_factory=dict)
    arl: ArlConfig | None = None
    # not part of the config's values (dumps, identities): the overrides `validate` applied,
    # and on a variant (and its planned points) those of its parent's overrides that the
    # variant's own value replaced, {key: (override, the variant's value)} (`warnings`)
    _overrides: dict[str, Any] = PrivateAttr(default_factory=dict)
    _kept: dict[str, tuple[Any, Any]] = PrivateAttr(default_factory=dict)

    def static_key(self) -> str:
        """Everything that fixes shapes or code paths (i.e. all but hyperparameters)."""
        d = self.model_dump(exclude={"hyperparameters", "variants", "name", "description"})
        return repr(d)


def read_text(path: str | Path) -> str:
    """The text of a config file, or a ConfigError saying why it cannot be read."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: no such config file")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder; give a TOML config file, e.g. configs/puddle.toml")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{path}: not UTF-8 text (byte {err.start}: {err.object[err.start:err.start + 1]!r}); "
            "save the config as UTF-8"
        ) from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from None


def read(path: str | Path) -> dict:
    """The raw (unvalidated) table of a TOML config file, or a ConfigError saying why not."""
    try:
        return tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: malformed TOML: {err}") from None


def load(path: str | Path, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    """Read and validate a TOML config; `overrides` are dotted keys → values."""
    return validate(read(path), overrides, source=str(path))


def warnings(points: dict[str, ExperimentConfig]) -> list[str]:
    """Settings of the planned points (label → resolved config) that are valid but
    probably not what was meant."""
    out = []
    kept: dict[str, list[str]] = {}
    for label, pcfg in points.items():
        for key, (value, own) in pcfg._kept.items():
            kept.setdefault(f"{key} = {_show(value)}", []).append(f"{label!r} ({_show(own)})")
    for override, where in kept.items():
        out.append(
            f"the override {override} does not reach point{'s' if len(where) > 1 else ''} "
            f"{', '.join(where)}: a variant that sets a key itself keeps its own value (only "
            f"{', '.join(RUN_WIDE)} are set for every variant); edit the variant in the config "
            "to change it"
        )
    for label, pcfg in points.items():
        kappa = pcfg.hyperparameters.kappa
        if pcfg.algorithm.entropy == "relative" and pcfg.algorithm.name == "hireps" and 1 < kappa < math.inf:
            where = f" (point {label!r})" if len(points) > 1 else ""
            out.append(
                f"hyperparameters.kappa = {kappa:g}{where} with algorithm.entropy = \"relative\": "
                "κ̃ = κ E[H(p(o|s,a))] (eq. 2.10) then lets the responsibility entropy grow past its "
                "current value, so the bound binds only if an update would raise it and never "
                "separates the options; use κ < 1 (e.g. 0.9), or kappa = inf to switch it off"
            )
    return out


def validate(raw: dict, overrides: dict[str, Any] | None = None, source="config") -> ExperimentConfig:
    raw = copy.deepcopy(raw)
    for key, value in (overrides or {}).items():
        set_dotted(raw, key, value, source)
    try:
        cfg = ExperimentConfig.model_validate(raw)
    except pydantic.ValidationError as err:
        raise ConfigError(_format(err, source)) from None
    _check_semantics(cfg, source)
    cfg._overrides = dict(overrides or {})
    return cfg


def variants(cfg: ExperimentConfig, source="config") -> dict[str, ExperimentConfig]:
    """The named variants of a config (or {name: cfg} when it has none). A variant that
    sets a key the config was overridden in keeps its own value (but not of a RUN_WIDE
    key: `set_dotted` replaced those); its `_kept` says which."""
    if not cfg.variants:
        return {cfg.name: cfg}
    base = cfg.model_dump(exclude={"variants"})
    out = {}
    for label, overrides in cfg.variants.items():
        vcfg = validate(base, overrides, source=f"{source} [variants.{label}]")
        own = vcfg.model_dump()
        vcfg._kept = {key: (value, get_dotted(own, key)) for key, value in cfg._overrides.items()
                      if key not in RUN_WIDE and _sets(overrides, key) and get_dotted(own, key) != value}
        out[label] = vcfg
    return out


def _sets(table: dict, key: str) -> bool:
    """Whether a variant's table of dotted overrides sets `key` (or a table above or below it)."""
    return any(k == key or k.startswith(key + ".") or key.startswith(k + ".") for k in table)


MISSING = object()


def get_dotted(raw: dict, key: str, default: Any = MISSING) -> Any:
    node = raw
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return default
        node = node[part]
    return node


def _show(value: Any) -> str:
    return "MISSING" if value is MISSING else repr(value) if isinstance(value, str) else str(value)


# how a label states a value, "κ=0.9": a symbol → the keys it may stand for (several: it is
# read as the one whose value it states, and left alone when it states none of them); a
# key's own dotted name and its last part (where unique) work too (`relabel`)
SYMBOLS = {
    "κ̃": ("hyperparameters.kappa",),
    "κ": ("hyperparameters.kappa", "arl.epd_kappa"),
    "ε": ("hyperparameters.epsilon",),
    "λ": ("arl.lam",),
    "ξ": ("arl.xi",),
    "α": ("hyperparameters.alpha",),
    "η": ("hyperparameters.eta",),
    "γ": ("hyperparameters.gamma",),
}
_NUMBER = r"∞|[-+]?(?:inf|\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|\.\d+)"


def _label_names() -> dict[str, tuple[str, ...]]:
    """SYMBOLS plus every numeric setting by its dotted key and (where no other section has
    it) its last part; not `seeds`, which the command line gives beside the config."""
    sections = {"": ExperimentConfig, "algorithm.": AlgorithmConfig,
                "hyperparameters.": Hyperparameters, "arl.": ArlConfig}
    keys = [prefix + name for prefix, model in sections.items() for name, field in model.model_fields.items()
            if name != "seeds" and re.search(r"\b(int|float)\b", str(field.annotation))
            and "bool" not in str(field.annotation)]
    last = {}
    for key in keys:
        last.setdefault(key.split(".")[-1], []).append(key)
    names = dict(SYMBOLS)
    names.update({key: (key,) for key in keys})
    names.update({name: tuple(ks) for name, ks in last.items() if len(ks) == 1 and name not in names})
    return names


_LABEL_NAMES: dict[str, tuple[str, ...]] = {}


def _states(token: str, actual: float) -> bool:
    """Whether the number `token` of a label is `actual`, to the digits it shows."""
    if token.lstrip("+-") in ("∞", "inf"):
        return actual == (-math.inf if token.startswith("-") else math.inf)
    stated = float(token)
    if not math.isfinite(actual):
        return False
    mantissa = re.split("[eE]", token)[0]
    digits = len(mantissa.split(".")[1]) if "." in mantissa else 0
    scale = 10.0 ** int(re.split("[eE]", token)[1]) if re.search("[eE]", token) else 1.0
    return abs(actual - stated) <= 0.5 * 10.0 ** -digits * scale + 1e-12 * abs(stated)


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def relabel(label: str, cfg: ExperimentConfig) -> str:
    """`label` with every value it states (`κ=0.9`, `λ = 1.1`, `epsilon=0.5`: a symbol of
    SYMBOLS or a setting's name, "=", a number) that `cfg` does not have replaced by the
    one it has, so that a variant named by the base config's κ = 0.9 and run with
    `--set hyperparameters.kappa=1.5` is called κ=1.5; a label that states the right
    values (or no values) comes back unchanged."""
    if "=" not in label:
        return label
    if not _LABEL_NAMES:
        _LABEL_NAMES.update(_label_names())
    dump = cfg.model_dump(exclude={"variants"})
    names = "|".join(re.escape(n) for n in sorted(_LABEL_NAMES, key=len, reverse=True))
    pattern = re.compile(rf"(?<![\w.])({names})(\s*=\s*)({_NUMBER})(?![\w.])")

    def fix(m: re.Match) -> str:
        name, eq, token = m.groups()
        values = [v for v in (_number(get_dotted(dump, k, None)) for k in _LABEL_NAMES[name]) if v is not None]
        if not values or any(_states(token, v) for v in values) or len(values) > 1:
            return m.group(0)
        (value,) = values
        if math.isinf(value):
            shown = ("-" if value < 0 else "") + ("∞" if "∞" in token else "inf")
        else:
            shown = f"{value:g}"
            if "." in token and not re.search("[.e]", shown):  # 2.0 where the label wrote 1.1
                shown += ".0"
        return f"{name}{eq}{shown}"

    return pattern.sub(fix, label)


def set_dotted(raw: dict, key: str, value: Any, source="config") -> None:
    """Set the dotted `key` of a raw config to `value`. A run-wide key (RUN_WIDE) set at the
    top of a config with variants replaces the variants' own values of it as well: after
    `--iterations 5` every variant runs 5 iterations, and the config written to the run
    folder says so."""
    if key in RUN_WIDE and isinstance(raw.get("variants"), dict):
        for table in raw["variants"].values():
            if isinstance(table, dict) and key in table:
                table[key] = value
    parts = key.split(".")
    node = raw
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: cannot set {key!r}: {part!r} is not a table")
        node = child
    node[parts[-1]] = value


def parse_values(text: str) -> list[Any]:
    """A command-line list of values "V1,V2,..." (TOML values; commas inside
    brackets or quotes belong to a value: "[0, 1],[1, 0]" is two lists)."""
    try:
        return tomllib.loads(f"v = [{text}]")["v"]
    except tomllib.TOMLDecodeError:
        return [parse_value(v.strip()) for v in text.split(",")]


def parse_value(text: str) -> Any:
    """A command-line value as TOML (numbers, inf, booleans, strings, lists)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _format(err: pydantic.ValidationError, source: str) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "<root>"
        if e["type"] == "extra_forbidden":
            msg = "unknown key; remove it or check its spelling"
        else:
            msg = e["msg"]
        got = "" if e["type"] == "missing" else f" (got {e.get('input')!r})"
        lines.append(f"{source}: {loc}: {msg}{got}")
    return "\n".join(lines)


def _check_semantics(cfg: ExperimentConfig, source: str) -> None:
    from hireps_jax import registry

    try:
        task = registry.make(cfg.task.name, **cfg.task.params)
    except registry.UnknownTaskError as err:
        raise ConfigError(f"{source}: task.name: {err.args[0]}") from None
    except registry.TaskParamError as err:
        raise ConfigError(f"{source}: task: {err}") from None
    a = cfg.algorithm
    problems = []
    from hireps_jax.step_task import StepTask

    from hireps_jax.options.tabular_rl import TabularWorld

    if isinstance(task, TabularWorld):
        return _check_tabular(cfg, source)
    tabular = [f"algorithm.{k}" for k in ("estimator", "learn_terminations") if getattr(a, k) is not None]
    tabular += [f"hyperparameters.{k}" for k in Hyperparameters.ADDED
                if getattr(cfg.hyperparameters, k) is not None]
    if tabular:
        problems.append(f"{', '.join(tabular)}: read only by setting = \"options\" on a tabular "
                        f"task (e.g. gridworld); task {cfg.task.name!r} is not one, remove them")
    step_based = isinstance(task, StepTask)
    if (cfg.arl is not None) != (cfg.setting == "arl"):
        problems.append("an [arl] table goes with setting = \"arl\" (and only there); add or remove it"
                        if cfg.arl is not None else "setting = \"arl\" needs an [arl] table")
    if cfg.setting == "arl":
        if not hasattr(task, "outcome_reward"):
            problems.append(f"setting = \"arl\" needs a task with outcomes (outcome, outcome_reward); "
                            f"task {cfg.task.name!r} has none (e.g. fivelink)")
        if a.reuse != 1:
            problems.append("setting = \"arl\" needs algorithm.reuse = 1: the rewards of reused "
                            "samples would need their outcomes re-rated by the GP")
        if cfg.arl is not None and cfg.arl.reward == "maxent-irl":
            if not hasattr(task, "demonstration_target"):
                problems.append(f"arl.reward = \"maxent-irl\" needs a task that can be demonstrated "
                                f"(demonstration_target); task {cfg.task.name!r} cannot (e.g. viapoint-dmp)")
            if a.name == "bo-direct":
                problems.append("arl.reward = \"maxent-irl\" needs a policy learner, not \"bo-direct\"")
    if cfg.setting == "episodic" and step_based:
        problems.append(
            f"task {cfg.task.name!r} is a step task; set setting = \"sequencing\", \"infinite\" "
            "or \"options\""
        )
    for key in ("em_iterations", "fit_executed"):
        if getattr(a, key) is not None and cfg.setting != "options":
            problems.append(f"algorithm.{key} is read only by setting = \"options\"; remove it")
    if cfg.setting not in ("episodic", "arl") and not step_based:
        problems.append(f"task {cfg.task.name!r} is episodic; setting must be \"episodic\"")
    if cfg.setting == "arl" and a.name == "bo-direct":
        if cfg.arl is not None and cfg.arl.acquisition == "epd":
            problems.append("algorithm.name = \"bo-direct\" has no policy learner whose weights EPD could "
                            "compare; set arl.acquisition to pi, ei, ucb or hedge")
        if cfg.arl is not None and cfg.arl.rater != "programmed":
            problems.append("algorithm.name = \"bo-direct\" runs with the programmed expert only "
                            "(arl.rater = \"programmed\")")
    elif cfg.setting == "arl" and a.name == "bpg":
        if cfg.arl is not None and cfg.arl.acquisition == "epd":
            problems.append("algorithm.name = \"bpg\" produces no sample weights for EPD to compare; set "
                            "arl.acquisition to pi, ei, ucb or hedge")
    elif cfg.setting != "episodic" and a.name not in ("hireps", "reps"):
        problems.append(f"setting = {cfg.setting!r} needs algorithm.name = \"hireps\" or \"reps\""
                        + (" (or \"bo-direct\", \"bpg\")" if cfg.setting == "arl" else ""))
    elif a.name == "bo-direct":
        problems.append("algorithm.name = \"bo-direct\" is the active-reward-learning baseline: it needs "
                        "setting = \"arl\" and an [arl] table")
    if cfg.setting == "infinite" and a.min_samples_per_option:
        problems.append("algorithm.min_samples_per_option must be 0 for setting = \"infinite\"")
    if a.min_options > a.options:
        problems.append(f"algorithm.min_options = {a.min_options} exceeds algorithm.options = {a.options}")
    need = a.min_samples_per_option * a.options
    if need > cfg.samples_per_iteration:
        problems.append(
            f"samples_per_iteration = {cfg.samples_per_iteration} is fewer than "
            f"algorithm.min_samples_per_option × algorithm.options = {need}"
        )
    if a.gating == "kmeans" and a.name != "hireps":
        problems.append("algorithm.gating = \"kmeans\" needs algorithm.name = \"hireps\"")
    dim = getattr(task, "state_dim", getattr(task, "context_dim", 0))
    if a.kmeans_box is not None and len(a.kmeans_box) != dim:
        problems.append(f"algorithm.kmeans_box has {len(a.kmeans_box)} entries; the state has {dim}")
    if a.init_mean is not None and len(a.init_mean) != task.action_dim:
        problems.append(
            f"algorithm.init_mean has {len(a.init_mean)} entries; task {cfg.task.name!r} "
            f"has action_dim = {task.action_dim}"
        )
    if a.name in ("reps", "cma_es", "xnes", "snes", "pibb", "bpg") and a.options != 1:
        problems.append(f"algorithm.options must be 1 for algorithm.name = {a.name!r}")
    if a.name in ("cma_es", "xnes", "snes", "pibb", "bpg") and getattr(task, "context_dim", 0) > 0:
        problems.append(
            f"algorithm.name = {a.name!r} learns no context-dependent policy; task "
            f"{cfg.task.name!r} has context_dim = {task.context_dim}"
        )
    if math.isinf(cfg.hyperparameters.epsilon):
        problems.append("hyperparameters.epsilon must be finite")
    if problems:
        raise ConfigError("\n".join(f"{source}: {p}" for p in problems))


def _check_tabular(cfg: ExperimentConfig, source: str) -> None:
    """A tabular task (§3.5.2): only setting = "options" reads it; the continuous-action
    settings of the algorithm do not apply."""
    a, problems = cfg.algorithm, []
    if cfg.setting != "options":
        problems.append(f"task {cfg.task.name!r} is a tabular world; set setting = \"options\"")
    if a.name not in ("hireps", "reps"):
        problems.append("a tabular world needs algorithm.name = \"hireps\" (options) or \"reps\" (1 option)")
    if a.name == "reps" and a.options != 1:
        problems.append("algorithm.options must be 1 for algorithm.name = \"reps\"")
    ignored = {"init_mean": None, "policy_features": None, "value_features": [],
               "gating": "learned", "reuse": 1, "fit_executed": None}
    set_ = [f"algorithm.{k}" for k, default in ignored.items() if getattr(a, k) != default]
    if set_:
        problems.append(f"{', '.join(set_)}: not read on a tabular world (tabular activation and "
                        "terminations, state-independent multinomial sub-policies); remove "
                        f"{'it' if len(set_) == 1 else 'them'}")
    if problems:
        raise ConfigError("\n".join(f"{source}: {p}" for p in problems))
