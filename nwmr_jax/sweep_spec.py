"""Sweep specs: a TOML study (base scenario, schemes, what to draw) -> a validated `SweepSpec`.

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
random draws, so a spec with grids of sizes g1, g2 runs g1 * g2 * n_draws draws (how the
values are drawn: `draws`).

Severity axes (degradation curves and tolerance margins, `robust`): every grid axis, every
[[draw]] with `severity = true`, and the key of every [[curve]] table (key, bins, metrics,
baseline); [[requirement]] tables bound a metric with a probability (`requirements`).

Ranges: a distribution whose support leaves the allowed range of its key is rejected when the
spec is read (a value is never silently clipped): normal only for keys that allow any real
number, lognormal only for keys that allow every positive number; otherwise use uniform or
truncnormal. Cross-field rules of configs (t_on < t_off, t_settle < horizon, eta needs the
dc_servo model) are checked at the ends of each support.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax
import numpy as np

from . import config as _cfg
from . import metrics as _metrics
from .config import RunConfig
from .draws import Draw
from .params import allowed_range, in_range, leaf
from .requirements import from_tables as requirements_from_tables
from .robot import PLANTS
from .robust.curves import DEFAULT_BINS, Axis
from .robust.settings import sensitivity_from_table, worst_from_table
from .schemes import SCHEMES, get_scheme
from .sim import Scenario, make_rollout
from .specs import (
    ConfigError,
    check_keys,
    check_value,
    fmt,
    merge,
    number,
    read_toml,
    set_path,
    suggest,
    unknown_scheme,
    warn,
    with_settings,
)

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
DRAW_KEYS = {"key", "dist", "severity"} | {k for req, opt in DIST_KEYS.values() for k in req | opt}
CURVE_KEYS = {
    "key": "the drawn key whose severity the curve is drawn against",
    "bins": "equal-count bins of a continuous draw (default 10; a grid or choice: its values)",
    "metrics": "metrics that get a curve (default: the plot metrics and the requirement metrics)",
    "baseline": "grid axes: compare each cell with the cell at this value, draw by draw",
}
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
    "tune": "tune every scheme first, then compare at default and tuned gains (compare.py)",
    "requirement": "array of requirements ([[requirement]]): metric, max or min, p (probability)",
    "worst": "the worst-case search of `nwmr worst`: metric or requirement, budget, ...",
    "sensitivity": "method = rank (rank correlations) or sobol (Sobol indices: n_base, metrics)",
    "curve": "array of degradation curves ([[curve]]): key, bins, metrics, baseline",
    **{f.name: f.metadata["doc"] for f in dataclasses.fields(SweepSettings)},
}
PLOT_KEYS = {"metrics": "metrics to draw figures for", "bins": "histogram bins"}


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
    tune: Any = None  # compare.TunePlan of a [tune] table (compare.planned sets it)
    requirements: tuple = ()  # requirements.Requirement of each [[requirement]]
    worst: Any = None  # robust.settings.WorstSettings of a [worst] table
    sobol: Any = None  # robust.settings.SobolSettings of [sensitivity] method = "sobol"
    curves: tuple = ()  # robust.curves.Axis per severity: grid, severity = true, [[curve]]
    root: str = "."  # the folder `base` and a [tune] table's paths are relative to
    overrides: dict = dataclasses.field(default_factory=dict)  # --set {key: value}, if any
    notes: tuple[str, ...] = ()  # warnings for the reader to show (`load_spec` shows them)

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

    @property
    def tuned(self) -> bool:
        """A tuned comparison: the spec has a [tune] table (compare.py runs it)."""
        return "tune" in self.table

    def with_overrides(self, **kw) -> SweepSpec:
        return dataclasses.replace(self, settings=dataclasses.replace(self.settings, **kw))


# --- reading and validating a spec ---------------------------------------------------------


def load_spec(path: str | Path, overrides: dict | None = None) -> SweepSpec:
    """Read and validate a sweep spec; raise `ConfigError` (one line) on the first problem.

    `overrides`: {dotted key: value} set in the file's table before it is validated (the
    command line's --set); what will silently do nothing (a window after the horizon) is shown
    as a warning."""
    return warn_notes(read(path, overrides=overrides))


def from_any(obj: SweepSpec | str | Path | dict, root: str | Path = ".") -> SweepSpec:
    """A `SweepSpec` from a SweepSpec (returned as is), a spec file's path or a spec table
    (a dict as TOML would give it; `base` relative to `root`), its notes shown as warnings."""
    return obj if isinstance(obj, SweepSpec) else warn_notes(read(obj, root))


def read(
    obj: SweepSpec | str | Path | dict, root: str | Path = ".", overrides: dict | None = None
) -> SweepSpec:
    """`from_any` without showing the notes (a caller that validates more first shows them
    with `warn_notes`)."""
    if isinstance(obj, SweepSpec):
        return obj
    if isinstance(obj, (str, Path)):
        table, source, root = read_toml(obj), str(obj), Path(obj).parent
    elif isinstance(obj, dict):
        table, source = obj, "<sweep spec>"
    else:
        raise TypeError(f"a sweep spec is a SweepSpec, a path or a dict, not {type(obj).__name__}")
    if overrides:
        table = with_settings(table, overrides, source)
    spec = spec_from_table(table, source, root)
    return dataclasses.replace(spec, overrides=dict(overrides or {}))


def warn_notes(spec: SweepSpec) -> SweepSpec:
    """Show `spec`'s notes (what will silently do nothing) as warnings; return it."""
    for message in spec.notes:
        warn(message)
    return spec


