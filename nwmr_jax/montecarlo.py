"""Monte-Carlo sweeps: a spec file -> draws -> `jit(vmap(rollout))` batches on every device.

A sweep spec (`sweeps/*.toml`) names a base scenario, the schemes to compare and what to
draw. Every draw is a numeric scenario key by its dotted path ("faults.0.w_a",
"uncertainty.eta", "gains.kinematic.k_x", "initial.dx") with a distribution:

    uniform(low, high)              [low, high)
    normal(mean, std)               the whole real line
    truncnormal(mean, std, low, high)   normal conditioned on [low, high]
    lognormal(mu, sigma)            exp(N(mu, sigma)): (0, inf)
    choice(values, weights)         one of `values`, with probabilities `weights` (default equal)
    grid(values) or grid(low, high, num)   every value: a grid axis

Random draws are sampled `n_draws` times; grid axes are crossed with each other and with the
random draws, so a spec with grids of sizes g1, g2 runs g1 * g2 * n_draws draws. Draw index d
is grid cell d // n_draws and replicate r = d % n_draws; the random values of draw d come from
`jax.random` keyed by (seed, r, key path) through `fold_in`, so (1) every scheme sees the same
values (common random numbers: comparisons are paired), (2) every grid cell sees the same
random values, (3) a draw is the same whatever the chunk size or device count: random values
are computed in fixed blocks of `SAMPLE_BLOCK` replicates aligned to the replicate index.

Ranges: a distribution whose support leaves the allowed range of its key is rejected when the
spec is read (a value is never silently clipped): normal only for keys that allow any real
number, lognormal only for keys that allow every positive number; otherwise use uniform or
truncnormal. Cross-field rules of configs (t_on < t_off, t_settle < horizon, eta needs the
dc_servo model) are checked at the ends of each support.

The batch: per scheme, `jit(vmap(rollout, in_axes=(axes,)))` in metrics-only mode, `axes` a
Scenario-shaped tree with 0 at drawn leaves and None elsewhere, so undrawn leaves (the
reference, most of the model) stay unbatched and are computed once per step. It is compiled
once per scheme and reused for every chunk (the last chunk is padded), and the batch axis is
sharded over all local devices (`jax.sharding`). With several processes (`jax.distributed`),
process i runs chunks i, i + P, i + 2P, ... into the shared output folder and process 0 merges.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import config as _cfg
from . import metrics as _metrics
from .config import ConfigError, RunConfig
from .params import allowed_range, in_range, leaf
from .schemes import SCHEMES
from .sim import Scenario, float_dtype, make_rollout

SAMPLE_BLOCK = 1024
DIST_KEYS = {
    "uniform": ({"low", "high"}, set()),
    "normal": ({"mean", "std"}, set()),
    "truncnormal": ({"mean", "std", "low", "high"}, set()),
    "lognormal": ({"mu", "sigma"}, set()),
    "choice": ({"values"}, {"weights"}),
    "grid": (set(), {"values", "low", "high", "num"}),
}
DIST_DOCS = {
    "uniform": "low, high: uniform on [low, high)",
    "normal": "mean, std: normal (only for keys that allow any real number)",
    "truncnormal": "mean, std, low, high: normal conditioned on [low, high]",
    "lognormal": "mu, sigma: exp(N(mu, sigma)) (only for keys that allow every positive value)",
    "choice": "values [, weights]: one of the values, with probabilities (default equal)",
    "grid": "values, or low, high, num: every value (num points from low to high inclusive)",
}
DRAW_KEYS = {"key", "dist"} | {k for req, opt in DIST_KEYS.values() for k in req | opt}
DEFAULT_PLOT_METRICS = ("pos_rmse", "theta_e_rmse", "pos_max", "effort")


@dataclasses.dataclass(frozen=True)
class SweepSettings:
    """The numeric top-level keys of a sweep spec."""

    n_draws: int = leaf(100, "random draws (per grid cell when there are grid axes)", ge=1)
    seed: int = leaf(0, "seed of jax.random: same seed, same draws", ge=0, le=2**31 - 1)
    chunk: int = leaf(
        4096, "draws per batch (rounded up to a multiple of the device count)", ge=1, le=2**22
    )
    bootstrap: int = leaf(
        200, "bootstrap resamples for the confidence intervals (0: none)", ge=0, le=100000
    )
    confidence: float = leaf(0.95, "level of the confidence intervals", gt=0, lt=1)


SPEC_KEYS = {
    "base": "the base scenario file, relative to the spec file",
    "schemes": "schemes to compare (default: the base config's scheme)",
    "override": "a table merged into the base scenario (e.g. override.sim.horizon = 10)",
    "scheme_override": "per-scheme tables merged into the base, e.g. [scheme_override.kanayama]",
    "draw": "array of draws ([[draw]]): key, dist and its parameters",
    "plots": "figures: metrics = [...] (default pos_rmse, theta_e_rmse, pos_max, effort), bins",
    **{f.name: f.metadata["doc"] for f in dataclasses.fields(SweepSettings)},
}
PLOT_KEYS = {"metrics": "metrics to draw figures for", "bins": "histogram bins"}


@dataclasses.dataclass(frozen=True)
class Draw:
    """One drawn key: its distribution and the allowed range of the field it sets."""

    key: str
    dist: str
    args: dict
    values: tuple[float, ...] = ()
    weights: tuple[float, ...] = ()

    @property
    def is_grid(self) -> bool:
        return self.dist == "grid"

    @property
    def salt(self) -> int:
        return zlib.crc32(self.key.encode())

    def support(self) -> tuple[float, float]:
        a = self.args
        if self.dist in ("uniform", "truncnormal"):
            return a["low"], a["high"]
        if self.dist == "normal":
            return -math.inf, math.inf
        if self.dist == "lognormal":
            return 0.0, math.inf
        return min(self.values), max(self.values)

    def typical(self) -> float:
        a = self.args
        if self.dist in ("normal", "truncnormal"):
            return min(max(a["mean"], a.get("low", -math.inf)), a.get("high", math.inf))
        if self.dist == "lognormal":
            return math.exp(a["mu"])
        lo, hi = self.support()
        return 0.5 * (lo + hi)

    def sample(self, key: jax.Array, dtype) -> jax.Array:
        """One value from `key` (pure JAX; vmapped over replicates)."""
        a = self.args
        if self.dist == "uniform":
            return jax.random.uniform(key, (), dtype, a["low"], a["high"])
        if self.dist == "normal":
            return a["mean"] + a["std"] * jax.random.normal(key, (), dtype)
        if self.dist == "lognormal":
            return jnp.exp(a["mu"] + a["sigma"] * jax.random.normal(key, (), dtype))
        if self.dist == "truncnormal":
            lo = (a["low"] - a["mean"]) / a["std"]
            hi = (a["high"] - a["mean"]) / a["std"]
            z = jax.random.truncated_normal(key, lo, hi, (), dtype)
            return jnp.clip(a["mean"] + a["std"] * z, a["low"], a["high"])
        if self.dist == "choice":
            values = jnp.asarray(self.values, dtype)
            p = jnp.asarray(self.weights, dtype)
            return values[jax.random.choice(key, len(self.values), (), p=p / jnp.sum(p))]
        raise ValueError(f"{self.dist} is not a random distribution")


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec."""

    source: str
    table: dict
    base: str
    configs: dict[str, RunConfig]
    draws: tuple[Draw, ...]
    settings: SweepSettings
    plot_metrics: tuple[str, ...]
    bins: int

    @property
    def schemes(self) -> tuple[str, ...]:
        return tuple(self.configs)

    @property
    def random_draws(self) -> tuple[Draw, ...]:
        return tuple(d for d in self.draws if not d.is_grid)

    @property
    def grid_draws(self) -> tuple[Draw, ...]:
        return tuple(d for d in self.draws if d.is_grid)

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(d.values) for d in self.grid_draws)

    @property
    def n_total(self) -> int:
        return self.settings.n_draws * math.prod(self.grid_shape)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(d.key for d in self.draws)

    def with_overrides(self, **kw) -> SweepSpec:
        return dataclasses.replace(self, settings=dataclasses.replace(self.settings, **kw))


