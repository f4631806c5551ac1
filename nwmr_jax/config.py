"""TOML scenario files -> a validated `RunConfig` (static `SimSpec` + leaf-only `Scenario`).

Every key is a field of a parameter dataclass with a default, a one-line doc and an allowed
range (`params.leaf`); `key_reference()` prints them all. Anything wrong (an unknown key, a
wrong type, a value out of range, t_on >= t_off, a file that is not TOML) raises
`ConfigError` with one line naming the file, the key path, the value and what is allowed.

Layout of a scenario file (every table optional, defaults shown by `nwmr keys`):

    scheme = "kanayama_pi"
    [sim]          dt, horizon, substeps, record_every
    [reference]    kind = "figure8" | "circle" | "line" | "sine", then that path's keys
    [model]        kind = "dc_servo" | "pioneer", then that model's keys (nominal values)
    [uncertainty]  how the true plant differs from [model]
    [limits] [initial] [metrics]
    [gains]        the scheme's gains (sub-tables for nested groups, e.g. [gains.inner])
    [[faults]]     any number of fault windows
    [[disturbances]] any number of disturbance windows
    [sensors]      measurement model: noise, biases, encoder ticks, delay (all off by default)
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from . import sensors as sensor_model
from .controllers.kinematic import VelocityLimits
from .disturbances import DisturbanceWindow, Uncertainty
from .faults import FaultWindow
from .metrics import DERIVED, DetectionSpec, DetectorParams, MetricParams
from .params import allowed_range, leaf
from .references import REFERENCES
from .robot import MODELS, PLANTS
from .schemes import CHECKS, SCHEMES, Scheme
from .sim import InitialCondition, Scenario, SimSpec, scheme_estimates
from .specs import (
    ConfigError,
    check_keys,
    check_value,
    fmt,
    read_toml,
    suggest,
    unknown_scheme,
    warn,
    with_settings,
)

MAX_STEPS = 2**31 - 1  # the scan's step index is an int32


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """The [sim] table: static structure of the run."""

    dt: float = leaf(0.001, "control period; the command is held over it", gt=0, le=0.1, unit="s")
    horizon: float = leaf(45.0, "simulated time T (a whole number of dt)", gt=0, unit="s")
    substeps: int = leaf(1, "RK4 steps per control period", ge=1, le=1000)
    record_every: int = leaf(1, "`nwmr run` records every n-th step (must divide T/dt)", ge=1)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    source: str
    spec: SimSpec
    scenario: Scenario
    table: dict  # the TOML table as read, for manifests


TOP_KEYS = {
    "scheme": "the closed-loop scheme (`nwmr list`)",
    "sim": "static structure: step, horizon, integrator substeps, recording",
    "reference": "reference trajectory; `kind` selects the path",
    "model": "nominal model the controllers use; `kind` selects the parameter set",
    "uncertainty": "how the true plant differs from the nominal model",
    "limits": "command limits known to the controller",
    "initial": "initial condition relative to the reference",
    "metrics": "metric settings",
    "gains": "the scheme's gains",
    "faults": "array of fault windows ([[faults]])",
    "disturbances": "array of disturbance windows ([[disturbances]])",
    "sensors": "measurement model the controllers and observers see (noise, bias, ticks, delay)",
    "detection": "fault alarms per estimate ([detection.dv] ...) and their ROC threshold grids",
}
DETECTION_STATIC = {
    "roc_low": leaf(1e-3, "lowest threshold of the ROC grid (log-spaced)", gt=0).metadata,
    "roc_high": leaf(1.0, "highest threshold of the ROC grid (above roc_low)", gt=0).metadata,
    "roc_n": leaf(
        32, "number of ROC thresholds (static: accumulators per draw)", ge=2, le=256
    ).metadata,
}
DETECTION_DEFAULTS = {"roc_low": 1e-3, "roc_high": 1.0, "roc_n": 32}
TARGET_PFA = leaf(
    0.01, "false-alarm probability of the reported operating point", gt=0, lt=1
).metadata
SENSOR_STATIC = {
    "delay_max": leaf(
        0, "largest sensors.delay (static: the length of the delay buffer)", ge=0, le=10000
    ).metadata
}
SECTION_TYPES = {
    "uncertainty": Uncertainty,
    "limits": VelocityLimits,
    "initial": InitialCondition,
    "metrics": MetricParams,
}
DEFAULT_SCHEME = "kanayama_pi"


def load(path: str | Path, overrides: dict | None = None) -> RunConfig:
    """Read and validate a scenario file (an empty file runs every default, with a warning);
    `overrides` ({dotted key: value}, the command line's --set) are set in its table first
    and validated with it."""
    table = read_toml(path)
    if not table:
        but = " but those --set" if overrides else ""
        warn(f"{path}: is empty: every key{but} takes its default (`nwmr keys` lists them)")
    if overrides:
        table = with_settings(table, overrides, str(path))
    return from_table(table, str(path))


def from_table(
    table: dict, source: str = "<config>", quiet: bool = False, scheme: Scheme | None = None
) -> RunConfig:
    """Validate a parsed TOML table; raise `ConfigError` on the first problem.

    Unless `quiet`, what will silently do nothing (a fault or disturbance window that starts at
    or after the horizon) and an adapted default (`metrics.t_settle`, see `_settle`) are
    reported as `NwmrWarning`s.

    `scheme`: a `Scheme` to use instead of the table's `scheme` key (one that need not be
    registered: the run's `SimSpec` then holds the object, a registered one its name).
    """
    check_keys(table, TOP_KEYS, "", source)
    scheme_name = table.get("scheme", DEFAULT_SCHEME) if scheme is None else scheme.name
    if scheme is None and (not isinstance(scheme_name, str) or scheme_name not in SCHEMES):
        raise ConfigError(
            f"{source}: scheme = {scheme_name!r}: {unknown_scheme(scheme_name, SCHEMES)}"
        )
    scheme = SCHEMES[scheme_name] if scheme is None else scheme
    sim = build(SimSettings, table.get("sim", {}), "sim", source)
    spec = _spec(sim, scheme_name if SCHEMES.get(scheme_name) is scheme else scheme, source)

    reference = _build_kind(table.get("reference", {}), "reference", REFERENCES, "figure8", source)
    # the default model is the first the scheme's plant accepts (dc_servo; torque for torque)
    default_model = PLANTS[scheme.plant].models[0]
    model = _build_kind(table.get("model", {}), "model", MODELS, default_model, source)
    sections = {
        name: build(cls, table.get(name, {}), name, source) for name, cls in SECTION_TYPES.items()
    }
    gains = build(scheme.gains, table.get("gains", {}), "gains", source)
    faults = tuple(
        _window(FaultWindow, w, f"faults.{i}", source)
        for i, w in enumerate(_array(table, "faults", source))
    )
    dists = tuple(
        _window(DisturbanceWindow, w, f"disturbances.{i}", source)
        for i, w in enumerate(_array(table, "disturbances", source))
    )
    sensors, delay_max = _sensors(table.get("sensors", {}), source)
    spec = dataclasses.replace(spec, sensors=sensor_model.spec_for(sensors, delay_max))
    scenario = Scenario(
        reference=reference,
        model=model,
        gains=gains,
        faults=faults,
        disturbances=dists,
        sensors=sensors,
        **sections,
    )
    if "detection" in table:
        det, params = _detection(table["detection"], scenario, spec, source)
        spec = dataclasses.replace(spec, detection=det)
        scenario = dataclasses.replace(scenario, detection=params)
    scenario = _settle(scenario, spec, table)
    _cross_checks(scenario, spec, scheme, source)
    cfg = RunConfig(source, spec, scenario, table)
    if not quiet:
        for message in advisories(cfg):
            warn(message)
    return cfg


def advisories(cfg: RunConfig, skip=()) -> list[str]:
    """What will silently do nothing or was adapted, one line each: a fault or disturbance
    window that starts at or after the horizon (unless its t_on is in `skip`, e.g. drawn),
    an alarm armed (detection.NAME.t_start) at or after the last sample, and a default
    `metrics.t_settle` moved below a short horizon (`_settle`)."""
    out = []
    h = cfg.spec.horizon
    mt = cfg.table.get("metrics", {})
    if "t_settle" not in mt and MetricParams().t_settle >= h:
        out.append(
            f"{cfg.source}: metrics.t_settle: the default {fmt(MetricParams().t_settle)} s is not "
            f"below sim.horizon = {fmt(h)} s; using {fmt(cfg.scenario.metrics.t_settle)} s "
            "(half the horizon)"
        )
    for name in ("faults", "disturbances"):
        for i, w in enumerate(getattr(cfg.scenario, name)):
            if w.t_on >= h and f"{name}.{i}.t_on" not in skip:
                out.append(
                    f"{cfg.source}: {name}.{i}.t_on = {fmt(w.t_on)}: not before sim.horizon = "
                    f"{fmt(h)}, so this window never acts"
                )
    last = (cfg.spec.n_steps - 1) * cfg.spec.dt  # the last control sample
    det = cfg.spec.detection
    for name, dp in zip(det.estimates if det else (), cfg.scenario.detection, strict=False):
        if float(dp.t_start) >= last and f"detection.{name}.t_start" not in skip:
            out.append(
                f"{cfg.source}: detection.{name}.t_start = {fmt(float(dp.t_start))}: not before "
                f"the last sample (t = {fmt(last)} s), so the alarm is never armed and p_fa, p_d "
                "count no alarm"
            )
    return out


def _settle(p: Scenario, spec: SimSpec, table: dict) -> Scenario:
    """The scenario with the default `metrics.t_settle` halved down to below a short horizon.

    A user who never set t_settle should not have a 2 s run refused because the default
    (5 s) does not fit: it becomes horizon / 2 (reported by `advisories`). A t_settle set in
    the file is kept and checked (`_cross_checks`).
    """
    if p.metrics.t_settle < spec.horizon or "t_settle" in table.get("metrics", {}):
        return p
    t = spec.horizon / 2
    return dataclasses.replace(p, metrics=dataclasses.replace(p.metrics, t_settle=t))


def with_seed(cfg: RunConfig, seed: int) -> RunConfig:
    """`cfg` with the sensor-noise seed `seed` (`nwmr run --seed`)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ConfigError(f"--seed {seed!r}: must be an integer in [0, 2**32)")
    sensors = dataclasses.replace(cfg.scenario.sensors, seed=seed)
    return dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario, sensors=sensors))