def spec_from_table(table: dict, source: str, root: Path | str = ".") -> SweepSpec:
    check_keys(table, SPEC_KEYS, "", source)
    base = table.get("base")
    if not isinstance(base, str):
        raise ConfigError(
            f"{source}: base = {base!r}: must name the base scenario file (relative to the spec)"
        )
    base_path = Path(root) / base
    try:
        base_table = read_toml(base_path)
    except ConfigError as exc:
        raise ConfigError(f"{source}: base = {base!r}: {exc}") from None
    override = table.get("override", {})
    if not isinstance(override, dict):
        raise ConfigError(f"{source}: override = {override!r}: must be a table of keys")
    base_table = merge(base_table, override)

    schemes = table.get("schemes", [base_table.get("scheme", _cfg.DEFAULT_SCHEME)])
    if isinstance(schemes, str):
        schemes = [schemes]
    if not isinstance(schemes, list) or not schemes:
        raise ConfigError(f"{source}: schemes = {schemes!r}: must be a non-empty array of names")
    for i, name in enumerate(schemes):
        if not isinstance(name, str) or name not in SCHEMES:
            raise ConfigError(f"{source}: schemes.{i} = {name!r}: {unknown_scheme(name, SCHEMES)}")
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
        t = merge(base_table, per_scheme.get(name, {}))
        t["scheme"] = name
        tables[name] = t
        configs[name] = _override_errors(t, base_path, name, override, per_scheme, source)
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
    flagged = _severity_flags(_draw_array(table, source), source)
    notes = {}
    for cfg in configs.values():  # one line per problem, not one per scheme
        for m in _cfg.advisories(cfg, skip={d.key for d in draws}):
            notes.setdefault(m.replace(cfg.source, f"{source}: base {base}"), None)
    keys = [d.key for d in draws]
    configs = {n: with_noise(c, keys, settings.seed) for n, c in configs.items()}
    names = _common_metrics(configs)
    plot_metrics, bins = _plots(table.get("plots", {}), source, configs, names)
    reqs = _requirements(table.get("requirement"), source, configs, names)
    worst, sobol = _robust(table, source, configs, names, reqs, plot_metrics)
    curves = _curves(table.get("curve"), draws, flagged, source, configs, names)
    spec = SweepSpec(
        source,
        table,
        base,
        configs,
        draws,
        settings,
        plot_metrics,
        bins,
        requirements=reqs,
        worst=worst,
        sobol=sobol,
        curves=curves,
        notes=tuple(notes),
    )
    spec = asking(spec, asked_metrics(spec))
    # a [tune] table (a tuned comparison) is validated by compare.planned, the layer that
    # knows tune specs: nwmr_jax.load_sweep_spec and `nwmr sweep` read specs through it
    return dataclasses.replace(spec, root=str(root))