# --- reading and validating a spec ---------------------------------------------------------


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec; raise `ConfigError` (one line) on the first problem."""
    return spec_from_table(_cfg.read_toml(path), str(path), Path(path).parent)


def spec_from_table(table: dict, source: str, root: Path | str = ".") -> SweepSpec:
    _cfg._check_keys(table, SPEC_KEYS, "", source)
    base = table.get("base")
    if not isinstance(base, str):
        raise ConfigError(
            f"{source}: base = {base!r}: must name the base scenario file (relative to the spec)"
        )
    base_path = Path(root) / base
    try:
        base_table = _cfg.read_toml(base_path)
    except ConfigError as exc:
        raise ConfigError(f"{source}: base = {base!r}: {exc}") from None
    override = table.get("override", {})
    if not isinstance(override, dict):
        raise ConfigError(f"{source}: override = {override!r}: must be a table of keys")
    base_table = _merge(base_table, override)

    schemes = table.get("schemes", [base_table.get("scheme", _cfg.DEFAULT_SCHEME)])
    if isinstance(schemes, str):
        schemes = [schemes]
    if not isinstance(schemes, list) or not schemes:
        raise ConfigError(f"{source}: schemes = {schemes!r}: must be a non-empty array of names")
    for i, name in enumerate(schemes):
        if not isinstance(name, str) or name not in SCHEMES:
            raise ConfigError(
                f"{source}: schemes.{i} = {name!r}: unknown scheme"
                f"{_cfg._suggest(name, SCHEMES)}; allowed: {', '.join(sorted(SCHEMES))}"
            )
    if len(set(schemes)) != len(schemes):
        raise ConfigError(f"{source}: schemes = {schemes!r}: a scheme is listed twice")
    per_scheme = table.get("scheme_override", {})
    if not isinstance(per_scheme, dict):
        raise ConfigError(f"{source}: scheme_override = {per_scheme!r}: must be a table")
    for name in per_scheme:
        if name not in schemes:
            raise ConfigError(
                f"{source}: scheme_override.{name}: not one of the compared schemes "
                f"{', '.join(schemes)}"
            )

    tables, configs = {}, {}
    for name in schemes:
        t = _merge(base_table, per_scheme.get(name, {}))
        t["scheme"] = name
        tables[name] = t
        configs[name] = _cfg.from_table(t, f"{base_path} (scheme {name})")
    specs = {c.spec for c in configs.values()}
    if len({(s.dt, s.n_steps) for s in specs}) > 1:
        raise ConfigError(f"{source}: scheme_override: every scheme must run the same dt, horizon")

    settings = _settings(table, source)
    draws = tuple(
        _draw(d, f"draw.{i}", configs, source) for i, d in enumerate(_draw_array(table, source))
    )
    seen = set()
    for i, d in enumerate(draws):
        if d.key in seen:
            raise ConfigError(f"{source}: draw.{i}.key = {d.key!r}: drawn twice")
        seen.add(d.key)
    _cross_check(draws, tables, source)
    plot_metrics, bins = _plots(table.get("plots", {}), source)
    return SweepSpec(source, table, base, configs, draws, settings, plot_metrics, bins)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _settings(table: dict, source: str) -> SweepSettings:
    kwargs = {}
    for f in dataclasses.fields(SweepSettings):
        if f.name in table:
            kwargs[f.name] = _cfg._value(table[f.name], f.default, f.metadata, f.name, source)
    return SweepSettings(**kwargs)


def _draw_array(table: dict, source: str) -> list:
    value = table.get("draw", [])
    if not isinstance(value, list) or not all(isinstance(w, dict) for w in value):
        raise ConfigError(
            f"{source}: draw: must be an array of tables, written [[draw]]; got {value!r}"
        )
    return value


def resolve(scenario: Scenario, key: Any, kp: str, source: str) -> dict:
    """The field metadata of the scenario leaf at dotted path `key`; ConfigError if none."""
    if not isinstance(key, str) or not key:
        raise ConfigError(f"{source}: {kp} = {key!r}: must be a dotted key path, e.g. 'initial.dx'")
    head = key.split(".")[0]
    if head in ("sim", "scheme"):
        raise ConfigError(
            f"{source}: {kp} = {key!r}: `{head}` is the static structure of a run and cannot "
            f"be drawn; use `override` or one sweep per value"
        )
    node: Any = scenario
    meta: dict | None = None
    done = []
    for part in key.split("."):
        here = ".".join(done) or "the top level"
        if isinstance(node, tuple):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(
                    f"{source}: {kp} = {key!r}: {here} has {len(node)} window(s) in the base "
                    f"config; allowed indices: 0..{len(node) - 1}"
                    if node
                    else f"{source}: {kp} = {key!r}: the base config has no {here} windows"
                )
            node = node[int(part)]
        elif dataclasses.is_dataclass(node):
            fields = {f.name: f for f in dataclasses.fields(node)}
            if part not in fields:
                raise ConfigError(
                    f"{source}: {kp} = {key!r}: unknown key{_cfg._suggest(part, fields)} in "
                    f"{here}; allowed here: {', '.join(sorted(fields))}"
                )
            meta = fields[part].metadata
            node = getattr(node, part)
        else:
            raise ConfigError(f"{source}: {kp} = {key!r}: {here} is a number, it has no keys")
        done.append(part)
    if dataclasses.is_dataclass(node) or isinstance(node, tuple) or meta is None:
        raise ConfigError(f"{source}: {kp} = {key!r}: is a group of keys, not a number")
    return dict(meta)


def _number(value: Any, kp: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise ConfigError(f"{source}: {kp} = {value!r}: must be a number")
    return float(value)


def _draw(d: dict, path: str, configs: dict[str, RunConfig], source: str) -> Draw:
    _cfg._check_keys(d, DRAW_KEYS, path, source)
    key = d.get("key")
    metas = [resolve(c.scenario, key, f"{path}.key", source) for c in configs.values()]
    dist = d.get("dist")
    if not isinstance(dist, str) or dist not in DIST_KEYS:
        raise ConfigError(
            f"{source}: {path}.dist = {dist!r}: unknown distribution"
            f"{_cfg._suggest(dist, DIST_KEYS)}; allowed: {', '.join(DIST_KEYS)}"
        )
    required, optional = DIST_KEYS[dist]
    params = {k: v for k, v in d.items() if k not in ("key", "dist")}
    for k in params:
        if k not in required | optional:
            raise ConfigError(
                f"{source}: {path}.{k}: not a parameter of dist = {dist!r}; "
                f"{dist} takes {DIST_DOCS[dist]}"
            )
    for k in sorted(required):
        if k not in params:
            raise ConfigError(f"{source}: {path}: dist = {dist!r} needs {k}; {DIST_DOCS[dist]}")
    args, values, weights = {}, (), ()
    if dist in ("choice", "grid") and "values" in params:
        raw = params["values"]
        if not isinstance(raw, list) or not raw:
            raise ConfigError(f"{source}: {path}.values = {raw!r}: must be a non-empty array")
        values = tuple(_number(v, f"{path}.values.{j}", source) for j, v in enumerate(raw))
    if dist == "grid":
        if values and set(params) - {"values"}:
            raise ConfigError(f"{source}: {path}: a grid takes either values or low, high, num")
        if not values:
            for k in ("low", "high", "num"):
                if k not in params:
                    raise ConfigError(f"{source}: {path}: dist = 'grid' needs values or {k}")
            num = params["num"]
            if isinstance(num, bool) or not isinstance(num, int) or num < 1:
                raise ConfigError(f"{source}: {path}.num = {num!r}: must be an integer >= 1")
            lo, hi = (_number(params[k], f"{path}.{k}", source) for k in ("low", "high"))
            _ordered(lo, hi, path, source)
            values = tuple(float(v) for v in np.linspace(lo, hi, num))
    else:
        args = {
            k: _number(v, f"{path}.{k}", source)
            for k, v in params.items()
            if k not in ("values", "weights")
        }
    if dist == "choice":
        w = params.get("weights", [1.0] * len(values))
        if not isinstance(w, list) or len(w) != len(values):
            raise ConfigError(
                f"{source}: {path}.weights = {w!r}: must be an array of {len(values)} numbers"
            )
        weights = tuple(_number(v, f"{path}.weights.{j}", source) for j, v in enumerate(w))
        if min(weights) < 0 or sum(weights) <= 0:
            raise ConfigError(f"{source}: {path}.weights = {w!r}: must be >= 0 with a positive sum")
    if "low" in args and "high" in args:
        _ordered(args["low"], args["high"], path, source)
    for k in ("std", "sigma"):
        if k in args and not args[k] > 0:
            raise ConfigError(f"{source}: {path}.{k} = {args[k]!r}: must be > 0")
    if dist == "truncnormal" and (
        args["low"] > args["mean"] + 8 * args["std"]
        or args["high"] < args["mean"] - 8 * args["std"]
    ):
        raise ConfigError(
            f"{source}: {path}: [low, high] lies more than 8 std from the mean; "
            "use a uniform distribution"
        )
    draw = Draw(key, dist, args, values, weights)
    lo, hi = draw.support()
    for m in metas:
        ok = _support_inside(draw, lo, hi, m)
        if not ok:
            hint = (
                "; use truncnormal or uniform to stay inside"
                if dist in ("normal", "lognormal")
                else ""
            )
            raise ConfigError(
                f"{source}: {path}: {key} drawn from {dist} has support "
                f"[{_g(lo)}, {_g(hi)}], which leaves the key's allowed range "
                f"{allowed_range(m)}{hint}"
            )
    return draw


def _support_inside(draw: Draw, lo: float, hi: float, meta: dict) -> bool:
    if draw.dist == "lognormal":  # support (0, inf): fine for >= 0, > 0 and unbounded keys
        lower_ok = all(meta.get(k) is None or meta[k] <= 0 for k in ("gt", "ge"))
        return lower_ok and meta.get("lt") is None and meta.get("le") is None
    if draw.dist in ("choice", "grid"):
        return all(in_range(v, meta) for v in draw.values)
    return all(
        math.isinf(v) and meta.get(k1) is None and meta.get(k2) is None or in_range(v, meta)
        for v, k1, k2 in ((lo, "gt", "ge"), (hi, "lt", "le"))
    )


def _ordered(lo: float, hi: float, path: str, source: str) -> None:
    if not lo < hi:
        raise ConfigError(f"{source}: {path}.low = {_g(lo)}: must be below {path}.high = {_g(hi)}")


def _g(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


def _set(table: dict, key: str, value: float) -> dict:
    """A deep copy of `table` with dotted `key` set (array indices as numbers)."""
    table = json.loads(json.dumps(table, default=float))
    node: Any = table
    parts = key.split(".")
    for part in parts[:-1]:
        if isinstance(node, list):
            node = node[int(part)]
        else:
            node = node.setdefault(part, {})
    node[parts[-1]] = value
    return table


def _cross_check(draws: tuple[Draw, ...], tables: dict, source: str) -> None:
    """Config cross-checks with each draw at the ends of its support (finite ends only)."""
    for i, d in enumerate(draws):
        lo, hi = d.support()
        for value in (lo, hi, d.typical()):
            if math.isinf(value):
                continue
            for name, t in tables.items():
                try:
                    _cfg.from_table(_set(t, d.key, value), "")
                except ConfigError as exc:
                    raise ConfigError(
                        f"{source}: draw.{i}: {d.key} = {_g(value)} (an end of its support) "
                        f"makes scheme {name}'s scenario invalid:{str(exc)[1:]}"
                    ) from None
    by_key = {d.key: d for d in draws}
    for d in draws:
        if d.key.endswith(".t_on"):
            off = by_key.get(d.key[: -len("t_on")] + "t_off")
            if off is not None and not d.support()[1] < off.support()[0]:
                raise ConfigError(
                    f"{source}: {d.key} and {off.key}: the supports overlap, so t_on < t_off "
                    "can fail; every draw must have t_on < t_off"
                )


def _plots(table: Any, source: str) -> tuple[tuple[str, ...], int]:
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: plots = {table!r}: must be a table")
    _cfg._check_keys(table, PLOT_KEYS, "plots", source)
    names = _metrics.names()
    ms = table.get("metrics", list(DEFAULT_PLOT_METRICS))
    if not isinstance(ms, list):
        raise ConfigError(f"{source}: plots.metrics = {ms!r}: must be an array of metric names")
    for j, m in enumerate(ms):
        if m not in names or m == "diverged":
            raise ConfigError(
                f"{source}: plots.metrics.{j} = {m!r}: unknown metric{_cfg._suggest(m, names)}; "
                f"allowed: {', '.join(n for n in names if n != 'diverged')}"
            )
    bins = table.get("bins", 40)
    if isinstance(bins, bool) or not isinstance(bins, int) or not 1 <= bins <= 1000:
        raise ConfigError(f"{source}: plots.bins = {bins!r}: must be an integer in [1, 1000]")
    return tuple(ms), bins


# --- draws ---------------------------------------------------------------------------------


def _sampler(draws: tuple[Draw, ...]) -> Callable:
    """`sample(key, replicates) -> {key path: values}`: jit(vmap) over replicate indices."""
    dtype = float_dtype()

    def one(key, r):
        k = jax.random.fold_in(key, r)
        return {d.key: d.sample(jax.random.fold_in(k, d.salt), dtype) for d in draws}

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


class DrawTable:
    """The drawn values of any draw index, computed in blocks aligned to the replicate index."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        self._sample = _sampler(spec.random_draws) if spec.random_draws else None
        self._key = jax.random.key(spec.settings.seed)
        self._blocks: dict[int, dict[str, np.ndarray]] = {}
        dtype = np.dtype(float_dtype())
        grids = spec.grid_draws
        self._grid = [np.asarray(d.values, dtype) for d in grids]

    def _block(self, b: int) -> dict[str, np.ndarray]:
        if b not in self._blocks:
            if len(self._blocks) > 8:
                self._blocks.clear()
            r = jnp.arange(b * SAMPLE_BLOCK, (b + 1) * SAMPLE_BLOCK, dtype=jnp.uint32)
            self._blocks[b] = {k: np.asarray(v) for k, v in self._sample(self._key, r).items()}
        return self._blocks[b]

    def values(self, draw_index: np.ndarray) -> dict[str, np.ndarray]:
        """{key path: value per draw index}, in the spec's draw order."""
        n = self.spec.settings.n_draws
        idx = np.asarray(draw_index, np.int64)
        rep, cell = idx % n, idx // n
        out: dict[str, np.ndarray] = {}
        if self._sample is not None:
            blocks = rep // SAMPLE_BLOCK
            cols: dict[str, np.ndarray] = {}
            for b in np.unique(blocks):
                sel = blocks == b
                blk = self._block(int(b))
                for k, v in blk.items():
                    cols.setdefault(k, np.empty(len(idx), v.dtype))[sel] = v[
                        rep[sel] - b * SAMPLE_BLOCK
                    ]
            out.update(cols)
        if self._grid:
            pos = np.unravel_index(cell, self.spec.grid_shape)
            for d, g, p in zip(self.spec.grid_draws, self._grid, pos, strict=True):
                out[d.key] = g[p]
        return {k: out[k] for k in self.spec.keys}


