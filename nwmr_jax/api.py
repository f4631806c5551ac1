"""The notebook-facing helpers: scenarios in code, leaves by key, one run, batches of draws.

Everything here validates the way a TOML file is validated (`config.build`, `specs`,
`sweep_spec.resolve`): a wrong key, type or range is one line of `ConfigError` naming the
call, the key, the value and what is allowed. The jitted core is untouched: `simulate` jits
`sim.make_rollout`, `batch` returns the scenario and `in_axes` for a `jit(vmap(...))` of
your own.

    >>> import nwmr_jax as nw
    >>> p = nw.scenario("kanayama", {"initial.dy": 0.2})
    >>> res = nw.simulate(p, horizon=6.0)
    >>> res.metrics["pos_max"] < 0.2          # the error after t_settle = 5 s
    True
"""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from . import compile_cache
from . import config as _config
from . import sweep_spec as _sweep_spec
from .batching import batch_axes, batched_scenario
from .compare import load as load_spec
from .compare import planned
from .diverged import masked
from .dtype import float_dtype
from .metrics import MetricParams
from .params import allowed_range, in_range
from .plugins import load_entry_points
from .results import signals_frame
from .schemes import SCHEMES, Scheme, get_scheme
from .sensors import spec_for
from .sim import Scenario, SimSpec, make_rollout
from .specs import ConfigError, check_value, merge, unknown_scheme, warn
from .tuning import spec as _tune_spec

DEFAULT_SCHEME = _config.DEFAULT_SCHEME


class Result(NamedTuple):
    """One recorded run: its metrics (floats), its signals (one row per recorded step), the
    `SimSpec` it ran with and its scenario; `figure()` draws it (`nwmr run`'s run.png)."""

    metrics: dict[str, float]
    signals: pd.DataFrame
    spec: SimSpec
    scenario: Scenario

    def figure(self, title: str = ""):
        """The matplotlib Figure of this run (path, errors, velocities, inputs, estimates)."""
        # deferred: matplotlib, only when a figure is drawn
        from .plots import run_figure, run_info

        return run_figure(self.signals, run_info(self, title))


# --- scenarios ------------------------------------------------------------------------------


def scenario(
    scheme: str | Scheme = DEFAULT_SCHEME, overrides: dict | None = None, /, **tables: Any
) -> Scenario:
    """The `Scenario` of `scheme` with its default gains and model, changed by `overrides`.

    `overrides` maps dotted keys ("gains.kinematic.k_x") or top-level tables to values;
    `tables` are top-level tables as keyword arguments (`initial={"dy": 0.3}`,
    `faults=[{"t_on": 8.0, "w_a": 0.5}]`). Keys, types, ranges and the rules across keys are
    those of a config file (`nwmr keys`), with the same `ConfigError` messages. The run's
    structure (dt, horizon) is not part of a scenario: give it to `simulate` or `sim_spec`.

    >>> from nwmr_jax import scenario
    >>> p = scenario("kanayama_pi", {"gains.kinematic.k_x": 3.0}, initial={"dy": 0.3})
    >>> p.gains.kinematic.k_x, p.gains.kinematic.k_y, p.initial.dy
    (3.0, 10.0, 0.3)
    >>> scenario("kanayama_pi", {"gains.kinematic.k_x": -1.0})
    Traceback (most recent call last):
    ...
    nwmr_jax.specs.ConfigError: scenario(): gains.kinematic.k_x = -1.0: out of range; allowed: > 0
    """
    source = "scenario()"
    load_entry_points()
    s = _resolve_scheme(scheme, source)
    table: dict = {}
    for key, value in (overrides or {}).items():
        table = merge(table, _nested(key, value, source))
    for key, value in tables.items():
        table = merge(table, {key: value})
    for head in ("scheme", "sim", "detection"):
        if head in table:
            raise ConfigError(
                f"{source}: {head}: is the run's structure, not the scenario's; give dt and "
                "horizon to simulate(...) or sim_spec(...), a [detection] table in a config "
                "(load_config)"
            )
    sensors = table.get("sensors")
    if isinstance(sensors, dict) and "delay_max" not in sensors:
        # the delay buffer is static structure that simulate/sim_spec size from sensors.delay
        d = sensors.get("delay")
        if isinstance(d, (int, float)) and not isinstance(d, bool) and d >= 0 and d == int(d):
            table["sensors"] = {**sensors, "delay_max": int(d)}
    table["scheme"] = s.name
    return _config.from_table(_plain(table, source), source, scheme=s).scenario