def _override_errors(
    t: dict, base_path: Path, name: str, override: dict, per_scheme: dict, source: str
) -> RunConfig:
    """Scheme `name`'s config; a problem that the override (or scheme_override) brought in is
    reported against the spec with its full key path (`override.sim.horizn`)."""
    src = f"{base_path} (scheme {name})"
    try:
        return _cfg.from_table(t, src, quiet=True)
    except ConfigError as exc:
        msg = str(exc)
        rest = msg[len(src) + 2 :] if msg.startswith(f"{src}: ") else msg
        kp = rest.split(" ", 1)[0].rstrip(":")
        for prefix, table in ((f"scheme_override.{name}", per_scheme.get(name, {})),
                              ("override", override)):  # fmt: skip
            if _has_path(table, kp):
                raise ConfigError(f"{source}: {prefix}.{rest}") from None
        raise


def _has_path(table: Any, kp: str) -> bool:
    node = table
    for part in kp.split("."):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            return False
    return True


def asked_metrics(spec: SweepSpec) -> tuple[str, ...]:
    """The metrics a sweep spec asks for: its [plots] metrics, its requirements', curves',
    [worst] and [sensitivity] metrics and its [tune] objective's."""
    tune = spec.table.get("tune")
    objective = tune.get("objective") if isinstance(tune, dict) else None
    return (
        *spec.plot_metrics,
        *(r.metric for r in spec.requirements),
        *(m for a in spec.curves for m in a.metrics),
        *((spec.worst.metric,) if spec.worst is not None else ()),
        *(spec.sobol.metrics if spec.sobol is not None else ()),
        *(objective if isinstance(objective, dict) else ()),
    )


def asking(spec: SweepSpec, metric_names) -> SweepSpec:
    """`spec` with every scheme compiling the metric groups that `metric_names` ask for
    (`SimSpec.asking`): a metric on demand (com_*) only where one of its names is asked for."""
    configs = {
        n: dataclasses.replace(c, spec=c.spec.asking(metric_names)) for n, c in spec.configs.items()
    }
    return dataclasses.replace(spec, configs=configs)


# the sensor-noise stream of a draw: set by the sweep to the global draw index, never drawn
NOISE_DRAW = "sensors.draw"
SET_BY_SWEEP = {NOISE_DRAW: "the global draw index", "sensors.seed": "the sweep's seed"}


def with_noise(cfg: RunConfig, keys, seed: int) -> RunConfig:
    """`cfg` with the measurement-model parts its drawn `sensors.*` keys need compiled in and
    the noise seed set to the sweep's `seed` (the noise of draw d then depends only on
    (seed, d, step, channel), as `nwmr run` with sensors.seed = seed, sensors.draw = d)."""
    spec = dataclasses.replace(cfg.spec, sensors=cfg.spec.sensors.with_keys(keys))
    sensors = dataclasses.replace(cfg.scenario.sensors, seed=seed)
    scenario = dataclasses.replace(cfg.scenario, sensors=sensors)
    return dataclasses.replace(cfg, spec=spec, scenario=scenario)


def noise_keys(cfg: RunConfig) -> tuple[str, ...]:
    """The leaves the sweep sets per draw besides the drawn ones: the noise stream index."""
    return (NOISE_DRAW,) if cfg.spec.sensors.noise else ()