def path_str(path) -> str:
    return ".".join(str(getattr(p, "name", getattr(p, "idx", p))) for p in path)


def batch_axes(scenario: Scenario, keys) -> Any:
    """The `in_axes` tree: 0 at the drawn leaves, None elsewhere."""
    keys = set(keys)
    return jax.tree_util.tree_map_with_path(
        lambda p, _: 0 if path_str(p) in keys else None, scenario
    )


def batched_scenario(scenario: Scenario, values: dict[str, Any]) -> Scenario:
    """`scenario` with each drawn leaf replaced by its array of values (one per draw)."""
    return jax.tree_util.tree_map_with_path(
        lambda p, leaf_: values.get(path_str(p), leaf_), scenario
    )


# --- the batch -----------------------------------------------------------------------------


def local_mesh() -> jax.sharding.Mesh:
    return jax.sharding.Mesh(np.array(jax.local_devices()), ("batch",))


def make_batch(cfg: RunConfig, keys, mesh: jax.sharding.Mesh) -> Callable:
    """`jit(vmap(rollout))` of `cfg`'s scheme in metrics-only mode, batch axis sharded."""
    axes = batch_axes(cfg.scenario, keys)
    rollout = make_rollout(cfg.spec, record=False)
    batched = jax.vmap(lambda p: rollout(p)[0], in_axes=(axes,))
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    shardings = jax.tree.map(lambda a: rep if a is None else row, axes, is_leaf=lambda a: a is None)
    return jax.jit(batched, in_shardings=(shardings,), out_shardings=row)


