"""Tune specs: a TOML file (base scenario, gains and their boxes, objective, optimizer,
draws) -> a validated `TuneSpec` (the format: the `nwmr_jax.tuning` package docstring)."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

import jax

from .. import metrics as _metrics
from ..batching import metric_order
from ..config import RunConfig
from ..params import allowed_range, in_range, leaf
from ..plugins import load_plugin
from ..schemes import SCHEMES
from ..sim import make_rollout
from ..specs import (
    ConfigError,
    check_keys,
    check_value,
    fmt,
    number,
    read_toml,
    suggest,
    warn,
    with_settings,
)
from ..sweep_spec import SweepSpec, resolve
from ..sweep_spec import spec_from_table as sweep_spec_from_table

OPTIMIZERS = {
    "auto": "lbfgs where a gradient costs at most 1.25 n forward passes for n gains (the "
    "dearer of its flops and time ratios; then cmaes on what it leaves), else cmaes with the "
    "polish; `loop.choose`",
    "adam": "optax.adam(learning_rate)",
    "sgd": "optax.sgd(learning_rate, momentum) (momentum 0: plain gradient descent)",
    "rmsprop": "optax.rmsprop(learning_rate)",
    "cmaes": "CMA-ES (the cmaes library) in the same coordinates, a generation as one batch",
    "lbfgs": "L-BFGS (optax's direction) with a backtracking line search on the host",
}
GRADIENTS = {
    "auto": "forward up to 10 gains, else reverse",
    "forward": "forward mode, all gain tangents in one pass (memory flat in the horizon)",
    "reverse": "reverse mode over a checkpointed scan (memory flat in the horizon)",
}
# keys that mean something for some optimizers only (set for another: an error)
ONLY_FOR = {
    "population": ("cmaes", "auto"),
    "restarts": ("cmaes", "auto"),
    "polish": ("cmaes", "auto"),
    "sigma": ("cmaes", "lbfgs", "auto"),
    "learning_rate": ("adam", "sgd", "rmsprop"),
    "clip": ("adam", "sgd", "rmsprop"),
    "momentum": ("sgd",),
}
MAX_BATCH = 4096


# the default method follows the race (`nwmr bench --tune`, docs/tuning.md "The default"):
# no single method was within 0.1 % of the best everywhere (L-BFGS won on kanayama_pi,
# mfc_ipid and the 24-gain schedule, CMA-ES on gismc and fuzzy_ifo_smc_eso), and what
# separated them was the gradient's price against finite differences: "auto" chooses by it
DEFAULT_OPTIMIZER = "auto"


@dataclasses.dataclass(frozen=True)
class OptimizerSettings:
    """The [optimizer] table (besides `name` and `gradient`)."""

    learning_rate: float = leaf(
        0.05,
        "adam / sgd / rmsprop: step size in the unconstrained coordinates (log / logit "
        "of each gain)",
        gt=0,
        le=10,
    )
    steps: int = leaf(
        50,
        "history rows of the whole tune after the start, every phase together: CMA-ES "
        "generations, gradient steps, line-search trials (`nwmr tune --steps`)",
        ge=1,
        le=100000,
    )
    budget: float = leaf(
        0.0,
        "cost cap of the whole tune in forward-equivalents (a candidate's objective 1, a "
        "gradient its measured cost), polish and restarts included; 0: no cap but `steps`",
        ge=0,
        le=1e9,
    )
    seed: int = leaf(
        0,
        "seed of the search's random numbers (CMA-ES and its restarts), apart from the "
        "draws' seed: a re-seeded search has the same objective",
        ge=0,
        le=2**31 - 1,
    )
    gradient_cost: float = leaf(
        0.0,
        "forward-equivalents charged per value-and-gradient (0: measured on the run, the "
        "fastest of 5 interleaved CPU timings against the forward pass); fix it to make a "
        "budgeted tune reproducible",
        ge=0,
        le=10000,
    )
    clip: float = leaf(
        1.0,
        "adam / sgd / rmsprop: clip the gradient to this global norm before the update "
        "(0: no clipping)",
        ge=0,
    )
    momentum: float = leaf(0.0, "momentum of sgd (the other optimizers ignore it)", ge=0, lt=1)
    max_retries: int = leaf(
        8, "consecutive rejected (non-finite) steps or trials before a phase stops", ge=0, le=60
    )
    tol: float = leaf(
        1e-3,
        "a phase has converged when its best objective improved by less than this fraction "
        "over the last `window` steps (generations for cmaes: then it restarts or polishes); "
        "0: run to the caps",
        ge=0,
        lt=1,
    )
    window: int = leaf(10, "steps (generations) over which `tol` is judged", ge=1, le=10000)
    population: int = leaf(
        0, "cmaes candidates per generation (0: 4 + 3 ln(number of gains))", ge=0, le=4096
    )
    sigma: float = leaf(
        0.5,
        "cmaes: initial step size; lbfgs: length of the first trial step (both in the "
        "unconstrained coordinates)",
        gt=0,
        le=10,
    )
    restarts: int = leaf(
        0,
        "cmaes: IPOP restarts after a stall (from the start, the population doubled each "
        "time), while the budget allows",
        ge=0,
        le=20,
    )
    polish: float = leaf(
        0.2,
        "cmaes (and auto where it runs cmaes + polish): the share of the budget and of "
        "`steps` kept for the polish, L-BFGS from the "
        "best candidate in the coordinates of CMA-ES's final step size and covariance "
        "(0: no polish); it gets all that is left when CMA-ES converges earlier",
        ge=0,
        le=0.9,
    )


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """The numeric top-level keys of a tune spec."""

    n_draws: int = leaf(
        8, "random draws of the robust objective (with [[draw]])", ge=1, le=MAX_BATCH
    )
    seed: int = leaf(0, "seed of jax.random for the draws", ge=0, le=2**31 - 1)
    heldout_draws: int = leaf(
        256,
        "fresh draws (seed heldout_seed) that judge the tuned gains against the start, at "
        "the tune horizon and at the base scenario's horizon (0: no held-out check)",
        ge=0,
        le=MAX_BATCH,
    )
    heldout_seed: int = leaf(
        -1, "seed of the held-out draws (-1: seed + 1, another seed)", ge=-1, le=2**31 - 1
    )


SPEC_KEYS = {
    "base": "the base scenario file, relative to the spec file",
    "plugin": "plugin module(s) or .py file(s) (relative to the spec) registering the scheme, "
    "loaded before the spec is read, as `--plugin` does",
    "scheme": "the scheme whose gains are tuned (default: the base config's scheme)",
    "override": "a table merged into the base scenario (e.g. override.sim.horizon = 20)",
    "gain": "array of tuned gains ([[gain]]): key, optional low and high",
    "objective": "table of metric = weight: the objective is the weighted sum of draw means",
    "optimizer": "name (cmaes, lbfgs, adam, sgd, rmsprop), gradient and the [optimizer] keys "
    "(budget, steps, seed, restarts, polish, ...)",
    "draw": "array of draws ([[draw]]) in the sweep syntax: the robust objective's batch",
    **{f.name: f.metadata["doc"] for f in dataclasses.fields(TuneSettings)},
}
GAIN_KEYS = {
    "key": "dotted path of a gain, e.g. gains.kinematic.k_x",
    "low": "lower end of the tuning box (default: the key's lower bound)",
    "high": "upper end of the tuning box (default: the key's upper bound)",
}
OPTIMIZER_KEYS = {
    "name": "auto (the default: lbfgs where a value-and-gradient costs at most 1.25 n forward "
    "passes for n gains, the dearer of its flops and time ratios, then cmaes on what it "
    "leaves, else cmaes with the polish), "
    "lbfgs (L-BFGS with a line search), cmaes (CMA-ES, then the L-BFGS polish), adam, sgd or "
    "rmsprop",
    "gradient": "auto, forward or reverse (gradient methods and cmaes' polish)",
    **{f.name: f.metadata["doc"] for f in dataclasses.fields(OptimizerSettings)},
}


@dataclasses.dataclass(frozen=True)
class Gain:
    """One tuned gain: its key path, its box [lo, hi] (open ends flagged) and its start."""

    key: str
    lo: float
    hi: float
    lo_open: bool
    hi_open: bool
    start: float
    unit: str = ""

    @property
    def kind(self) -> str:
        lo, hi = math.isfinite(self.lo), math.isfinite(self.hi)
        return {
            (True, True): "sigmoid",
            (True, False): "log",
            (False, True): "log_upper",
            (False, False): "identity",
        }[(lo, hi)]

    def box(self) -> str:
        left = "(" if self.lo_open else "["
        right = ")" if self.hi_open else "]"
        return f"{left}{fmt(self.lo)}, {fmt(self.hi)}{right}"


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """A validated tune spec."""

    source: str
    table: dict
    base: str
    config: RunConfig  # the base scenario with the override (the tuned scheme)
    gains: tuple[Gain, ...]
    objective: dict[str, float]
    optimizer: str
    settings: OptimizerSettings
    sweep: SweepSpec  # the draws (none: the base scenario alone)
    gradient: str = "auto"  # optimizer.gradient
    heldout_draws: int = 256
    heldout_seed: int = 1
    base_config: RunConfig | None = None  # the base scenario without override.sim (held-out)
    first_replicate: int = 0  # the draws' first replicate index (objective.draw_indices)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(g.key for g in self.gains)

    @property
    def n_total(self) -> int:
        return self.sweep.n_total if self.sweep.draws else 1

    def with_overrides(self, **kw) -> TuneSpec:
        return dataclasses.replace(self, settings=dataclasses.replace(self.settings, **kw))


# --- reading and validating a spec ---------------------------------------------------------


def load_spec(path: str | Path, overrides: dict | None = None) -> TuneSpec:
    """Read and validate a tune spec; raise `ConfigError` (one line) on the first problem.
    `overrides` ({dotted key: value}, the command line's --set) are set in its table first."""
    table = read_toml(path)
    if overrides:
        table = with_settings(table, overrides, str(path))
    spec = spec_from_table(table, str(path), Path(path).parent)
    for message in spec.sweep.notes:  # what will silently do nothing, e.g. a late window
        warn(message)
    return spec


def _plugins(raw: Any, source: str, root: Path | str) -> None:
    """Load the spec's `plugin` modules or files (each registers schemes), once per process."""
    items = [raw] if isinstance(raw, str) else raw
    if not isinstance(items, list) or not all(isinstance(p, str) and p for p in items):
        raise ConfigError(
            f"{source}: plugin = {raw!r}: must be a module name or a .py file, or a list of them"
        )
    for p in items:
        is_file = p.endswith(".py")
        if not is_file and p in sys.modules:  # imported, and so registered, before
            continue
        try:
            load_plugin(Path(root) / p if is_file else p)
        except ConfigError as exc:
            why = str(exc).split(": ", 1)[-1]
            raise ConfigError(f"{source}: plugin = {p!r}: {why}") from None


def spec_from_table(table: dict, source: str, root: Path | str = ".") -> TuneSpec:
    check_keys(table, SPEC_KEYS, "", source)
    if "plugin" in table:
        _plugins(table["plugin"], source, root)
    scheme = table.get("scheme")
    if scheme is not None and (not isinstance(scheme, str) or scheme not in SCHEMES):
        raise ConfigError(
            f"{source}: scheme = {scheme!r}: unknown scheme{suggest(scheme, SCHEMES)}; "
            f"allowed: {', '.join(sorted(SCHEMES))}"
        )
    settings = {}
    for f in dataclasses.fields(TuneSettings):
        if f.name in table:
            settings[f.name] = check_value(table[f.name], f.default, f.metadata, f.name, source)
    draws = table.get("draw", [])
    # the sweep reader validates base, override, scheme config, draws and their cross-rules
    sweep_table = {k: table[k] for k in ("base", "override") if k in table}
    if scheme is not None:
        sweep_table["schemes"] = [scheme]
    if "draw" in table:
        sweep_table["draw"] = draws
    sweep_table["n_draws"] = settings.get("n_draws", TuneSettings.n_draws)
    sweep_table["seed"] = settings.get("seed", TuneSettings.seed)
    sweep = sweep_spec_from_table(sweep_table, source, root)
    if not sweep.draws and ("n_draws" in table or "seed" in table):
        raise ConfigError(
            f"{source}: n_draws / seed: only mean something with [[draw]] tables; without "
            "them the objective is the base scenario's"
        )
    if sweep.n_total > MAX_BATCH:
        raise ConfigError(
            f"{source}: n_draws: the draws (grid cells x n_draws = {sweep.n_total}) make a "
            f"batch above {MAX_BATCH}; robust tuning takes a small batch"
        )
    cfg = _every_metric(sweep.configs[sweep.schemes[0]])
    gains = _gains(table, cfg, sweep, source)
    objective = _objective(table.get("objective"), cfg, source)
    name, gradient, opt = _optimizer(table.get("optimizer", {}), source)
    seed = settings.get("seed", TuneSettings.seed)
    heldout_seed = settings.get("heldout_seed", -1)
    heldout_seed = (seed + 1) % 2**31 if heldout_seed < 0 else heldout_seed
    heldout = settings.get("heldout_draws", TuneSettings.heldout_draws)
    if sweep.draws and heldout and heldout_seed == seed:
        raise ConfigError(
            f"{source}: heldout_seed = {heldout_seed}: equals seed; the held-out draws need "
            "another seed than the training draws"
        )
    return TuneSpec(
        source,
        table,
        table["base"],
        cfg,
        gains,
        objective,
        name,
        opt,
        sweep,
        gradient,
        heldout if sweep.draws else 0,
        heldout_seed,
        _every_metric(_base_config(table, root, cfg, source)),
    )


def _every_metric(cfg: RunConfig) -> RunConfig:
    """`cfg` as its config file runs it, every metric group (the sweep reader compiles those
    its [plots] ask for; a tune compiles those its objective needs, `objective.rollout_spec`)."""
    return dataclasses.replace(cfg, spec=dataclasses.replace(cfg.spec, metrics=None))


def _base_config(table: dict, root, cfg: RunConfig, source: str) -> RunConfig:
    """The tuned scenario at the base scenario's own horizon, dt and substeps (override.sim
    dropped, every other override kept)."""
    sim = table.get("override", {}).get("sim")
    if not isinstance(sim, dict) or not ({"horizon", "dt", "substeps"} & set(sim)):
        return cfg
    base_sim = read_toml(Path(root) / table["base"]).get("sim", {})
    keep = {k: v for k, v in sim.items() if k not in ("horizon", "dt", "substeps")}
    keep.update({k: base_sim[k] for k in ("horizon", "dt", "substeps") if k in base_sim})
    over = {**table.get("override", {}), "sim": keep}
    sweep_table = {"base": table["base"], "override": over, "schemes": [cfg.spec.scheme]}
    return sweep_spec_from_table(sweep_table, source, root).configs[cfg.spec.scheme]


def _gains(table: dict, cfg: RunConfig, sweep: SweepSpec, source: str) -> tuple[Gain, ...]:
    raw = table.get("gain")
    if raw is None:
        raise ConfigError(
            f"{source}: gain: no gains to tune; add [[gain]] tables with key = "
            "'gains.<group>.<name>' (`nwmr keys` lists the scheme's gains)"
        )
    if not isinstance(raw, list) or not raw or not all(isinstance(g, dict) for g in raw):
        raise ConfigError(
            f"{source}: gain: must be a non-empty array of tables, written [[gain]]; got {raw!r}"
        )
    out, seen = [], set()
    drawn = set(sweep.keys)
    for i, g in enumerate(raw):
        path = f"gain.{i}"
        check_keys(g, GAIN_KEYS, path, source)
        key = g.get("key")
        if isinstance(key, str) and key.split(".")[0] != "gains":
            raise ConfigError(
                f"{source}: {path}.key = {key!r}: not a gain; only the scheme's gains "
                "(keys under gains.) can be tuned, the rest of the scenario is given"
            )
        meta = resolve(cfg.scenario, key, f"{path}.key", source)
        value = leaf_value(cfg.scenario, key)
        if not isinstance(value, float):
            raise ConfigError(
                f"{source}: {path}.key = {key!r}: is not a real-valued gain and cannot be tuned"
            )
        if key in seen:
            raise ConfigError(f"{source}: {path}.key = {key!r}: tuned twice")
        if key in drawn:
            raise ConfigError(f"{source}: {path}.key = {key!r}: is also drawn ([[draw]])")
        seen.add(key)
        out.append(_box(g, key, meta, value, path, source))
    return tuple(out)


def _box(g: dict, key: str, meta: dict, start: float, path: str, source: str) -> Gain:
    lo = meta["gt"] if meta.get("gt") is not None else meta.get("ge")
    hi = meta["lt"] if meta.get("lt") is not None else meta.get("le")
    lo = -math.inf if lo is None else float(lo)
    hi = math.inf if hi is None else float(hi)
    lo_open = meta.get("gt") is not None or math.isinf(lo)
    hi_open = meta.get("lt") is not None or math.isinf(hi)
    for end in ("low", "high"):
        if end not in g:
            continue
        v = number(g[end], f"{path}.{end}", source)
        if math.isinf(v) or not (in_range(v, meta) or v in (lo, hi)):
            raise ConfigError(
                f"{source}: {path}.{end} = {g[end]!r}: must be a finite number in the allowed "
                f"range of {key}, {allowed_range(meta)}"
            )
        if end == "low":
            lo, lo_open = v, v == lo and lo_open
        else:
            hi, hi_open = v, v == hi and hi_open
    if not lo < hi:
        raise ConfigError(
            f"{source}: {path}.low = {fmt(lo)}: must be below {path}.high = {fmt(hi)}"
        )
    gain = Gain(key, lo, hi, lo_open, hi_open, start, meta.get("unit", ""))
    if not lo < start < hi:
        where = "on" if start in (lo, hi) else "outside"
        raise ConfigError(
            f"{source}: {path}: {key} = {start!r} (its start, from the base config and override) "
            f"lies {where} the tuning range {gain.box()}; the {gain.kind} parametrization needs "
            f"a start strictly inside: set another start with override.{key}"
        )
    return gain


def leaf_value(scenario: Any, key: str) -> Any:
    node = scenario
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, tuple) else getattr(node, part)
    return node