def noise_values(cfg: RunConfig, draw_index) -> dict[str, np.ndarray]:
    """{NOISE_DRAW: the global draw indices} where `cfg` has sensor noise, else {}: each draw
    its own noise stream (sweep chunks, tune objectives and held-out checks alike)."""
    if not noise_keys(cfg):
        return {}
    return {NOISE_DRAW: np.asarray(draw_index).astype(np.int32)}


def _settings(table: dict, source: str) -> SweepSettings:
    kwargs = {}
    for f in dataclasses.fields(SweepSettings):
        if f.name in table:
            kwargs[f.name] = check_value(table[f.name], f.default, f.metadata, f.name, source)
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
    if head == "detection":
        raise ConfigError(
            f"{source}: {kp} = {key!r}: the [detection] settings cannot be drawn; the ROC grid "
            "(detection.<estimate>.roc_low, roc_high, roc_n) already runs every threshold of "
            "a sweep (detection.csv: p_fa, p_d per threshold); set hold, window or t_start in "
            "override, or one sweep per value"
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
                    f"{source}: {kp} = {key!r}: unknown key{suggest(part, fields)} in "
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


def _draw(d: dict, path: str, configs: dict[str, RunConfig], source: str) -> Draw:
    check_keys(d, DRAW_KEYS, path, source)
    key = d.get("key")
    if isinstance(key, str) and key in SET_BY_SWEEP:
        raise ConfigError(
            f"{source}: {path}.key = {key!r}: set by the sweep ({SET_BY_SWEEP[key]}); "
            f"it cannot be drawn"
        )
    metas = [resolve(c.scenario, key, f"{path}.key", source) for c in configs.values()]
    whole = _cfg.WHOLE.get(key)
    dist = d.get("dist")
    if not isinstance(dist, str) or dist not in DIST_KEYS:
        raise ConfigError(
            f"{source}: {path}.dist = {dist!r}: unknown distribution"
            f"{suggest(dist, DIST_KEYS)}; allowed: {', '.join(DIST_KEYS)}"
        )
    required, optional = DIST_KEYS[dist]
    params = {k: v for k, v in d.items() if k not in ("key", "dist", "severity")}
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
        values = tuple(number(v, f"{path}.values.{j}", source) for j, v in enumerate(raw))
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
            lo, hi = (number(params[k], f"{path}.{k}", source) for k in ("low", "high"))
            _ordered(lo, hi, path, source)
            values = tuple(float(v) for v in np.linspace(lo, hi, num))
    else:
        args = {
            k: number(v, f"{path}.{k}", source)
            for k, v in params.items()
            if k not in ("values", "weights")
        }
    if dist == "choice":
        w = params.get("weights", [1.0] * len(values))
        if not isinstance(w, list) or len(w) != len(values):
            raise ConfigError(
                f"{source}: {path}.weights = {w!r}: must be an array of {len(values)} numbers"
            )
        weights = tuple(number(v, f"{path}.weights.{j}", source) for j, v in enumerate(w))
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
    if whole and (dist not in ("choice", "grid") or any(v != round(v) for v in values)):
        raise ConfigError(
            f"{source}: {path}: {key} must be {whole}; draw it from dist = 'choice' or "
            "'grid' with whole values"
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
                f"[{fmt(lo)}, {fmt(hi)}], which leaves the key's allowed range "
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
        raise ConfigError(
            f"{source}: {path}.low = {fmt(lo)}: must be below {path}.high = {fmt(hi)}"
        )


def _cross_check(draws: tuple[Draw, ...], tables: dict, source: str) -> None:
    """Config cross-checks with each draw at the ends of its support (finite ends only)."""
    for i, d in enumerate(draws):
        lo, hi = d.support()
        for value in (lo, hi, d.typical()):
            if math.isinf(value):
                continue
            for name, t in tables.items():
                try:
                    _cfg.from_table(set_path(t, d.key, value), "", quiet=True)
                except ConfigError as exc:
                    raise ConfigError(
                        f"{source}: draw.{i}: {d.key} = {fmt(value)} (an end of its support) "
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


def _common_metrics(configs: dict) -> list[str]:
    """The metrics every compared scheme's plant has (com_*: all on the torque plant)."""
    plants = [PLANTS[get_scheme(c.spec.scheme).plant] for c in configs.values()]
    return [
        n
        for n in _metrics.names(plant=plants[0])
        if all(n in _metrics.names(plant=q) for q in plants[1:])
    ]


def _plots(table: Any, source: str, configs: dict, names: list[str]) -> tuple[tuple[str, ...], int]:
    """The [plots] table, its metrics among `names` (`_common_metrics`); observer metrics
    are looked up in the `configs`' rollouts when one is asked for."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: plots = {table!r}: must be a table")
    check_keys(table, PLOT_KEYS, "plots", source)
    ms = table.get("metrics", list(DEFAULT_PLOT_METRICS))
    if not isinstance(ms, list):
        raise ConfigError(f"{source}: plots.metrics = {ms!r}: must be an array of metric names")
    traced = False
    for j, m in enumerate(ms):
        if isinstance(m, str) and m not in names and not traced:
            names, traced = names + _estimation_metrics(configs), True  # only when asked for
        if m not in names or m == "diverged":
            raise ConfigError(
                f"{source}: plots.metrics.{j} = {m!r}: unknown metric{suggest(m, names)}; "
                f"allowed: {', '.join(n for n in names if n != 'diverged')}"
            )
    bins = table.get("bins", 40)
    if isinstance(bins, bool) or not isinstance(bins, int) or not 1 <= bins <= 1000:
        raise ConfigError(f"{source}: plots.bins = {bins!r}: must be an integer in [1, 1000]")
    return tuple(ms), bins


def _requirements(raw: Any, source: str, configs: dict, names: list[str]) -> tuple:
    """The [[requirement]] tables; the observer metrics are traced only when one names a
    metric that is not a tracking metric."""
    if raw is None:
        return ()
    names = list(names)
    asked = [r.get("metric") for r in raw if isinstance(r, dict)] if isinstance(raw, list) else []
    if any(isinstance(m, str) and m not in names for m in asked):
        names = names + _estimation_metrics(configs)
    return requirements_from_tables(raw, names, source)


def _robust(table: dict, source: str, configs: dict, names: list[str], reqs: tuple, plot_metrics):
    """The [worst] and [sensitivity] tables (robust.settings); observer metrics are traced
    only when one of them names a metric that is not a tracking metric."""
    names = list(names)
    worst, sens = table.get("worst"), table.get("sensitivity")
    asked = [worst.get("metric")] if isinstance(worst, dict) else []
    if isinstance(sens, dict) and isinstance(sens.get("metrics"), list):
        asked += sens["metrics"]
    if any(isinstance(m, str) and m not in names for m in asked):
        names = names + _estimation_metrics(configs)
    return (
        worst_from_table(worst, names, reqs, plot_metrics, source),
        sensitivity_from_table(sens, names, plot_metrics, source),
    )


def _severity_flags(raw: list, source: str) -> list[bool]:
    """Each [[draw]]'s `severity` (default false): its key is an axis of degradation curves
    and tolerance margins."""
    out = []
    for i, d in enumerate(raw):
        v = d.get("severity", False)
        if not isinstance(v, bool):
            raise ConfigError(f"{source}: draw.{i}.severity = {v!r}: must be true or false")
        out.append(v)
    return out


def _curves(
    raw: Any, draws: tuple, flagged: list[bool], source: str, configs: dict, names: list[str]
):
    """The severity axes (robust.curves.Axis), in draw order: every grid axis, every draw
    with `severity = true` and every key of a [[curve]] table (whose settings it takes)."""
    if raw is None:
        raw = []
    if not isinstance(raw, list) or not all(isinstance(c, dict) for c in raw):
        raise ConfigError(f"{source}: curve = {raw!r}: must be an array of tables ([[curve]])")
    by_key = {d.key: d for d in draws}
    tables: dict[str, tuple[int, dict]] = {}
    for i, c in enumerate(raw):
        path = f"curve.{i}"
        check_keys(c, CURVE_KEYS, path, source)
        key = c.get("key")
        if key not in by_key:
            raise ConfigError(
                f"{source}: {path}.key = {key!r}: not a drawn key{suggest(key, by_key)}; "
                f"drawn: {', '.join(by_key) or 'none'}"
            )
        if key in tables:
            raise ConfigError(f"{source}: {path}.key = {key!r}: has a curve already")
        tables[key] = (i, c)
    axes = []
    for d, flag in zip(draws, flagged, strict=True):
        if not (d.is_grid or flag or d.key in tables):
            continue
        discrete = d.dist in ("grid", "choice")
        i, c = tables.get(d.key, (None, {}))
        path = f"curve.{i}"
        bins = c.get("bins", DEFAULT_BINS)
        if "bins" in c:
            if discrete:
                raise ConfigError(
                    f"{source}: {path}.bins = {bins!r}: {d.key} is drawn from {d.dist}, whose "
                    "bins are its values; remove bins"
                )
            if isinstance(bins, bool) or not isinstance(bins, int) or not 2 <= bins <= 100:
                raise ConfigError(
                    f"{source}: {path}.bins = {bins!r}: must be an integer in [2, 100]"
                )
        metrics = ()
        if "metrics" in c:
            ms = c["metrics"]
            if not isinstance(ms, list) or not ms:
                raise ConfigError(
                    f"{source}: {path}.metrics = {ms!r}: must be a non-empty array of metric names"
                )
            metrics = _metric_names(ms, f"{path}.metrics", source, configs, names)
        baseline = None
        if "baseline" in c:
            baseline = number(c["baseline"], f"{path}.baseline", source)
            if not d.is_grid:
                raise ConfigError(
                    f"{source}: {path}.baseline = {fmt(baseline)}: only a grid axis has cells to "
                    f"compare; {d.key} is drawn from {d.dist}"
                )
            if baseline not in d.values:
                raise ConfigError(
                    f"{source}: {path}.baseline = {fmt(baseline)}: not a value of the grid; "
                    f"allowed: {', '.join(fmt(v) for v in d.values)}"
                )
        axes.append(Axis(d.key, bins, discrete, d.is_grid, metrics, baseline))
    return tuple(axes)


def _metric_names(
    ms: list, path: str, source: str, configs: dict, names: list[str]
) -> tuple[str, ...]:
    """`ms` checked against the metrics every compared scheme returns (observer metrics looked
    up only when one is asked for)."""
    names = list(names)
    traced = False
    for j, m in enumerate(ms):
        if isinstance(m, str) and m not in names and not traced:
            names, traced = names + _estimation_metrics(configs), True
        if m not in names or m == "diverged":
            raise ConfigError(
                f"{source}: {path}.{j} = {m!r}: unknown metric{suggest(m, names)}; "
                f"allowed: {', '.join(n for n in names if n != 'diverged')}"
            )
    return tuple(ms)


def _estimation_metrics(configs: dict) -> list[str]:
    """The observer metrics (`<estimate>_est_rms`, ...) every compared scheme returns (a
    figure needs the metric for each scheme): the rollouts' output names, traced without
    computing (jax.eval_shape)."""
    known, out = set(_metrics.names(True)), None
    for cfg in configs.values():
        m, _ = jax.eval_shape(make_rollout(cfg.spec, record=False), cfg.scenario)
        mine = [k for k in m if k not in known]
        out = mine if out is None else [k for k in out if k in mine]
    return out or []


# --- describing -------------------------------------------------------------------------------


def describe(spec: SweepSpec) -> list[dict]:
    return [
        {"key": d.key, "dist": d.dist, **d.args}
        | ({"values": list(d.values)} if d.values else {})
        | ({"weights": list(d.weights)} if d.weights else {})
        for d in spec.draws
    ]