_COMPILED: dict = {}


def compile_batch(cfg: RunConfig, keys, mesh: jax.sharding.Mesh, p: Scenario) -> Callable:
    """`make_batch(...)` lowered and compiled for the shapes of `p`, cached per process.

    The cache key is everything the executable depends on: the static spec, the scenario's
    tree structure, the drawn keys, the leaf shapes/dtypes and the devices, so a scheme is
    compiled once per sweep (and once per test session) whatever the number of chunks.
    """
    leaves, treedef = jax.tree.flatten(p)
    sig = tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__))) for x in leaves)
    key = (cfg.spec, treedef, tuple(keys), sig, tuple(d.id for d in mesh.devices.flat))
    if key not in _COMPILED:
        _COMPILED[key] = make_batch(cfg, keys, mesh).lower(p).compile()
    return _COMPILED[key]


def _metric_order(m: dict) -> list[str]:
    known = [k for k in _metrics.names() if k in m]
    return known + sorted(k for k in m if k not in known)


# --- running a sweep -----------------------------------------------------------------------


def chunk_size(spec: SweepSpec, n_devices: int, chunk: int | None = None) -> int:
    c = min(chunk or spec.settings.chunk, max(spec.n_total, 1))
    return n_devices * math.ceil(c / n_devices)


def fingerprint(spec: SweepSpec, chunk: int) -> str:
    """What must match for --resume to reuse finished chunks."""
    blob = {
        "spec": spec.table,
        "base": {n: c.table for n, c in spec.configs.items()},
        "dtype": str(np.dtype(float_dtype())),
        "chunk": chunk,
        "n_total": spec.n_total,
    }
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:16]