def sim_spec(
    scheme: str | Scheme = DEFAULT_SCHEME,
    *,
    dt: float = 0.001,
    horizon: float = 45.0,
    substeps: int = 1,
    record_every: int = 1,
    scenario: Scenario | None = None,
) -> SimSpec:
    """The static structure of a run, checked as a config's [sim] table.

    `scenario`: the scenario the spec will run, whose measurement model (`sensors.*`: which
    of noise, bias, encoder ticks and delay are compiled in, and the delay buffer) the spec
    takes; without it the measurement is exact (every sensor part off).

    >>> from nwmr_jax import sim_spec
    >>> sim_spec("kanayama", horizon=2.0).n_steps
    2000
    >>> sim_spec("kanayama", dt=0.001, horizon=0.0105)
    Traceback (most recent call last):
    ...
    nwmr_jax.specs.ConfigError: sim_spec(): sim.horizon = 0.0105: must be a whole number of sim.dt = 0.001
    """  # noqa: E501
    source = "sim_spec()"
    load_entry_points()
    s = _resolve_scheme(scheme, source)
    table = {"dt": dt, "horizon": horizon, "substeps": substeps, "record_every": record_every}
    sim = _config.build(_config.SimSettings, _plain(table, source), "sim", source)
    spec = _config.make_spec(sim, s.name if SCHEMES.get(s.name) is s else s, source)
    if scenario is None:
        return spec
    # the measurement model's static parts, from the scenario's numbers (as a config does)
    delay_max = int(np.max(np.asarray(scenario.sensors.delay)))
    return dataclasses.replace(spec, sensors=spec_for(scenario.sensors, delay_max))


def load_config(path_or_table: str | Path | dict) -> _config.RunConfig:
    """A scenario file (or its parsed table) as a validated `RunConfig` (`.spec`, `.scenario`).

    >>> from nwmr_jax import load_config
    >>> cfg = load_config({"scheme": "kanayama", "sim": {"horizon": 10.0}})
    >>> cfg.spec.n_steps, cfg.scenario.gains.k_x
    (10000, 2.0)
    """
    load_entry_points()
    if isinstance(path_or_table, dict):
        return _config.from_table(path_or_table, "<table>")
    return _config.load(path_or_table)


def load_sweep_spec(path_or_table: str | Path | dict, root: str | Path = "."):
    """A sweep spec file (or its parsed table, `base` relative to `root`) as a `SweepSpec`.

    >>> from nwmr_jax import load_sweep_spec
    >>> load_sweep_spec({"base": "no_such.toml"})
    Traceback (most recent call last):
    ...
    nwmr_jax.specs.ConfigError: <sweep>: base = 'no_such.toml': no_such.toml: no such file
    """
    load_entry_points()
    if isinstance(path_or_table, dict):
        return planned(_sweep_spec.spec_from_table(path_or_table, "<sweep>", root))
    return load_spec(path_or_table, root)


def load_tune_spec(path_or_table: str | Path | dict, root: str | Path = "."):
    """A tune spec file (or its parsed table, `base` relative to `root`) as a `TuneSpec`.

    >>> from nwmr_jax import load_tune_spec
    >>> load_tune_spec({"base": "no_such.toml"})
    Traceback (most recent call last):
    ...
    nwmr_jax.specs.ConfigError: <tune>: base = 'no_such.toml': no_such.toml: no such file
    """
    return _load_spec(path_or_table, root, "<tune>", _tune_spec)


def _load_spec(path_or_table: Any, root: Any, source: str, reader: Any) -> Any:
    """`reader.spec_from_table` of a dict, `reader.load_spec` of a path (a spec module)."""
    load_entry_points()
    if isinstance(path_or_table, dict):
        return reader.spec_from_table(path_or_table, source, root)
    return reader.load_spec(path_or_table)