def metric_names(cfg: RunConfig) -> list[str]:
    """The metrics a rollout of `cfg` returns (tracking, effort, and its estimates')."""
    out = jax.eval_shape(make_rollout(cfg.spec), cfg.scenario)[0]
    return metric_order(out)


def differentiable(name: str) -> bool:
    """Whether metric `name` is an integral of the run (a.e. differentiable in the gains)."""
    return _metrics.integral(name)


def _objective(raw: Any, cfg: RunConfig, source: str) -> dict[str, float]:
    if raw is None:
        raise ConfigError(
            f"{source}: objective: missing; add [objective] with metric = weight, e.g. "
            "pos_ise = 1.0"
        )
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(
            f"{source}: objective = {raw!r}: must be a non-empty table of metric = weight"
        )
    names = metric_names(cfg)
    ok = [n for n in names if differentiable(n)]
    out = {}
    for m, w in raw.items():
        if m not in names:
            raise ConfigError(
                f"{source}: objective.{m}: unknown metric{suggest(m, ok)} for scheme "
                f"{cfg.spec.scheme!r}; allowed: {', '.join(ok)}"
            )
        if not differentiable(m):
            why = (
                "a detection delay is piecewise constant in the gains"
                if m.endswith("_delay")
                else "a divergence flag is not a number to minimize"
                if m == "diverged"
                else "a maximum has a gradient at one sample only"
            )
            raise ConfigError(
                f"{source}: objective.{m}: not a differentiable metric ({why}); "
                f"allowed: {', '.join(ok)}"
            )
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 < w < math.inf:
            raise ConfigError(
                f"{source}: objective.{m} = {w!r}: a weight must be a number; allowed: > 0"
            )
        out[m] = float(w)
    return out