def chunk_path(out: Path, i: int) -> Path:
    return out / "chunks" / f"chunk_{i:06d}.parquet"


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    chunk: int | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict:
    """Run every chunk of `spec` not yet finished into `out/chunks/`; return run info.

    `stop_after` stops after that many chunks of this call (to simulate an interruption).
    Merging and statistics are `finish_sweep`'s job.
    """
    import pandas as pd

    from .results import write_json, write_parquet

    out = Path(out)
    mesh = local_mesh()
    n_dev = mesh.devices.size
    c = chunk_size(spec, n_dev, chunk)
    n_chunks = math.ceil(spec.n_total / c)
    fp = fingerprint(spec, c)
    state = out / "chunks" / "sweep.json"
    pid, pcount = jax.process_index(), jax.process_count()
    if resume and state.exists():
        old = json.loads(state.read_text())
        if old.get("fingerprint") != fp:
            raise ConfigError(
                f"--resume {out}: holds chunks of a different sweep (spec, dtype or chunk size "
                f"differ: chunk was {old.get('chunk')}, now {c}); run without --resume"
            )
    elif pid == 0:
        if (out / "chunks").is_dir():
            for f in (out / "chunks").glob("chunk_*.parquet"):
                f.unlink()
        write_json({"fingerprint": fp, "chunk": c, "n_chunks": n_chunks}, state)
    mine = [i for i in range(n_chunks) if i % pcount == pid]
    todo = [i for i in mine if not (resume and chunk_path(out, i).exists())]

    table = DrawTable(spec)
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    steps = spec.configs[spec.schemes[0]].spec.n_steps
    compiled, compile_s = {}, {}
    bar = _bar(progress, spec.n_total, len(mine) - len(todo), c, spec.n_total)
    t_run, done_draws = 0.0, 0
    for count, i in enumerate(todo):
        if stop_after is not None and count >= stop_after:
            break
        lo, hi = i * c, min((i + 1) * c, spec.n_total)
        idx = np.arange(lo, lo + c)
        idx[hi - lo :] = hi - 1  # pad the last chunk with copies of its last draw
        vals = table.values(idx)
        on_devices = {k: jax.device_put(v, row) for k, v in vals.items()}
        frames = []
        for name, cfg in spec.configs.items():
            p = batched_scenario(cfg.scenario, on_devices)
            if name not in compiled:
                t0 = time.perf_counter()
                compiled[name] = compile_batch(cfg, spec.keys, mesh, p)
                compile_s[name] = time.perf_counter() - t0
            t0 = time.perf_counter()
            m = compiled[name](p)
            m = {k: np.asarray(m[k])[: hi - lo] for k in _metric_order(m)}
            t_run += time.perf_counter() - t0
            cols = {"draw": idx[: hi - lo], "scheme": name}
            cols.update({k: v[: hi - lo] for k, v in vals.items()})
            cols.update(m)
            frames.append(pd.DataFrame(cols))
        write_parquet(pd.concat(frames, ignore_index=True), chunk_path(out, i))
        done_draws += hi - lo
        if bar is not None:
            bar.update(hi - lo)
            bar.set_postfix_str(
                f"{done_draws * len(spec.schemes) * steps / max(t_run, 1e-9):.3g} robot-steps/s"
            )
    if bar is not None:
        bar.close()
    return {
        "chunk": c,
        "n_chunks": n_chunks,
        "chunks_run": min(len(todo), stop_after if stop_after is not None else len(todo)),
        "devices": [str(d) for d in mesh.devices.flat],
        "process_index": pid,
        "process_count": pcount,
        "compile_s": {k: round(v, 3) for k, v in compile_s.items()},
        "run_s": t_run,
        "robot_steps": done_draws * len(spec.schemes) * steps,
    }