# --- leaves by key --------------------------------------------------------------------------


def get_leaf(p: Scenario, key: str) -> Any:
    """The scenario leaf at dotted `key` ("gains.kinematic.k_x", "faults.0.t_on").

    >>> from nwmr_jax import get_leaf, scenario
    >>> get_leaf(scenario("kanayama_pi"), "gains.inner.kp_v") > 0
    True
    >>> get_leaf(scenario("kanayama_pi"), "gains.kinematic.kx")
    Traceback (most recent call last):
    ...
    nwmr_jax.specs.ConfigError: get_leaf(): key = 'gains.kinematic.kx': unknown key (did you mean 'k_x'?) in gains.kinematic; allowed here: k_theta, k_x, k_y
    """  # noqa: E501
    _leaf_meta(p, key, "get_leaf()")
    node: Any = p
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, tuple) else getattr(node, part)
    return node


def with_leaf(p: Scenario, key: str, value: Any) -> Scenario:
    """A copy of `p` with the leaf at dotted `key` set to `value`.

    A concrete value is checked against the key's type and range (a NumPy array elementwise,
    for batches); a traced value (inside `jax.grad`, `jit`, `vmap`) is set as it is, so that
    `with_leaf` is how a gain becomes a differentiable argument.

    >>> import jax
    >>> import nwmr_jax as nw
    >>> p = nw.scenario("kanayama", {"initial.dy": 0.2})
    >>> nw.with_leaf(p, "gains.k_x", 5.0).gains.k_x
    5.0
    >>> rollout = nw.make_rollout(nw.sim_spec("kanayama", horizon=6.0))
    >>> cost = lambda k: rollout(nw.with_leaf(p, "gains.k_y", k))[0]["pos_iae"]
    >>> bool(jax.grad(cost)(10.0) < 0)  # more lateral gain, less error
    True
    """
    meta = _leaf_meta(p, key, "with_leaf()")
    value = _checked(value, get_leaf(p, key), meta, key, "with_leaf()")
    return _replace(p, key.split("."), value)


def batch(p: Scenario, values: dict[str, Any]) -> tuple[Scenario, Any]:
    """`(p_batched, in_axes)` for a `jit(vmap(rollout, in_axes=(in_axes,)))` of your own.

    `values` maps dotted keys to 1-D arrays of one length n (one entry per draw); every other
    leaf stays unbatched (None in `in_axes`), so it is computed once per step for all draws.

    >>> import jax, numpy as np
    >>> import nwmr_jax as nw
    >>> p = nw.scenario("kanayama")
    >>> pb, axes = nw.batch(p, {"initial.dy": np.array([0.1, 0.2, 0.4])})
    >>> rollout = nw.make_rollout(nw.sim_spec("kanayama", horizon=6.0))
    >>> m, _ = jax.jit(jax.vmap(rollout, in_axes=(axes,)))(pb)
    >>> m["pos_iae"].shape, bool(m["pos_iae"][0] < m["pos_iae"][1] < m["pos_iae"][2])
    ((3,), True)
    """
    source = "batch()"
    if not isinstance(values, dict) or not values:
        raise ConfigError(f"{source}: values = {values!r}: must map dotted keys to 1-D arrays")
    n = None
    out = {}
    for key, v in values.items():
        meta = _leaf_meta(p, key, source)
        a = np.asarray(v) if not isinstance(v, jax.core.Tracer) else v
        if a.ndim != 1 or a.shape[0] < 1:
            raise ConfigError(
                f"{source}: {key}: an array of shape {tuple(a.shape)}; allowed: 1-D, one value "
                "per draw"
            )
        if n is not None and a.shape[0] != n:
            raise ConfigError(
                f"{source}: {key}: {a.shape[0]} values, the other keys have {n}; allowed: one "
                "length for every key"
            )
        n = a.shape[0]
        current = get_leaf(p, key)
        dtype = jnp.int32 if isinstance(current, int) else float_dtype()  # sensors.seed, .draw
        out[key] = jnp.asarray(_checked(a, current, meta, key, source), dtype)
    return batched_scenario(p, out), batch_axes(p, out)