def build(cls: type, table: Any, path: str, source: str) -> Any:
    """An instance of dataclass `cls` from a TOML table, every key checked against its field."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: {path} = {table!r}: must be a table of keys")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    check_keys(table, fields, path, source)
    kwargs = {}
    for key, value in table.items():
        f = fields[key]
        kp = f"{path}.{key}"
        default = _default(f)
        if dataclasses.is_dataclass(default):
            kwargs[key] = build(type(default), value, kp, source)
        else:
            kwargs[key] = check_value(value, default, f.metadata, kp, source)
    return cls(**kwargs)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _build_kind(table: Any, path: str, registry: dict, default: str, source: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: {path} = {table!r}: must be a table of keys")
    table = dict(table)
    kind = table.pop("kind", default)
    if not isinstance(kind, str) or kind not in registry:
        raise ConfigError(
            f"{source}: {path}.kind = {kind!r}: unknown{suggest(kind, registry)}; "
            f"allowed: {', '.join(registry)}"
        )
    return build(registry[kind], table, path, source)


def _array(table: dict, key: str, source: str) -> list:
    value = table.get(key, [])
    if not isinstance(value, list) or not all(isinstance(w, dict) for w in value):
        raise ConfigError(
            f"{source}: {key}: must be an array of tables, written [[{key}]]; got {value!r}"
        )
    return value


def _window(cls: type, table: dict, path: str, source: str) -> Any:
    w = build(cls, table, path, source)
    if not w.t_on < w.t_off:
        raise ConfigError(
            f"{source}: {path}.t_off = {w.t_off!r}: must be greater than {path}.t_on = {w.t_on!r}"
        )
    return w


# keys whose values must be whole numbers although they are float leaves (drawn as floats)
WHOLE = {
    "sensors.delay": "a whole number of samples",
    "sensors.ticks": "a whole number of ticks per revolution",
}


def _sensors(table: Any, source: str) -> tuple[Any, int]:
    """The [sensors] table: the leaves of `SensorParams` and the static `delay_max`."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: sensors = {table!r}: must be a table of keys")
    known = [f.name for f in dataclasses.fields(sensor_model.SensorParams)] + list(SENSOR_STATIC)
    check_keys(table, known, "sensors", source)
    table = dict(table)
    meta = SENSOR_STATIC["delay_max"]
    delay_max = check_value(table.pop("delay_max", 0), 0, meta, "sensors.delay_max", source)
    p = build(sensor_model.SensorParams, table, "sensors", source)
    if p.delay != round(p.delay):
        raise ConfigError(
            f"{source}: sensors.delay = {p.delay!r}: must be a whole number of samples; "
            f"allowed: 0, 1, ..., sensors.delay_max = {delay_max}"
        )
    if p.ticks != round(p.ticks):
        raise ConfigError(
            f"{source}: sensors.ticks = {p.ticks!r}: must be {WHOLE['sensors.ticks']}; "
            "allowed: 0 (no encoder), 1, 2, ..."
        )
    if p.delay > delay_max:
        raise ConfigError(
            f"{source}: sensors.delay = {p.delay!r}: above sensors.delay_max = {delay_max}; "
            f"allowed: 0, 1, ..., {delay_max} (raise sensors.delay_max)"
        )
    return p, delay_max