def _bar(progress: bool, total: int, done_chunks: int, c: int, n_total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total, initial=min(done_chunks * c, n_total), unit="draw", unit_scale=True,
        desc="sweep", dynamic_ncols=True,
    )  # fmt: skip


def wait_for_chunks(out: Path, n_chunks: int, timeout_s: float = 86400.0) -> None:
    """Process 0 of a multi-process sweep waits until every process's chunks are written."""
    t0 = time.monotonic()
    while not all(chunk_path(out, i).exists() for i in range(n_chunks)):
        if time.monotonic() - t0 > timeout_s:
            raise RuntimeError(f"{out}: chunks of other processes did not arrive")
        time.sleep(0.5)


def merge_chunks(spec: SweepSpec, out: Path, n_chunks: int):
    """All chunks in draw order, one row per (draw, scheme)."""
    import pandas as pd

    missing = [i for i in range(n_chunks) if not chunk_path(out, i).exists()]
    if missing:
        raise ConfigError(
            f"{out}: {len(missing)} of {n_chunks} chunks are missing; run again with --resume"
        )
    df = pd.concat(
        [pd.read_parquet(chunk_path(out, i)) for i in range(n_chunks)], ignore_index=True
    )
    order = {s: j for j, s in enumerate(spec.schemes)}
    df["_s"] = df["scheme"].map(order)
    df = df.sort_values(["draw", "_s"], kind="stable").drop(columns="_s")
    return df.reset_index(drop=True)