# --- one run --------------------------------------------------------------------------------


def simulate(
    p: Scenario | _config.RunConfig,
    spec: SimSpec | str | Scheme | None = None,
    /,
    *,
    dt: float = 0.001,
    horizon: float = 45.0,
    substeps: int = 1,
    record_every: int = 1,
) -> Result:
    """Run `p` once, recorded: its metrics and a DataFrame of its signals.

    `spec` is a `SimSpec`, or the scheme (a name or a `Scheme`) with `dt`, `horizon`,
    `substeps`, `record_every` as keywords; without it, the scheme is the registered one whose
    gains `p` holds. A `RunConfig` (`load_config`) brings its own spec. The scenario is checked
    against the spec as a config is (the scheme's checks, `metrics.t_settle < horizon`); the
    default t_settle (5 s) at or after a short horizon is moved to half the horizon with a
    warning, as `nwmr run` does for a config that does not set it. The
    jitted rollout is kept per spec and scheme, so a second call with new numbers does not
    compile again.

    >>> import nwmr_jax as nw
    >>> res = nw.simulate(nw.scenario("kanayama", {"initial.dy": 0.2}), horizon=6.0)
    >>> first = res.signals.iloc[0]
    >>> len(res.signals), round(float(first.y - first.y_ref), 6)
    (6000, 0.2)
    >>> sorted(k for k in res.metrics if k.startswith("pos_"))[:3]
    ['pos_iae', 'pos_ise', 'pos_mae']
    """
    source = "simulate()"
    load_entry_points()
    compile_cache.enable()
    if isinstance(p, _config.RunConfig):
        spec = p.spec if spec is None else spec
        p = p.scenario
    if not isinstance(p, Scenario):
        raise ConfigError(f"{source}: p: a {type(p).__name__}; allowed: a Scenario (scenario())")
    if not isinstance(spec, SimSpec):
        scheme = _infer_scheme(p, source) if spec is None else spec
        kw = {"dt": dt, "horizon": horizon, "substeps": substeps, "record_every": record_every}
        spec = sim_spec(scheme, **kw, scenario=p)
    s = _resolve_scheme(spec.scheme, source)
    if not isinstance(p.gains, s.gains):
        raise ConfigError(
            f"{source}: gains: a {type(p.gains).__name__}; scheme {s.name!r} takes "
            f"{s.gains.__name__} (scenario({s.name!r}) fills them in)"
        )
    p = _settle(p, spec, source)
    _config.check_scenario(p, spec, s, source)
    m, sig = _recorded(spec, s)(p)
    # a diverged run has no metric values: NaN, never its frozen partial sums (diverged.py)
    metrics = masked({k: np.asarray(v).item() for k, v in m.items()})
    return Result(metrics, signals_frame(sig), spec, p)


def _settle(p: Scenario, spec: SimSpec, source: str) -> Scenario:
    """`p` with the default `metrics.t_settle` moved below a short horizon (half of it), with
    a warning, as a config file's is (`config.advisories`); a t_settle other than the
    default is the user's and is checked, not moved. (A scenario does not record whether
    its t_settle was set: one set to the default value is moved too, and the warning says
    so.)"""
    default = MetricParams().t_settle
    t = p.metrics.t_settle
    if isinstance(t, jax.core.Tracer) or float(np.max(t)) < spec.horizon or np.any(t != default):
        return p
    new = spec.horizon / 2
    warn(
        f"{source}: metrics.t_settle: the default {default:g} s is not below the horizon "
        f"{spec.horizon:g} s; using {new:g} s (half the horizon); set metrics.t_settle below "
        "the horizon to choose another"
    )
    return dataclasses.replace(p, metrics=dataclasses.replace(p.metrics, t_settle=new))


_ROLLOUTS: collections.OrderedDict = collections.OrderedDict()
_MAX_ROLLOUTS = 16


