"""Gain tuning by autodiff through the jitted closed loop, with optax (`nwmr tune`).

A tune spec (`tunes/*.toml`) names a base scenario, the gains to tune by their dotted key
paths ("gains.kinematic.k_x", "gains.inner.kp_v"), an objective and the optimizer:

    base = "../configs/figure8_faults.toml"    # relative to the spec, like a sweep's base
    scheme = "kanayama_pi"                     # default: the base config's scheme
    n_draws = 8                                # robust tuning: the mean over these draws
    seed = 0
    [override]                                 # merged into the base scenario
    sim.horizon = 20.0
    [[gain]]
    key = "gains.kinematic.k_x"
    high = 20.0                                # optional tuning box inside the key's range
    [objective]                                # weighted sum of differentiable metrics
    pos_ise = 1.0
    effort = 1e-5
    [optimizer]
    name = "adam"
    learning_rate = 0.05
    steps = 50
    clip = 1.0
    [[draw]]                                   # the sweep draw syntax (montecarlo.py)
    key = "initial.dy"
    dist = "uniform"
    low = -0.3
    high = 0.3

The objective is J(gains) = sum_m w_m mean_d m_d over the draws d (the base scenario alone
when there are no draws). Draws are validated and sampled by `montecarlo` (its spec reader
builds the configs, checks supports against key ranges and the config cross-rules, and its
`DrawTable` gives the common random numbers keyed by (seed, replicate, key)), so a tune spec's
draws are exactly the first `n_draws` draws of a sweep with the same seed and draws. Only
integral metrics are accepted (*_ise, *_iae, *_mse, *_mae, *_rmse, effort, *_est_rms): a
maximum (*_max, *_est_peak) has a gradient at one sample only and a detection delay is
piecewise constant in the gains, so they are rejected when the spec is read.

Parametrization: the optimizer moves z in R^n, gain i is x_i = T_i(z_i), one of
    lower bound lo only (gt or ge, e.g. gt = 0):  x = lo + exp(z)          (log)
    upper bound hi only:                           x = hi - exp(z)
    both bounds:                                   x = lo + (hi - lo) sigmoid(z)   (scaled sigmoid)
    no bound:                                      x = z
where [lo, hi] is the key's allowed range (params.leaf) narrowed by the gain's optional
`low` / `high`. The result is clipped to the closed interval the range allows (an open end
moved inwards by one normal-float step), so every value, also at z = +-1e4, is a valid config
value; a start on a bound (log or logit infinite) is rejected. A learning rate is thus a step
in log-gain (0.05: about 5 % per step for a one-sided gain).

The loop: `jit(value_and_grad(J))` of the batched objective in physical gains is compiled
once (the batch axis sharded over the local devices, padded to a multiple of their number
and masked; `nwmr tune` asks for one CPU device unless --devices says more, since a small
batch's reverse pass is bound by the per-step cost, not by the batch width); the chain rule
through T and the optax update are a second, tiny jitted function. A draw that diverges
makes J non-finite; such a step (or one with a non-finite gradient) is rejected: the
accepted gains and the optimizer state stay as they were, the trial point moves halfway back
to the accepted gains, and it is reported. Tuning stops after `optimizer.max_retries`
consecutive rejections. The tuned gains are those of the lowest objective evaluated (the
last update's point is evaluated too).
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import config as _cfg
from . import montecarlo as mc
from .config import ConfigError, RunConfig
from .params import allowed_range, in_range, leaf
from .schemes import SCHEMES
from .sim import float_dtype, make_rollout

OPTIMIZERS = {
    "adam": "optax.adam(learning_rate)",
    "sgd": "optax.sgd(learning_rate, momentum) (momentum 0: plain gradient descent)",
    "rmsprop": "optax.rmsprop(learning_rate)",
}
INTEGRAL_SUFFIXES = ("_ise", "_iae", "_mse", "_mae", "_rmse", "_est_rms")
MAX_BATCH = 4096


@dataclasses.dataclass(frozen=True)
class OptimizerSettings:
    """The [optimizer] table (besides `name`)."""

    learning_rate: float = leaf(
        0.05, "step size in the unconstrained coordinates (log / logit of each gain)", gt=0, le=10
    )
    steps: int = leaf(
        50, "optimizer updates (the objective is evaluated steps + 1 times)", ge=1, le=100000
    )
    clip: float = leaf(
        1.0, "clip the gradient to this global norm before the update (0: no clipping)", ge=0
    )
    momentum: float = leaf(0.0, "momentum of sgd (the other optimizers ignore it)", ge=0, lt=1)
    max_retries: int = leaf(
        8, "consecutive rejected (non-finite) steps before tuning stops", ge=0, le=60
    )


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """The numeric top-level keys of a tune spec."""

    n_draws: int = leaf(
        8, "random draws of the robust objective (with [[draw]])", ge=1, le=MAX_BATCH
    )
    seed: int = leaf(0, "seed of jax.random for the draws", ge=0, le=2**31 - 1)


SPEC_KEYS = {
    "base": "the base scenario file, relative to the spec file",
    "scheme": "the scheme whose gains are tuned (default: the base config's scheme)",
    "override": "a table merged into the base scenario (e.g. override.sim.horizon = 20)",
    "gain": "array of tuned gains ([[gain]]): key, optional low and high",
    "objective": "table of metric = weight: the objective is the weighted sum of draw means",
    "optimizer": "name (adam, sgd, rmsprop), learning_rate, steps, clip, momentum, max_retries",
    "draw": "array of draws ([[draw]]) in the sweep syntax: the robust objective's batch",
    **{f.name: f.metadata["doc"] for f in dataclasses.fields(TuneSettings)},
}
GAIN_KEYS = {
    "key": "dotted path of a gain, e.g. gains.kinematic.k_x",
    "low": "lower end of the tuning box (default: the key's lower bound)",
    "high": "upper end of the tuning box (default: the key's upper bound)",
}
OPTIMIZER_KEYS = {
    "name": "adam, sgd or rmsprop",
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
        return f"{left}{_g(self.lo)}, {_g(self.hi)}{right}"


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
    sweep: mc.SweepSpec  # the draws (none: the base scenario alone)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(g.key for g in self.gains)

    @property
    def n_total(self) -> int:
        return self.sweep.n_total if self.sweep.draws else 1

    def with_overrides(self, **kw) -> TuneSpec:
        return dataclasses.replace(self, settings=dataclasses.replace(self.settings, **kw))


# --- reading and validating a spec ---------------------------------------------------------


def load_spec(path: str | Path) -> TuneSpec:
    """Read and validate a tune spec; raise `ConfigError` (one line) on the first problem."""
    return spec_from_table(_cfg.read_toml(path), str(path), Path(path).parent)


def spec_from_table(table: dict, source: str, root: Path | str = ".") -> TuneSpec:
    _cfg._check_keys(table, SPEC_KEYS, "", source)
    scheme = table.get("scheme")
    if scheme is not None and (not isinstance(scheme, str) or scheme not in SCHEMES):
        raise ConfigError(
            f"{source}: scheme = {scheme!r}: unknown scheme{_cfg._suggest(scheme, SCHEMES)}; "
            f"allowed: {', '.join(sorted(SCHEMES))}"
        )
    settings = {}
    for f in dataclasses.fields(TuneSettings):
        if f.name in table:
            settings[f.name] = _cfg._value(table[f.name], f.default, f.metadata, f.name, source)
    draws = table.get("draw", [])
    # the sweep reader validates base, override, scheme config, draws and their cross-rules
    sweep_table = {k: table[k] for k in ("base", "override") if k in table}
    if scheme is not None:
        sweep_table["schemes"] = [scheme]
    if "draw" in table:
        sweep_table["draw"] = draws
    sweep_table["n_draws"] = settings.get("n_draws", TuneSettings.n_draws)
    sweep_table["seed"] = settings.get("seed", TuneSettings.seed)
    sweep = mc.spec_from_table(sweep_table, source, root)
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
    cfg = sweep.configs[sweep.schemes[0]]
    gains = _gains(table, cfg, sweep, source)
    objective = _objective(table.get("objective"), cfg, source)
    name, opt = _optimizer(table.get("optimizer", {}), source)
    return TuneSpec(source, table, table["base"], cfg, gains, objective, name, opt, sweep)


def _gains(table: dict, cfg: RunConfig, sweep: mc.SweepSpec, source: str) -> tuple[Gain, ...]:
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
        _cfg._check_keys(g, GAIN_KEYS, path, source)
        key = g.get("key")
        if isinstance(key, str) and key.split(".")[0] != "gains":
            raise ConfigError(
                f"{source}: {path}.key = {key!r}: not a gain; only the scheme's gains "
                "(keys under gains.) can be tuned, the rest of the scenario is given"
            )
        meta = mc.resolve(cfg.scenario, key, f"{path}.key", source)
        value = _leaf_value(cfg.scenario, key)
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
        v = mc._number(g[end], f"{path}.{end}", source)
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
        raise ConfigError(f"{source}: {path}.low = {_g(lo)}: must be below {path}.high = {_g(hi)}")
    gain = Gain(key, lo, hi, lo_open, hi_open, start, meta.get("unit", ""))
    if not lo < start < hi:
        where = "on" if start in (lo, hi) else "outside"
        raise ConfigError(
            f"{source}: {path}: {key} = {start!r} (its start, from the base config and override) "
            f"lies {where} the tuning range {gain.box()}; the {gain.kind} parametrization needs "
            f"a start strictly inside: set another start with override.{key}"
        )
    return gain


def _leaf_value(scenario: Any, key: str) -> Any:
    node = scenario
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, tuple) else getattr(node, part)
    return node


def metric_names(cfg: RunConfig) -> list[str]:
    """The metrics the rollout of `cfg` returns (tracking, effort, and its estimates')."""
    out = jax.eval_shape(make_rollout(cfg.spec), cfg.scenario)[0]
    return mc._metric_order(out)


def differentiable(name: str) -> bool:
    """Whether metric `name` is an integral of the run (a.e. differentiable in the gains)."""
    return name == "effort" or name.endswith(INTEGRAL_SUFFIXES)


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
                f"{source}: objective.{m}: unknown metric{_cfg._suggest(m, ok)} for scheme "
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


def _optimizer(raw: Any, source: str) -> tuple[str, OptimizerSettings]:
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: optimizer = {raw!r}: must be a table of keys")
    _cfg._check_keys(raw, OPTIMIZER_KEYS, "optimizer", source)
    name = raw.get("name", "adam")
    if not isinstance(name, str) or name not in OPTIMIZERS:
        raise ConfigError(
            f"{source}: optimizer.name = {name!r}: unknown optimizer"
            f"{_cfg._suggest(name, OPTIMIZERS)}; allowed: {', '.join(OPTIMIZERS)}"
        )
    kwargs = {}
    for f in dataclasses.fields(OptimizerSettings):
        if f.name in raw:
            kwargs[f.name] = _cfg._value(
                raw[f.name], f.default, f.metadata, f"optimizer.{f.name}", source
            )
    return name, OptimizerSettings(**kwargs)


def _g(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


# --- the parametrization -------------------------------------------------------------------


class Transform(NamedTuple):
    """x = T(z) elementwise over the tuned gains (see the module docstring)."""

    kind: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    clip_lo: np.ndarray  # the closed interval every x is clipped to
    clip_hi: np.ndarray

    def forward(self, z: jax.Array) -> jax.Array:
        dt = z.dtype
        lo, hi = jnp.asarray(self.lo, dt), jnp.asarray(self.hi, dt)
        out = []
        for i, k in enumerate(self.kind):
            zi = z[i]
            if k == "sigmoid":
                x = lo[i] + (hi[i] - lo[i]) * jax.nn.sigmoid(zi)
            elif k == "log":
                x = lo[i] + jnp.exp(zi)
            elif k == "log_upper":
                x = hi[i] - jnp.exp(zi)
            else:
                x = zi
            out.append(x)
        x = jnp.stack(out)
        return jnp.clip(x, jnp.asarray(self.clip_lo, dt), jnp.asarray(self.clip_hi, dt))

    def inverse(self, x) -> np.ndarray:
        """z = T^-1(x) on the host, in float64 (x strictly inside each box)."""
        x = np.asarray(x, np.float64)
        z = np.empty_like(x)
        for i, k in enumerate(self.kind):
            if k == "sigmoid":
                u = (x[i] - self.lo[i]) / (self.hi[i] - self.lo[i])
                z[i] = np.log(u) - np.log1p(-u)
            elif k == "log":
                z[i] = np.log(x[i] - self.lo[i])
            elif k == "log_upper":
                z[i] = np.log(self.hi[i] - x[i])
            else:
                z[i] = x[i]
        return z


def make_transform(gains: tuple[Gain, ...], dtype=None) -> Transform:
    """The parametrization of `gains`, with clip bounds representable in `dtype`."""
    dtype = np.dtype(dtype or float_dtype())
    fi = np.finfo(dtype)
    clip_lo, clip_hi = [], []
    for g in gains:
        lo = -float(fi.max) if math.isinf(g.lo) else g.lo
        hi = float(fi.max) if math.isinf(g.hi) else g.hi
        if g.lo_open and math.isfinite(g.lo):
            lo = _inward(lo, +1, dtype)
        if g.hi_open and math.isfinite(g.hi):
            hi = _inward(hi, -1, dtype)
        clip_lo.append(lo)
        clip_hi.append(hi)
    return Transform(
        tuple(g.kind for g in gains),
        np.array([g.lo for g in gains]),
        np.array([g.hi for g in gains]),
        np.array(clip_lo, dtype),
        np.array(clip_hi, dtype),
    )


def _inward(b: float, sign: int, dtype) -> float:
    """The nearest `dtype` value strictly inside an open end b, never a subnormal (CPUs may
    flush subnormals to zero, which would put the value back on the bound)."""
    fi = np.finfo(dtype)
    step = max(abs(b) * float(fi.eps), float(fi.tiny))
    v = dtype.type(b + sign * step)
    while not (v > b if sign > 0 else v < b):
        step *= 2
        v = dtype.type(b + sign * step)
    return float(v)


# --- the objective -------------------------------------------------------------------------


def set_gains(scenario: Any, keys: tuple[str, ...], x: jax.Array) -> Any:
    """`scenario` with the leaf at keys[i] replaced by x[i]."""
    at = {k: i for i, k in enumerate(keys)}
    return jax.tree_util.tree_map_with_path(
        lambda p, v: x[at[k]] if (k := mc.path_str(p)) in at else v, scenario
    )


class Batch(NamedTuple):
    """The drawn values of the objective's batch on the devices, and the mask of real draws."""

    values: dict
    mask: jax.Array
    n: int


def make_batch(spec: TuneSpec, mesh: jax.sharding.Mesh | None = None) -> Batch:
    """The spec's draws (montecarlo's common random numbers), padded to the device count."""
    if not spec.sweep.draws:
        return Batch({}, jnp.ones((1,), bool), 1)
    mesh = mesh or mc.local_mesh()
    n_dev = mesh.devices.size
    n = spec.sweep.n_total
    size = n_dev * math.ceil(n / n_dev)
    idx = np.minimum(np.arange(size), n - 1)  # pad with copies of the last draw, masked out
    vals = mc.DrawTable(spec.sweep).values(idx)
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    on = {k: jax.device_put(v, row) for k, v in vals.items()}
    return Batch(on, jax.device_put(np.arange(size) < n, row), n)


def make_objective(spec: TuneSpec) -> Callable:
    """`J(x, values, mask) -> (objective, (terms, n_diverged))`: pure, not jitted.

    x: the tuned gains (physical units), in spec.keys order. terms: each objective metric's
    mean over the real draws. The objective is NaN when a real draw diverged (its frozen
    accumulators would otherwise reward divergence).
    """
    cfg = spec.config
    rollout = make_rollout(cfg.spec, record=False)
    keys, weights = spec.keys, spec.objective
    drawn = spec.sweep.keys

    def metrics_of(p):
        return rollout(p)[0]

    batched = jax.vmap(metrics_of, in_axes=(mc.batch_axes(cfg.scenario, drawn),))

    def objective(x, values, mask):
        p = set_gains(cfg.scenario, keys, x)
        if drawn:
            m = batched(mc.batched_scenario(p, values))
        else:
            m = jax.tree.map(lambda a: a[None], metrics_of(p))
        n = jnp.sum(mask).astype(x.dtype)
        terms = {k: jnp.sum(jnp.where(mask, m[k], 0.0)) / n for k in weights}
        total = sum(w * terms[k] for k, w in weights.items())
        n_div = jnp.sum(mask & m["diverged"])
        total = jnp.where(n_div > 0, jnp.nan, total)
        return total, (terms, n_div)

    return objective


def make_value_and_grad(spec: TuneSpec, batch: Batch, mesh=None) -> Callable:
    """jit(value_and_grad(J)) of the batched objective, drawn values sharded over devices."""
    mesh = mesh or mc.local_mesh()
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    vg = jax.value_and_grad(make_objective(spec), has_aux=True)
    if not spec.sweep.draws:
        return jax.jit(vg)
    shard = {k: row for k in batch.values}
    return jax.jit(vg, in_shardings=(rep, shard, row), out_shardings=rep)


# --- the optimizer step --------------------------------------------------------------------


class TuneState(NamedTuple):
    z: jax.Array  # the trial point (evaluated next)
    opt: Any  # the optax state
    z_good: jax.Array  # the accepted point the trial point came from
    fails: jax.Array  # consecutive rejected steps


def make_optimizer(name: str, s: OptimizerSettings):
    import optax

    if name == "adam":
        tx = optax.adam(s.learning_rate)
    elif name == "sgd":
        tx = optax.sgd(s.learning_rate, momentum=s.momentum or None)
    else:
        tx = optax.rmsprop(s.learning_rate)
    return optax.chain(optax.clip_by_global_norm(s.clip), tx) if s.clip > 0 else tx


def init_state(tx, z0: jax.Array) -> TuneState:
    return TuneState(z0, tx.init(z0), z0, jnp.zeros((), jnp.int32))


def make_update(tx, transform: Transform) -> Callable:
    """`update(state, value, grad_x) -> (state, grad_z, ok)`, the chain rule through T and
    the optax update; a non-finite value or gradient leaves the accepted gains and the
    optimizer state unchanged and moves the trial point halfway back to the accepted one."""

    def update(state: TuneState, value, grad_x):
        z = state.z
        _, dxdz = jax.jvp(transform.forward, (z,), (jnp.ones_like(z),))
        gz = grad_x * dxdz
        ok = jnp.isfinite(value) & jnp.all(jnp.isfinite(gz))
        safe = jnp.where(ok, gz, 0.0)
        upd, opt = tx.update(safe, state.opt, z)
        z_next = jnp.where(ok, z + upd, 0.5 * (z + state.z_good))
        opt = jax.tree.map(lambda new, old: jnp.where(ok, new, old), opt, state.opt)
        z_good = jnp.where(ok, z, state.z_good)
        fails = jnp.where(ok, 0, state.fails + 1)
        return TuneState(z_next, opt, z_good, fails), gz, ok

    return jax.jit(update)


# --- the loop ------------------------------------------------------------------------------


def evaluate(spec: TuneSpec, cfg: RunConfig | None = None, vg=None, batch=None) -> dict:
    """The objective (and its terms) of `spec` at the gains of `cfg` (default: the start)."""
    mesh = mc.local_mesh()
    batch = batch or make_batch(spec, mesh)
    vg = vg or make_value_and_grad(spec, batch, mesh)
    scen = (cfg or spec.config).scenario
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    x = jnp.asarray([_leaf_value(scen, k) for k in spec.keys], float_dtype())
    x = jax.device_put(x, rep)
    (value, (terms, n_div)), _ = vg(x, batch.values, batch.mask)
    return {
        "objective": float(value),
        "terms": {k: float(v) for k, v in terms.items()},
        "n_diverged": int(n_div),
    }


def tune(spec: TuneSpec, progress: bool = True, vg=None, batch=None) -> dict:
    """Run the optimizer; return the history and the best gains (nothing is written)."""
    t_start = time.perf_counter()
    dtype = float_dtype()
    mesh = mc.local_mesh()
    batch = batch or make_batch(spec, mesh)
    t0 = time.perf_counter()
    vg = vg or make_value_and_grad(spec, batch, mesh)
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    x0 = jax.device_put(jnp.asarray([g.start for g in spec.gains], dtype), rep)
    if hasattr(vg, "lower"):  # compiled here, once, for the timing; reused for every step
        vg = vg.lower(x0, batch.values, batch.mask).compile()
    compile_s = time.perf_counter() - t0
    transform = make_transform(spec.gains, dtype)
    forward = jax.jit(transform.forward, out_shardings=rep)
    tx = make_optimizer(spec.optimizer, spec.settings)
    update = make_update(tx, transform)
    z0 = jax.device_put(jnp.asarray(transform.inverse([g.start for g in spec.gains]), dtype), rep)
    state = init_state(tx, z0)
    s = spec.settings
    rows, rejected = [], []
    best = None
    bar = _bar(progress, s.steps + 1)
    t_run = time.perf_counter()
    for k in range(s.steps + 1):
        x = x0 if k == 0 else forward(state.z)  # the start exactly, not T(T^-1(start))
        (value, (terms, n_div)), gx = vg(x, batch.values, batch.mask)
        new, gz, ok = update(state, value, gx)
        ok = bool(ok)
        xs = np.asarray(x, np.float64)
        gz_np = np.asarray(gz, np.float64)
        row = {
            "step": k,
            "objective": float(value),
            **{key: float(v) for key, v in zip(spec.keys, xs, strict=True)},
            "grad_norm": float(np.sqrt(np.sum(gz_np**2))),
            "accepted": ok,
            "n_diverged": int(n_div),
            **{f"term.{m}": float(v) for m, v in terms.items()},
        }
        rows.append(row)
        if ok and (best is None or row["objective"] < best["objective"]):
            best = row
        if not ok:
            rejected.append(k)
            if k == 0:
                if bar is not None:
                    bar.close()
                raise ConfigError(
                    f"{spec.source}: the objective at the start gains is not finite "
                    f"({int(n_div)} of {batch.n} draws diverged): start from gains that keep "
                    "every draw bounded (override.gains...)"
                )
        if bar is not None:
            bar.set_postfix_str(f"J={row['objective']:.5g} best={best['objective']:.5g}", False)
            bar.update(1)
        state = new
        if int(state.fails) > s.max_retries:
            break
    if bar is not None:
        bar.close()
    run_s = time.perf_counter() - t_run
    return {
        "history": rows,
        "rejected": rejected,
        "stopped_early": len(rows) < s.steps + 1,
        "initial": rows[0],
        "best": best,
        "compile_s": compile_s,
        "run_s": run_s,
        "wall_s": time.perf_counter() - t_start,
        "t_start": t_start,
        "devices": [str(d) for d in mesh.devices.flat],
        "vg": vg,
        "batch": batch,
    }


def _bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="step", desc="tune", dynamic_ncols=True)


# --- outputs -------------------------------------------------------------------------------


def tuned_table(spec: TuneSpec, gains: dict[str, float]) -> dict:
    """The base config with the override and `gains` written in (a scenario table)."""
    t = dict(spec.config.table)
    t["scheme"] = spec.config.spec.scheme
    for k, v in gains.items():
        t = mc._set(t, k, v)
    return t


def _short(v: float, dtype) -> float:
    """The shortest decimal that reads back as the same `dtype` value."""
    return float(str(np.dtype(dtype).type(v)))


def write_outputs(spec: TuneSpec, result: dict, out: str | Path, plot: bool = True) -> dict:
    """Write tuned.toml, history.csv, manifest.json (and figures); return the manifest."""
    import pandas as pd

    from . import __version__
    from .results import atomic_write, write_csv, write_json

    out = Path(out)
    dtype = float_dtype()
    best, init = result["best"], result["initial"]
    gains = {k: _short(best[k], dtype) for k in spec.keys}
    table = tuned_table(spec, gains)
    cfg = _cfg.from_table(table, str(out / "tuned.toml"))  # it must load as a config
    head = [
        f"# Tuned by `nwmr tune {spec.source}` (nwmr_jax {__version__}): the base config",
        f"# {spec.base} with the spec's override and the tuned gains written in.",
        f"# objective {init['objective']:.6g} -> {best['objective']:.6g} "
        f"(best at step {best['step']})",
    ]
    head += [f"#   {k}: {init[k]:.6g} -> {gains[k]:.6g}" for k in spec.keys]
    text = "\n".join(head) + "\n\n" + dumps_toml(table)
    atomic_write(out / "tuned.toml", lambda tmp: Path(tmp).write_text(text))
    hist = pd.DataFrame(result["history"])
    write_csv(hist, out / "history.csv")
    figures = []
    if plot:
        from .tune_plots import tune_figures

        figures = tune_figures(spec, cfg, hist, out)
    manifest = {
        "spec": spec.source,
        "spec_table": spec.table,
        "base": spec.base,
        "scheme": spec.config.spec.scheme,
        "gains": [
            {
                "key": g.key,
                "range": g.box(),
                "parametrization": g.kind,
                "initial": g.start,
                "final": gains[g.key],
                "unit": g.unit,
            }
            for g in spec.gains
        ],
        "objective": spec.objective,
        "optimizer": {"name": spec.optimizer, **dataclasses.asdict(spec.settings)},
        "draws": mc.describe(spec.sweep),
        "n_draws": spec.n_total,
        "seed": spec.sweep.settings.seed,
        "dt": spec.config.spec.dt,
        "n_steps": spec.config.spec.n_steps,
        "dtype": str(np.dtype(dtype)),
        "versions": mc._versions(__version__),
        "devices": result["devices"],
        "platform": jax.default_backend(),
        "initial_objective": init["objective"],
        "final_objective": best["objective"],
        "initial_terms": {m: init[f"term.{m}"] for m in spec.objective},
        "final_terms": {m: best[f"term.{m}"] for m in spec.objective},
        "best_step": best["step"],
        "evaluations": len(result["history"]),
        "rejected_steps": result["rejected"],
        "stopped_early": result["stopped_early"],
        "compile_s": round(result["compile_s"], 3),
        "run_s": round(result["run_s"], 3),
        "tune_s": round(result["wall_s"], 3),
        "wall_s": round(time.perf_counter() - result["t_start"], 3),
        "figures": [Path(f).name for f in figures],
    }
    write_json(manifest, out / "manifest.json")
    return manifest


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def dumps_toml(table: dict) -> str:
    """A TOML document of `table` (nested tables, arrays of tables, numbers, strings, bools)."""
    lines: list[str] = []
    _emit(table, [], lines)
    return "\n".join(lines).strip() + "\n"


def _key(k: str) -> str:
    return k if _BARE.match(k) else _string(k)


def _string(s: str) -> str:
    out = s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t")
    return f'"{out}"'


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_scalar(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _emit(table: dict, path: list[str], lines: list[str], header: str | None = None) -> None:
    plain = {k: v for k, v in table.items() if not isinstance(v, dict) and not _is_table_array(v)}
    subs = {k: v for k, v in table.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in table.items() if _is_table_array(v)}
    if header is not None and (plain or not (subs or arrays)):
        lines += ["", header]
    lines += [f"{_key(k)} = {_scalar(v)}" for k, v in plain.items()]
    for k, v in subs.items():
        p = [*path, _key(k)]
        _emit(v, p, lines, f"[{'.'.join(p)}]")
    for k, v in arrays.items():
        p = [*path, _key(k)]
        for item in v:
            lines += ["", f"[[{'.'.join(p)}]]"]
            _emit(item, p, lines, header=None)