def init_distributed() -> bool:
    """Join a multi-host run when the usual cluster variables are set; True if joined.

    JAX_COORDINATOR_ADDRESS (host:port), JAX_NUM_PROCESSES and JAX_PROCESS_ID set explicitly;
    otherwise `jax.distributed.initialize()` auto-detects SLURM and Open MPI when
    SLURM_NTASKS or OMPI_COMM_WORLD_SIZE is above 1.
    """
    env = os.environ
    if env.get("JAX_COORDINATOR_ADDRESS"):
        jax.distributed.initialize(
            coordinator_address=env["JAX_COORDINATOR_ADDRESS"],
            num_processes=int(env.get("JAX_NUM_PROCESSES", "1")),
            process_id=int(env.get("JAX_PROCESS_ID", "0")),
        )
        return True
    if int(env.get("SLURM_NTASKS", "1")) > 1 or int(env.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
        jax.distributed.initialize()
        return True
    return False


# --- outputs -------------------------------------------------------------------------------


def describe(spec: SweepSpec) -> list[dict]:
    return [
        {"key": d.key, "dist": d.dist, **d.args}
        | ({"values": list(d.values)} if d.values else {})
        | ({"weights": list(d.weights)} if d.weights else {})
        for d in spec.draws
    ]


def sweep(
    spec: SweepSpec,
    out: str | Path,
    chunk: int | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict | None:
    """Run `spec` into `out` and write every output file; the manifest (None if unfinished).

    Writes `chunks/*.parquet` as chunks finish, then (process 0 only) `draws.parquet`,
    `summary.csv`, `paired.csv`, `sensitivity.csv` and `manifest.json`. Figures are the
    CLI's (`plots.sweep_figures`).
    """
    from . import __version__
    from . import stats as st
    from .results import write_csv, write_json, write_parquet

    out = Path(out)
    t0 = time.perf_counter()
    info = run_sweep(spec, out, chunk, resume, progress, stop_after)
    if stop_after is not None and info["chunks_run"] < info["n_chunks"]:
        if not all(chunk_path(out, i).exists() for i in range(info["n_chunks"])):
            return None
    if info["process_index"] != 0:
        return None
    if info["process_count"] > 1:
        wait_for_chunks(out, info["n_chunks"])
    df = merge_chunks(spec, out, info["n_chunks"])
    s = spec.settings
    keys, schemes = list(spec.keys), list(spec.schemes)
    write_parquet(df, out / "draws.parquet")
    write_csv(st.summary(df, schemes, keys, s.bootstrap, s.confidence, s.seed), out / "summary.csv")
    write_csv(st.paired(df, schemes, keys, s.bootstrap, s.confidence, s.seed), out / "paired.csv")
    write_csv(st.sensitivity(df, schemes, keys), out / "sensitivity.csv")
    cfg0 = spec.configs[schemes[0]]
    manifest = {
        "spec": spec.source,
        "spec_table": spec.table,
        "base": spec.base,
        "schemes": schemes,
        "draws": describe(spec),
        "drawn": keys,
        "n_draws": s.n_draws,
        "grid_shape": list(spec.grid_shape),
        "n_total": spec.n_total,
        "seed": s.seed,
        "chunk": info["chunk"],
        "n_chunks": info["n_chunks"],
        "resumed": resume,
        "dt": cfg0.spec.dt,
        "n_steps": cfg0.spec.n_steps,
        "dtype": str(np.dtype(float_dtype())),
        "versions": _versions(__version__),
        "devices": info["devices"],
        "platform": jax.default_backend(),
        "process_count": info["process_count"],
        "compile_s": info["compile_s"],
        "run_s": round(info["run_s"], 3),
        "wall_s": round(time.perf_counter() - t0, 3),
        "chunks_run": info["chunks_run"],
        "robot_steps_run": info["robot_steps"],
        "robot_steps_per_s": round(info["robot_steps"] / info["run_s"]) if info["run_s"] else 0,
        "plots": {"metrics": list(spec.plot_metrics), "bins": spec.bins},
        # what each scheme's inputs are (effort's unit) and the settling time of *_max
        "inputs": {
            n: _metrics.input_kind(SCHEMES[c.spec.scheme].plant, c.scenario.model)
            for n, c in spec.configs.items()
        },
        "t_settle": float(cfg0.scenario.metrics.t_settle),
    }
    write_json(manifest, out / "manifest.json")
    return manifest


def _versions(own: str) -> dict:
    import platform

    import jaxlib

    return {
        "nwmr_jax": own,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