def _detection(table: Any, p: Scenario, spec: SimSpec, source: str):
    """The [detection] table: target_pfa and one sub-table per watched estimate."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: detection = {table!r}: must be a table of keys")
    have = scheme_estimates(spec.scheme, p, spec.dt)
    names = have + [d for d, parts in DERIVED.items() if all(n in have for n in parts)]
    if not names:
        raise ConfigError(
            f"{source}: detection: scheme {spec.scheme!r} has no estimates to watch; "
            f"use a scheme with a fault observer (e.g. kanayama_pi_fo)"
        )
    table = dict(table)
    target = check_value(
        table.pop("target_pfa", 0.01), 0.01, TARGET_PFA, "detection.target_pfa", source
    )
    check_keys(table, names, "detection", source)
    if not table:
        raise ConfigError(
            f"{source}: detection: names no estimate; add a sub-table per estimate, "
            f"e.g. [detection.{names[0]}]; allowed: {', '.join(names)}"
        )
    estimates, grids, params = [], [], []
    for name, sub in table.items():
        kp = f"detection.{name}"
        if not isinstance(sub, dict):
            raise ConfigError(f"{source}: {kp} = {sub!r}: must be a table of keys")
        known = [f.name for f in dataclasses.fields(DetectorParams)] + list(DETECTION_STATIC)
        check_keys(sub, known, kp, source)
        sub = dict(sub)
        grid = {
            k: check_value(sub.pop(k, d), d, DETECTION_STATIC[k], f"{kp}.{k}", source)
            for k, d in DETECTION_DEFAULTS.items()
        }
        if not grid["roc_low"] < grid["roc_high"]:
            raise ConfigError(
                f"{source}: {kp}.roc_high = {grid['roc_high']!r}: must be above "
                f"{kp}.roc_low = {grid['roc_low']!r}"
            )
        params.append(build(DetectorParams, sub, kp, source))
        estimates.append(name)
        g = [float(x) for x in np.geomspace(grid["roc_low"], grid["roc_high"], grid["roc_n"])]
        grids.append(tuple(g))
    det = DetectionSpec(tuple(estimates), tuple(grids), target)
    return det, tuple(params)


def _spec(sim: SimSettings, scheme: str | Scheme, source: str) -> SimSpec:
    """The `SimSpec` of a [sim] table; `ConfigError` unless the horizon is a whole number of
    steps (at most what the int32 step index holds) and `record_every` divides it."""
    ratio = sim.horizon / sim.dt
    if not ratio < MAX_STEPS + 0.5:
        raise ConfigError(
            f"{source}: sim.horizon = {sim.horizon!r}: {ratio:.3g} steps of sim.dt = {sim.dt!r} "
            f"is more than a run can index ({MAX_STEPS}); use a shorter horizon or a larger dt"
        )
    n = round(ratio)
    if n < 1 or not math.isclose(n * sim.dt, sim.horizon, rel_tol=1e-9, abs_tol=1e-12):
        raise ConfigError(
            f"{source}: sim.horizon = {sim.horizon!r}: must be a whole number of "
            f"sim.dt = {sim.dt!r}"
        )
    if n % sim.record_every:
        raise ConfigError(
            f"{source}: sim.record_every = {sim.record_every!r}: must divide the number of "
            f"steps horizon/dt = {n}"
        )
    return SimSpec(scheme, sim.dt, n, sim.substeps, sim.record_every)


def _cross_checks(p: Scenario, spec: SimSpec, scheme: Scheme, source: str) -> None:
    """The rules across keys (model kind vs plant, faults and disturbances the plant has,
    the scheme's CHECKS, eta, t_settle < horizon); `ConfigError` on the first broken one."""
    plant = PLANTS[scheme.plant]
    kind = next((k for k, cls in MODELS.items() if isinstance(p.model, cls)), None)
    if kind not in plant.models:
        raise ConfigError(
            f"{source}: model.kind = {kind!r}: scheme {scheme.name!r} runs on the {plant.name} "
            f"plant, which needs model.kind = {' or '.join(repr(k) for k in plant.models)}"
        )
    if not plant.has_motors:
        for i, f in enumerate(p.faults):
            if (f.alpha_1, f.alpha_2, f.du_1, f.du_2) != (1.0, 1.0, 0.0, 0.0):
                raise ConfigError(
                    f"{source}: faults.{i}: input faults (alpha_*, du_*) need a plant with "
                    f"motors; scheme {scheme.name!r} runs on the {plant.name} plant"
                )
        for i, d in enumerate(p.disturbances):
            if (d.v_amp, d.v_bias, d.w_amp, d.w_bias) != (0.0, 0.0, 0.0, 0.0):
                raise ConfigError(
                    f"{source}: disturbances.{i}: v_amp, v_bias, w_amp, w_bias act on the "
                    f"velocity dynamics; scheme {scheme.name!r} runs on the {plant.name} "
                    f"plant, which has none (only slip_* act there)"
                )
    for check in CHECKS.get(scheme.name, ()):
        problem = check(p)
        if problem:
            raise ConfigError(f"{source}: {problem}")
    if p.uncertainty.eta != 0.0 and not hasattr(p.model, "m"):
        raise ConfigError(
            f"{source}: uncertainty.eta = {p.uncertainty.eta!r}: acts on mass and inertia of "
            f"model.kind = 'dc_servo' or 'torque'; use mass_rel / inertia_rel for this model"
        )
    if p.metrics.t_settle >= spec.horizon:
        raise ConfigError(
            f"{source}: metrics.t_settle = {p.metrics.t_settle!r}: must be below "
            f"sim.horizon = {spec.horizon!r}"
        )


# public for the notebook API (api.sim_spec, api.simulate): the same checks as a config file
make_spec = _spec
check_scenario = _cross_checks


def key_reference() -> str:
    """Markdown reference of every config key: default, allowed range, unit, doc."""
    lines = ["| key | default | allowed | unit | meaning |", "| --- | --- | --- | --- | --- |"]

    def cell(text) -> str:
        # a pipe would end the cell, and `<name>` would read as an HTML tag (every cell: a
        # plugin's scheme or gain may document itself with either)
        return re.sub(r"<(?=[A-Za-z])", "&lt;", str(text).replace("|", "\\|"))

    def row(key, default, meta):
        unit = cell(meta.get("unit", ""))
        doc = cell(meta["doc"])
        lines.append(
            f"| `{key}` | {cell(repr(default))} | {cell(allowed_range(meta))} | {unit} | {doc} |"
        )

    def walk(cls, prefix):
        for f in dataclasses.fields(cls):
            d = _default(f)
            if dataclasses.is_dataclass(d):
                walk(type(d), f"{prefix}.{f.name}")
            elif "doc" in f.metadata:
                row(f"{prefix}.{f.name}", d, f.metadata)

    lines.append(
        f"| `scheme` | {DEFAULT_SCHEME!r} | {', '.join(sorted(SCHEMES))} | | {TOP_KEYS['scheme']} |"
    )
    walk(SimSettings, "sim")
    for kind, cls in REFERENCES.items():
        lines.append(f"| `reference.kind` = {kind!r} | | | | {cell(cls.__doc__.splitlines()[0])} |")
        walk(cls, "reference")
    for kind, cls in MODELS.items():
        lines.append(f"| `model.kind` = {kind!r} | | | | {cell(cls.__doc__.splitlines()[0])} |")
        walk(cls, "model")
    for name, cls in SECTION_TYPES.items():
        walk(cls, name)
    for name, s in SCHEMES.items():
        lines.append(f"| `gains` for scheme {name!r} | | | | {cell(s.doc)} |")
        walk(s.gains, "gains")
    row("detection.target_pfa", 0.01, TARGET_PFA)
    walk(DetectorParams, "detection.NAME")
    for key, meta in DETECTION_STATIC.items():
        row(f"detection.NAME.{key}", DETECTION_DEFAULTS[key], meta)
    walk(sensor_model.SensorParams, "sensors")
    row("sensors.delay_max", 0, SENSOR_STATIC["delay_max"])
    walk(FaultWindow, "faults.N")
    walk(DisturbanceWindow, "disturbances.N")
    return "\n".join(lines)