def _recorded(spec: SimSpec, scheme: Scheme):
    """`jit(make_rollout(spec, record=True))`, kept for the last few (spec, scheme) pairs."""
    key = (spec, scheme)
    if key in _ROLLOUTS:
        _ROLLOUTS.move_to_end(key)
        return _ROLLOUTS[key]
    f = jax.jit(make_rollout(spec, record=True))
    _ROLLOUTS[key] = f
    while len(_ROLLOUTS) > _MAX_ROLLOUTS:
        _ROLLOUTS.popitem(last=False)
    return f


# --- helpers --------------------------------------------------------------------------------


def _resolve_scheme(scheme: Any, source: str) -> Scheme:
    if isinstance(scheme, Scheme):
        return scheme
    if not isinstance(scheme, str) or scheme not in SCHEMES:
        raise ConfigError(f"{source}: scheme = {scheme!r}: {unknown_scheme(scheme, SCHEMES)}")
    return get_scheme(scheme)


def _infer_scheme(p: Scenario, source: str) -> Scheme:
    found = [s for s in SCHEMES.values() if type(p.gains) is s.gains]
    if len(found) != 1:
        which = ", ".join(s.name for s in found) or "none"
        raise ConfigError(
            f"{source}: scheme: not given, and the registered schemes with gains "
            f"{type(p.gains).__name__} are {which}; pass the scheme: simulate(p, 'name', ...)"
        )
    return found[0]


def _nested(key: Any, value: Any, source: str) -> dict:
    if not isinstance(key, str) or not key or any(not k for k in key.split(".")):
        raise ConfigError(f"{source}: {key!r}: must be a dotted key, e.g. 'initial.dy'")
    parts = key.split(".")
    if any(part.isdigit() for part in parts):
        raise ConfigError(
            f"{source}: {key}: windows are given as a list of tables (faults=[{{...}}]); set "
            "one window's key afterwards with with_leaf(p, key, value)"
        )
    out: Any = value
    for part in reversed(parts):
        out = {part: out}
    return out


def _plain(obj: Any, source: str) -> Any:
    """Tables with NumPy scalars and 0-d arrays as Python numbers (what TOML would give)."""
    if isinstance(obj, dict):
        return {k: _plain(v, source) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, source) for v in obj]
    if isinstance(obj, jax.core.Tracer):
        raise ConfigError(
            f"{source}: a traced value: scenarios are built from numbers; set a traced leaf "
            "with with_leaf(p, key, value)"
        )
    if isinstance(obj, (np.generic, np.ndarray, jax.Array)) and np.ndim(obj) == 0:
        return np.asarray(obj).item()
    return obj


def _leaf_meta(p: Any, key: Any, source: str) -> dict:
    head = key.split(".")[0] if isinstance(key, str) else None
    if head in ("sim", "scheme"):
        raise ConfigError(
            f"{source}: key = {key!r}: `{head}` is the run's structure, not a scenario leaf; "
            "give it to simulate(...) or sim_spec(...)"
        )
    return _sweep_spec.resolve(p, key, "key", source)


def _checked(value: Any, current: Any, meta: dict, key: str, source: str) -> Any:
    """`value` checked against the leaf's type and range where it is concrete."""
    if isinstance(value, jax.core.Tracer):
        return value
    if np.ndim(value) == 0 and not isinstance(value, (np.ndarray, jax.Array)):
        default = current if isinstance(current, (int, float)) else 0.0
        return check_value(_plain(value, source), default, meta, key, source)
    a = np.asarray(value)
    if a.dtype.kind not in "iuf":
        raise ConfigError(f"{source}: {key}: an array of {a.dtype}; allowed: numbers")
    bad = [x for x in a.ravel().tolist() if not in_range(float(x), meta)]
    if bad:
        raise ConfigError(
            f"{source}: {key} = {bad[0]!r}: out of range; allowed: {allowed_range(meta)}"
        )
    return value


def _replace(node: Any, parts: list[str], value: Any) -> Any:
    if not parts:
        return value
    head, rest = parts[0], parts[1:]
    if isinstance(node, tuple):
        i = int(head)
        return (*node[:i], _replace(node[i], rest, value), *node[i + 1 :])
    return dataclasses.replace(node, **{head: _replace(getattr(node, head), rest, value)})