def _optimizer(raw: Any, source: str) -> tuple[str, str, OptimizerSettings]:
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: optimizer = {raw!r}: must be a table of keys")
    check_keys(raw, OPTIMIZER_KEYS, "optimizer", source)
    name = raw.get("name", DEFAULT_OPTIMIZER)
    if not isinstance(name, str) or name not in OPTIMIZERS:
        raise ConfigError(
            f"{source}: optimizer.name = {name!r}: unknown optimizer"
            f"{suggest(name, OPTIMIZERS)}; allowed: {', '.join(OPTIMIZERS)}"
        )
    gradient = raw.get("gradient", "auto")
    if not isinstance(gradient, str) or gradient not in GRADIENTS:
        raise ConfigError(
            f"{source}: optimizer.gradient = {gradient!r}: unknown gradient mode"
            f"{suggest(gradient, GRADIENTS)}; allowed: {', '.join(GRADIENTS)}"
        )
    for key, names in ONLY_FOR.items():
        if key in raw and name not in names:
            raise ConfigError(
                f"{source}: optimizer.{key}: only for name = "
                f"{' or '.join(repr(n) for n in names)} (name is {name!r})"
            )
    kwargs = {}
    for f in dataclasses.fields(OptimizerSettings):
        if f.name in raw:
            kwargs[f.name] = check_value(
                raw[f.name], f.default, f.metadata, f"optimizer.{f.name}", source
            )
    out = OptimizerSettings(**kwargs)
    if out.population == 1:
        raise ConfigError(
            f"{source}: optimizer.population = 1: out of range; allowed: 0 (default) or >= 2"
        )
    return name, gradient, out
