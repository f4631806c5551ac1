"""Tracking metrics as running accumulators (docs/equations.md §14): O(1) memory per draw.

For each error signal e in (x_e, y_e, theta_e, pos), pos = |(x_e, y_e)|:
IAE = int |e| dt, ISE = int e^2 dt, MAE = IAE/T, MSE = ISE/T, RMSE = sqrt(MSE), and the
largest |e| at or after the settling time. Integrals are left Riemann sums over the control
samples t_k = k dt, k = 0..N-1, T = N dt, so they equal the same sums over a recorded
trajectory. On the torque plant (chapter 4, CoM offset d) there is also `com`, the distance
of the centre of mass (x + d cos theta, y + d sin theta) from the reference's point d ahead,
the point chapter 4's schemes control (`com_error`), with the same statistics (`com_*`);
`pos` is always the axle centre, the pose. effort = int (u1^2 + u2^2) dt. A draw whose
state stops being finite or leaves the bound is flagged `diverged` and its accumulators
freeze at the last good step, so no NaN reaches an aggregate.

Every group of metrics is a `Metric` in the registry `METRICS` (`register`): its accumulators,
what of each step it adds, and its metrics at the end. The loop's metrics part (`part`)
compiles the groups a run selects (`SimSpec.metrics`); `error_metric` makes the group of the
six statistics above for any error signal, so a new metric is one registration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .dtype import float_dtype
from .faults import detection_onset, fault_onset
from .params import leaf, pytree_dataclass
from .parts import Part
from .robot import MODELS, tracking_error, truth_names, truths

STATS = ("mse", "mae", "rmse", "iae", "ise", "max")
INTEGRAL_STATS = ("mse", "mae", "rmse", "iae", "ise")  # integrals of the run: differentiable


@pytree_dataclass
class MetricParams:
    t_settle: float = leaf(5.0, "max |e| is taken over t >= t_settle", ge=0, unit="s")
    bound: float = leaf(1.0e3, "a draw diverges when |x|, |y|, |v| or |omega| exceeds this", gt=0)
    est_settle: float = leaf(
        1.0, "estimation RMS error <name>_est_rms is taken over t >= est_settle", ge=0, unit="s"
    )
    est_peak_window: float = leaf(
        1.0,
        "<name>_est_peak is the largest |estimate - <name>_true| for t < this (dv, dw: "
        "against the fault alone, not the fault plus the inner loop's error)",
        gt=0,
        unit="s",
    )
    detect_threshold: float = leaf(
        0.01, "<name>_delay: first time |fault estimate| > this after the fault onset", gt=0
    )


# --- the metric protocol and its registry ---------------------------------------------------


class Setup(NamedTuple):
    """What a run's metrics depend on, static: the plant kind (`robot.PlantKind`), the
    scheme's estimates that have a truth, the [detection] spec (None without one)."""

    plant: Any
    estimates: tuple[str, ...] = ()
    detection: Any = None


class At(NamedTuple):
    """How one sample is added: its time, the control period, the scenario (`p.metrics` the
    settings, `p.detection` the detectors, `p.faults`), whether the draw was live (not
    diverged) at the sample, and whether it was also at or after `metrics.t_settle` (the
    maxima's window, shared by every error signal)."""

    t: Array
    dt: float
    p: Any
    live: Array
    settled: Array


class End(NamedTuple):
    """What the metrics are finished with: the horizon T, the scenario, the divergence flag."""

    horizon: float
    p: Any
    diverged: Array


def _always(setup: Setup) -> bool:
    return True


class Metric(NamedTuple):
    """A group of running metrics: what the loop's metrics part compiles for it.

    - `names(setup) -> list[str]`: the metrics `finalize` returns, in order;
    - `init(setup, ctx, zero) -> (accumulators, zero sample)`: its accumulators (a dict, keys
      unique among the groups) and, for a carried group, the sample of step -1 (zeros of the
      sample's structure; `ctx` the loop's context at init, `zero` a zero of the draw);
    - `sample(setup, params, ctx)`: what of one step it adds, from the scenario and the
      loop's context after the actuator (`parts.LoopContext`: `plant`, `ref`, `truth`, `t`;
      `out`: `meas`, `cmd`, `est`, `u1`, `u2`);
    - `update(setup, acc, sample, at) -> dict`: its accumulators after adding `sample`;
    - `finalize(setup, acc, end) -> dict`: its metrics;
    - `carried`: the sample of step k is carried and added at step k + 1 (and the last at
      the end), so that the accumulators read stored values instead of recomputing the
      sample inside each of their XLA fusions; False: added in its own step;
    - `applies(setup)`: whether the group exists for the run (the torque plant's CoM);
    - `on_demand`: compiled only where one of its metrics is asked for (`asked`);
    - `record(sample) -> dict`: the signals it adds to a recorded run;
    - `integral(name)`: whether metric `name` is an integral of the run (a tune objective);
    - `unit(name, kind) -> str | None`: the unit of its metric `name` (None: not its own;
      `kind`: what the inputs are, `EFFORT_UNITS`);
    - `signals`: the error signals it reports the six statistics of (`error_metric`).
    """

    name: str
    names: Callable[[Setup], list[str]]
    init: Callable[[Setup, Any, Array], tuple[dict, Any]]
    sample: Callable[[Setup, Any, Any], Any]
    update: Callable[[Setup, dict, Any, At], dict]
    finalize: Callable[[Setup, dict, End], dict]
    carried: bool = True
    applies: Callable[[Setup], bool] = _always
    on_demand: bool = False
    record: Callable[[Any], dict] | None = None
    integral: Callable[[str], bool] = lambda name: False
    unit: Callable[[str, Any], str | None] = lambda name, kind: None
    signals: tuple[str, ...] = ()


METRICS: dict[str, Metric] = {}


def register(metric: Metric, overwrite: bool = False) -> Metric:
    """Add `metric` to the registry: a run that selects it (`SimSpec.metrics`; None: every
    group that applies) compiles it, and its metrics join the outputs, the units and the
    metrics a tune may minimize. `overwrite=True` replaces a group of the same name;
    otherwise a second one is a `ValueError`."""
    if metric.name in METRICS and not overwrite:
        raise ValueError(
            f"metric {metric.name!r} is already registered; overwrite=True replaces it"
        )
    METRICS[metric.name] = metric
    return metric


def unregister(name: str) -> Metric:
    """Remove the metric group `name` from the registry; return it."""
    return METRICS.pop(name)


def _norm(a: Array, b: Array) -> Array:
    r2 = a**2 + b**2
    return jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)


def _signal_stats(acc: dict, e: dict[str, Array], at: At) -> dict[str, Array]:
    """The accumulators of error signals `e` after one sample (IAE, ISE, max after settling).

    Masked by selects, never by multiplying with 0, so the non-finite errors of a diverged
    draw never reach its accumulators."""
    live, dt, settled = at.live, at.dt, at.settled
    out = {}
    for s in e:
        a = jnp.abs(e[s])
        out[f"{s}_iae"] = jnp.where(live, acc[f"{s}_iae"] + dt * a, acc[f"{s}_iae"])
        out[f"{s}_ise"] = jnp.where(live, acc[f"{s}_ise"] + dt * a * a, acc[f"{s}_ise"])
        out[f"{s}_max"] = jnp.where(settled, jnp.maximum(acc[f"{s}_max"], a), acc[f"{s}_max"])
    return out


def _signal_metrics(acc: dict, signals: Iterable[str], horizon: float) -> dict[str, Array]:
    out = {}
    for s in signals:
        iae, ise = acc[f"{s}_iae"], acc[f"{s}_ise"]
        mse = ise / horizon
        out[f"{s}_mse"] = mse
        out[f"{s}_mae"] = iae / horizon
        out[f"{s}_rmse"] = jnp.sqrt(mse)
        out[f"{s}_iae"] = iae
        out[f"{s}_ise"] = ise
        out[f"{s}_max"] = acc[f"{s}_max"]
    return out


def _stat_unit(stat: str, u: str) -> str:
    return {"mse": f"{u}^2", "ise": f"{u}^2 s", "iae": f"{u} s"}.get(stat, u)


def error_metric(
    name: str,
    sample: Callable[[Any], Any],
    signals: Callable[..., dict[str, Array]],
    units: dict[str, str],
    *,
    record: Callable[[Any], dict] | None = None,
    applies: Callable[[Setup], bool] = _always,
    on_demand: bool = False,
) -> Metric:
    """The group of the six statistics (`STATS`) of error signals, for `register`.

    `sample(ctx)`: the values of one step (a tuple of arrays, carried to the next step);
    `signals(*sample)`: the error signals they give, {signal: error}, each reported as
    `<signal>_mse` ... `<signal>_max` (the max over t >= metrics.t_settle); `units`: each
    signal's unit.

    >>> import nwmr_jax.metrics as m
    >>> heading = m.error_metric(
    ...     "heading", lambda ctx: (ctx.ref.theta - ctx.plant.theta,),
    ...     lambda e: {"heading": e}, {"heading": "rad"}, on_demand=True)
    >>> m.register(heading).names(None)[:3]
    ['heading_mse', 'heading_mae', 'heading_rmse']
    >>> m.unit("heading_ise"), "heading" in m.asked(["heading_max"]), "heading" in m.asked([])
    ('rad^2 s', True, False)
    >>> _ = m.unregister("heading")
    """
    sig = tuple(units)

    def init(setup, ctx, zero):
        acc = {f"{s}_{k}": zero for s in sig for k in ("iae", "ise", "max")}
        return acc, jax.tree.map(lambda _: zero, jax.eval_shape(lambda: tuple(sample(ctx))))

    def unit(metric, kind):
        for s, u in units.items():
            for k in STATS:
                if metric == f"{s}_{k}":
                    return _stat_unit(k, u)
        return None

    return Metric(
        name,
        lambda setup: [f"{s}_{k}" for s in sig for k in STATS],
        init,
        lambda setup, p, ctx: tuple(sample(ctx)),
        lambda setup, acc, x, at: _signal_stats(acc, signals(*x), at),
        lambda setup, acc, end: _signal_metrics(acc, sig, end.horizon),
        applies=applies,
        on_demand=on_demand,
        record=record,
        integral=lambda metric: metric in {f"{s}_{k}" for s in sig for k in INTEGRAL_STATS},
        unit=unit,
        signals=sig,
    )


# --- tracking, centre of mass, effort ---------------------------------------------------------


def errors(
    x_e: Array, y_e: Array, theta_e: Array, com: tuple[Array, Array] | None = None
) -> dict[str, Array]:
    """The error signals; pos = |(x_e, y_e)| with derivative 0 where it is 0 (the zero sample
    of step -1 made forward-mode derivatives of every pos_* metric NaN); with `com` (the CoM
    error's two components) also com = |com|, guarded the same way."""
    e = {"x_e": x_e, "y_e": y_e, "theta_e": theta_e, "pos": _norm(x_e, y_e)}
    if com is not None:
        e["com"] = _norm(*com)
    return e


def com_error(x, y, theta, ref, d) -> tuple[Array, Array]:
    """The centre of mass (x + d cos theta, y + d sin theta) minus the reference's point d
    ahead (x_d + d cos theta_d, y_d + d sin theta_d), the point chapter 4's schemes track
    (docs/equations.md §12), in world axes; d is the true plant's offset."""
    return (
        x + d * jnp.cos(theta) - ref.x - d * jnp.cos(ref.theta),
        y + d * jnp.sin(theta) - ref.y - d * jnp.sin(ref.theta),
    )


def _tracking_sample(ctx) -> tuple[Array, Array, Array]:
    s, ref = ctx.plant, ctx.ref
    return tracking_error(s.x, s.y, s.theta, ref.x, ref.y, ref.theta)


def _com_sample(ctx) -> tuple[Array, Array]:
    s = ctx.plant
    return com_error(s.x, s.y, s.theta, ctx.ref, ctx.truth.d)


def _is_torque(setup: Setup) -> bool:
    """The torque plant, whose pose is the axle centre and whose CoM sits d ahead of it."""
    return setup.plant is not None and setup.plant.name == "torque"


register(
    error_metric(
        "tracking",
        _tracking_sample,
        lambda x_e, y_e, th_e: errors(x_e, y_e, th_e),
        {"x_e": "m", "y_e": "m", "theta_e": "rad", "pos": "m"},
        record=lambda x: dict(zip(("x_e", "y_e", "theta_e"), x, strict=True)),
    )
)


def _effort_sample(setup: Setup, p, ctx) -> tuple[Array, Array]:
    """The applied inputs; a non-finite command adds no effort (it makes the next state
    non-finite, which flags the draw from the next sample on)."""
    u1, u2 = ctx.out["u1"], ctx.out["u2"]
    u_ok = jnp.isfinite(u1) & jnp.isfinite(u2)
    return jnp.where(u_ok, u1, 0.0), jnp.where(u_ok, u2, 0.0)


def _effort_update(setup: Setup, acc: dict, u, at: At) -> dict:
    u1, u2 = u
    e = acc["effort"]
    return {"effort": jnp.where(at.live, e + at.dt * (u1 * u1 + u2 * u2), e)}


# effort = int (u1^2 + u2^2) dt integrates the plant's inputs: motor voltages u1 = u_R + u_L,
# u2 = u_R - u_L on the DC-servo model, wheel torques on the torque model, and velocity
# commands (v in m/s, omega in rad/s: a sum of two units) on the kinematic plant and the
# Pioneer's velocity-reference inputs
EFFORT_UNITS = {
    "dc_servo": "V^2 s",
    "torque": "N^2 m^2 s",
    "pioneer": "(m/s)^2 s + (rad/s)^2 s",
    "kinematic": "(m/s)^2 s + (rad/s)^2 s",
}

register(
    Metric(
        "effort",
        lambda setup: ["effort"],
        lambda setup, ctx, zero: ({"effort": zero}, (zero, zero)),
        _effort_sample,
        _effort_update,
        lambda setup, acc, end: {"effort": acc["effort"]},
        integral=lambda name: name == "effort",
        unit=lambda name, kind: (
            (EFFORT_UNITS.get(kind) if kind else None) if name == "effort" else None
        ),
    )
)
register(
    error_metric(
        "com",
        _com_sample,
        lambda cx, cy: {"com": _norm(cx, cy)},
        {"com": "m"},
        record=lambda x: {"com_x_e": x[0], "com_y_e": x[1]},
        applies=_is_torque,
        on_demand=True,
    )
)


# --- estimation metrics (issue 3): only for schemes whose step returns estimates ---------

FAULT_ESTIMATES = ("dv", "dw")


def estimation_names(names) -> list[str]:
    """Metric names `estimation_finalize` returns for estimates `names` (in that order).

    <n>_est_rms: RMS of (hat - true) over t >= est_settle; <n>_est_peak: max |hat - true| for
    t < est_peak_window (the initial peak). For dv, dw "true" is the fault alone (Delta); a
    fault observer fed the commands estimates Delta plus the inner loop's error (the recorded
    `dv_lumped_true`), so on a dynamic plant dv_est_peak mostly measures the inner loop's
    start-up, not the observer. For fault estimates (dv, dw) also <n>_delay: the
    first sample t >= onset with |hat| > detect_threshold, minus the onset (the earliest fault
    window's t_on), inf when never detected or when there is no fault.
    """
    out = []
    for n in names:
        out += [f"{n}_est_rms", f"{n}_est_peak"]
        if n in FAULT_ESTIMATES:
            out.append(f"{n}_delay")
    return out


def estimation_init(names, zero: Array) -> dict[str, Array]:
    acc = {}
    for n in names:
        acc[f"{n}_est_ise"] = zero
        acc[f"{n}_est_time"] = zero
        acc[f"{n}_est_peak"] = zero
        if n in FAULT_ESTIMATES:
            acc[f"{n}_t_detect"] = zero + jnp.inf
    return acc


def estimation_update(
    acc: dict[str, Array],
    est: dict[str, Array],
    truth: dict[str, Array],
    t: Array,
    dt: float,
    mp: MetricParams,
    onset: Array,
    live: Array,
) -> dict[str, Array]:
    """The estimation accumulators of `acc` after one sample (only those keys)."""
    out = {}
    settled = live & (t >= mp.est_settle)
    early = live & (t < mp.est_peak_window)
    for n, hat in est.items():
        if f"{n}_est_ise" not in acc:
            continue
        e = jnp.abs(hat - truth[n])
        # selects, not products with 0, so a diverged draw's NaNs never reach the sums
        ise, time = acc[f"{n}_est_ise"], acc[f"{n}_est_time"]
        out[f"{n}_est_ise"] = jnp.where(settled, ise + dt * e * e, ise)
        out[f"{n}_est_time"] = jnp.where(settled, time + dt, time)
        out[f"{n}_est_peak"] = jnp.where(
            early, jnp.maximum(acc[f"{n}_est_peak"], e), acc[f"{n}_est_peak"]
        )
        if n in FAULT_ESTIMATES:
            old = acc[f"{n}_t_detect"]
            hit = live & (t >= onset) & (jnp.abs(hat) > mp.detect_threshold) & jnp.isinf(old)
            out[f"{n}_t_detect"] = jnp.where(hit, t, old)
    return out


def estimation_finalize(acc: dict[str, Array], names, onset: Array) -> dict[str, Array]:
    """Accumulators -> the metrics of `estimation_names(names)`."""
    out = {}
    for n in names:
        time = acc[f"{n}_est_time"]
        mse = acc[f"{n}_est_ise"] / jnp.where(time > 0, time, 1.0)
        out[f"{n}_est_rms"] = jnp.sqrt(mse)
        out[f"{n}_est_peak"] = acc[f"{n}_est_peak"]
        if n in FAULT_ESTIMATES:
            t_d = acc[f"{n}_t_detect"]
            out[f"{n}_delay"] = jnp.where(jnp.isinf(t_d), jnp.inf, t_d - onset)
    return out


def _estimation_sample(setup: Setup, p, ctx) -> tuple[dict, dict]:
    """The scheme's estimates and their truths at the step (no truths without estimates)."""
    est = ctx.out["est"]
    if not est:
        return est, {}
    u1, u2 = ctx.out["u1"], ctx.out["u2"]
    tr = truths(setup.plant, p.model, ctx.truth, p.faults, p.disturbances, ctx.t, ctx.plant, u1, u2)
    return est, tr


def _estimation_update(setup: Setup, acc: dict, x, at: At) -> dict:
    est, tr = x
    if not est:  # static: only where the scheme returns estimates
        return {}
    mp = at.p.metrics
    return estimation_update(acc, est, tr, at.t, at.dt, mp, fault_onset(at.p.faults), at.live)


def _estimation_record(x) -> dict:
    est, tr = x
    return {f"{n}_true": tr[n] for n in est if n in tr}


register(
    Metric(
        "estimation",
        lambda setup: estimation_names(setup.estimates),
        lambda setup, ctx, zero: (estimation_init(setup.estimates, zero), ()),
        _estimation_sample,
        _estimation_update,
        lambda setup, acc, end: estimation_finalize(
            acc, setup.estimates, fault_onset(end.p.faults)
        ),
        carried=False,
        record=_estimation_record,
        integral=lambda name: name.endswith("_est_rms"),
        unit=lambda name, kind: _estimation_unit(name, kind),
    )
)


# --- units (issue 13): what every metric is measured in, for honest axes and tables ------

# the estimated quantities (robot.truths) and their units
ESTIMATE_UNITS = {
    "dv": "m/s",
    "dw": "rad/s",
    "v": "m/s",
    "w": "rad/s",
    "Dv": "m/s^2",
    "Dw": "rad/s^2",
    "Dv_ext": "m/s^2",
    "Dw_ext": "rad/s^2",
}


def _estimation_unit(name: str, kind) -> str | None:
    for n, u in ESTIMATE_UNITS.items():
        if name in (f"{n}_est_rms", f"{n}_est_peak"):
            return u
        if name == f"{n}_delay":
            return "s"
    return None


def unit(name: str, plant: str | None = None) -> str | None:
    """The unit of metric `name`; `plant` ("kinematic" or the model kind of a plant with
    motors: "dc_servo", "pioneer", "torque") decides effort's. None where unknown (a metric
    defined elsewhere, or effort without a plant)."""
    if name == "diverged":
        return ""
    for m in METRICS.values():
        u = m.unit(name, plant)
        if u is not None:
            return u
    return None


def input_kind(plant: str, model) -> str:
    """What u1, u2 are (the key of EFFORT_UNITS): "kinematic" on the kinematic plant, else
    the kind of `model` (a model object or its kind)."""
    if plant == "kinematic":
        return "kinematic"
    if isinstance(model, str):
        return model
    return next(k for k, cls in MODELS.items() if isinstance(model, cls))


# --- fault detection and ROC (issue 10): only with a [detection] table (static) -----------

INF = float("inf")


@pytree_dataclass
class DetectorParams:
    """The alarm on one estimate: |estimate| > threshold for at least `hold`."""

    threshold: float = leaf(0.05, "alarm level on |estimate|", gt=0, unit="estimate units")
    hold: float = leaf(
        0.0, "the alarm needs |estimate| > threshold on every sample of this long", ge=0, unit="s"
    )
    window: float = leaf(
        INF, "an alarm at most this long after the onset counts as a detection", gt=0, unit="s"
    )
    t_start: float = leaf(
        0.0, "alarms are armed from this time on (skips the observers' start-up)", ge=0, unit="s"
    )


@dataclasses.dataclass(frozen=True)
class DetectionSpec:
    """Static part of [detection]: the watched estimates, each with its ROC threshold grid."""

    estimates: tuple[str, ...]
    grids: tuple[tuple[float, ...], ...]
    target_pfa: float = 0.01


# derived estimates a detector may watch: the IDO's ||z3_hat|| of the alarm (4.22)
DERIVED = {"z3": ("z3a", "z3b")}


def watched(est: dict[str, Array], name: str) -> Array:
    """The estimate `name` (or the norm of the pair a derived name stands for)."""
    if name in DERIVED:
        a, b = (est[n] for n in DERIVED[name])
        return jnp.sqrt(a * a + b * b)
    return est[name]


def detection_init(spec: DetectionSpec, zero: Array) -> dict[str, Array]:
    """Per estimate, for the configured threshold (index 0) and each grid threshold: the run
    of consecutive samples above it and the first alarm before / at-or-after the onset."""
    acc = {}
    for n, grid in zip(spec.estimates, spec.grids, strict=True):
        z = zero + jnp.zeros((len(grid) + 1,), dtype=jnp.result_type(zero))
        acc[f"det_{n}_run"] = z
        acc[f"det_{n}_tb"] = z + INF
        acc[f"det_{n}_ta"] = z + INF
    return acc


def detection_update(
    acc: dict[str, Array],
    spec: DetectionSpec,
    params: tuple[DetectorParams, ...],
    est: dict[str, Array],
    t: Array,
    dt: float,
    onset: Array,
    live: Array,
) -> dict[str, Array]:
    """The detection accumulators after the sample at time t (only those keys).

    An alarm is raised at sample t_k when |estimate| exceeded the threshold on every sample of
    [t_k - hold, t_k] (hold / dt + 1 samples, to half a sample), t_k >= t_start. The first
    alarm before the onset and the first at or after it are kept. Alarm times are monotone in
    the threshold (a run above c2 is a run above every c1 < c2), so ROC curves are too.
    """
    out = {}
    for n, grid, dp in zip(spec.estimates, spec.grids, params, strict=True):
        a = jnp.abs(watched(est, n))
        c = jnp.concatenate([jnp.reshape(dp.threshold, (1,)), jnp.asarray(grid, a.dtype)])
        armed = live & (t >= dp.t_start)
        above = armed & (a > c)
        run = jnp.where(above, acc[f"det_{n}_run"] + 1.0, 0.0)
        alarm = above & ((run - 1.0) * dt >= dp.hold - 0.5 * dt)
        tb, ta = acc[f"det_{n}_tb"], acc[f"det_{n}_ta"]
        before = t < onset
        out[f"det_{n}_run"] = jnp.where(live, run, acc[f"det_{n}_run"])
        out[f"det_{n}_tb"] = jnp.where(alarm & before & jnp.isinf(tb), t, tb)
        out[f"det_{n}_ta"] = jnp.where(alarm & ~before & jnp.isinf(ta), t, ta)
    return out


def detection_names(spec: DetectionSpec) -> list[str]:
    """The metric names `detection_finalize` returns (in that order)."""
    out = ["det_onset"]
    for n, grid in zip(spec.estimates, spec.grids, strict=True):
        out += [f"det_{n}_{s}" for s in ("t_alarm", "false_alarm", "detected", "delay", "window")]
        out += [f"roc_{n}_{w}_{j:02d}" for w in ("tb", "ta") for j in range(len(grid))]
    return out


def detection_finalize(
    acc: dict[str, Array],
    spec: DetectionSpec,
    params: tuple[DetectorParams, ...],
    onset: Array,
) -> dict[str, Array]:
    """Per estimate at its threshold: the first alarm time (inf: none), false_alarm (an alarm
    before the onset; every alarm of a draw without fault), detected (an alarm at or after the
    onset, at most `window` later, and none before it), delay (inf unless detected); per grid
    threshold j the first alarm before (roc_<n>_tb_<j>) and at or after (roc_<n>_ta_<j>) the
    onset."""
    out = {"det_onset": onset}
    for n, grid, dp in zip(spec.estimates, spec.grids, params, strict=True):
        tb, ta = acc[f"det_{n}_tb"], acc[f"det_{n}_ta"]
        delay = ta[..., 0] - onset
        # a draw that alarmed before the onset has a false alarm, not a detection
        hit = jnp.isfinite(ta[..., 0]) & jnp.isinf(tb[..., 0]) & (delay <= dp.window)
        out[f"det_{n}_t_alarm"] = jnp.minimum(tb[..., 0], ta[..., 0])
        out[f"det_{n}_false_alarm"] = jnp.where(jnp.isfinite(tb[..., 0]), 1.0, 0.0)
        out[f"det_{n}_detected"] = jnp.where(hit, 1.0, 0.0)
        out[f"det_{n}_delay"] = jnp.where(hit, delay, INF)
        out[f"det_{n}_window"] = dp.window + 0.0 * onset
        for j in range(len(grid)):
            out[f"roc_{n}_tb_{j:02d}"] = tb[..., j + 1]
            out[f"roc_{n}_ta_{j:02d}"] = ta[..., j + 1]
    return out


def _detection_unit(name: str, kind) -> str | None:
    """Times in s, 0/1 indicators (`detection_names`)."""
    if name.startswith("det_"):
        if name == "det_onset" or name.endswith(("_t_alarm", "_delay", "_window")):
            return "s"
        if name.endswith(("_false_alarm", "_detected")):
            return ""
    return None


register(
    Metric(
        "detection",
        lambda setup: detection_names(setup.detection),
        lambda setup, ctx, zero: (detection_init(setup.detection, zero), ()),
        lambda setup, p, ctx: ctx.out["est"],
        lambda setup, acc, est, at: detection_update(
            acc,
            setup.detection,
            at.p.detection,
            est,
            at.t,
            at.dt,
            detection_onset(at.p.faults),
            at.live,
        ),
        lambda setup, acc, end: detection_finalize(
            acc, setup.detection, end.p.detection, detection_onset(end.p.faults)
        ),
        carried=False,
        applies=lambda setup: setup.detection is not None,
        unit=_detection_unit,
    )
)


# --- which metrics a run compiles, and their names ---------------------------------------


def selected(setup: Setup, chosen: Iterable[str] | None = None) -> list[Metric]:
    """The groups a run compiles: those named in `chosen` (None: every group) that apply to
    `setup`, in the order of the registry."""
    return [
        m for m in METRICS.values() if (chosen is None or m.name in chosen) and m.applies(setup)
    ]


def asked(metric_names: Iterable[str]) -> tuple[str, ...]:
    """The groups a study compiles when it asks for the metrics `metric_names` (a sweep's
    [plots] metrics, a tune's objective): every group that is not on demand, and each
    on-demand group one of whose metrics is asked for (`com_*`)."""
    wanted = set(metric_names)
    return tuple(
        m.name for m in METRICS.values() if not m.on_demand or wanted & set(m.names(Setup(None)))
    )


def signals(com: bool = False) -> tuple[str, ...]:
    """The error signals (`error_metric`'s groups), with `com` also those only the torque
    plant has."""
    plant = _TORQUE if com else _ANY
    return tuple(s for m in METRICS.values() if m.applies(plant) for s in m.signals)


def names(com: bool = False, plant=None) -> list[str]:
    """The metric names every run on a plant gets, in order (with `com`: also the torque
    plant's `com_*`; with `plant`, a `robot.PlantKind`: those on that plant): the statistics
    of each error signal, the other groups' metrics, then `diverged` (estimates and
    detection: `estimation_names`, `detection_names`)."""
    setup = Setup(plant) if plant is not None else _TORQUE if com else _ANY
    groups = [m for m in METRICS.values() if m.applies(setup)]
    out = [n for m in groups if m.signals for n in m.names(setup)]
    return out + [n for m in groups if not m.signals for n in m.names(setup)] + ["diverged"]


def integral(name: str) -> bool:
    """Whether metric `name` is an integral of the run (a.e. differentiable in the gains)."""
    return any(m.integral(name) for m in METRICS.values())


class _Settled:
    """The `<signal>_max` metrics, taken over t >= metrics.t_settle only (a live view of the
    registry: `name in SETTLED`)."""

    def __contains__(self, name: object) -> bool:
        return any(name == f"{s}_max" for m in METRICS.values() for s in m.signals)

    def __iter__(self):
        return iter([f"{s}_max" for m in METRICS.values() for s in m.signals])


SETTLED = _Settled()


class _Plant(NamedTuple):
    name: str


_ANY, _TORQUE = Setup(_Plant("")), Setup(_Plant("torque"))


# --- the loop's metrics part ------------------------------------------------------------


def diverged_state(s, bound: Array) -> Array:
    """A state that is not finite or leaves the bound (|x|, |y|, |v| or |omega| > bound)."""
    bad = ~jnp.all(jnp.stack([jnp.isfinite(a) for a in s]))
    bad = bad | (jnp.maximum(jnp.abs(s.x), jnp.abs(s.y)) > bound)
    return bad | (jnp.maximum(jnp.abs(s.v), jnp.abs(s.w)) > bound)


class MetricsState(NamedTuple):
    """The metrics part's state: every compiled group's accumulators (one dict), whether the
    draw has diverged, and the carried groups' samples of the previous step (registry order)."""

    acc: dict
    diverged: Array
    sample: tuple


def _at(t: Array, dt: float, p, live: Array) -> At:
    return At(t, dt, p, live, live & (t >= p.metrics.t_settle))


def part(plant, chosen: Iterable[str] | None = None, detection=None) -> Part:
    """The metrics of `selected(Setup(plant, ..., detection), chosen)` as a loop part.

    At each step it judges divergence on the state the step starts from (the `diverged`
    output: the plant holds a diverged draw's state), adds the previous step's carried
    samples (step -1 is a zero sample, which adds nothing; `finish` adds the last) and the
    uncarried groups' own samples while the draw is live. At init it reads the scheme's
    estimates from `ctx.out["est"]` (their shapes: `sim.make_rollout`).
    """
    base = Setup(plant, (), detection)
    groups = selected(base, chosen)

    def setup_of(ctx) -> Setup:
        return base._replace(estimates=tuple(n for n in ctx.out["est"] if n in truth_names(plant)))

    def init(p, ctx):
        setup, zero = setup_of(ctx), 0.0 * ctx.plant.x
        acc, sample = {}, []
        for m in groups:
            a, x = m.init(setup, ctx, zero)
            acc.update(a)
            if m.carried:
                sample.append(x)
        return MetricsState(acc, jnp.zeros(jnp.shape(zero), bool), tuple(sample)), {}

    def step(p, state: MetricsState, ctx):
        now = state.diverged | diverged_state(ctx.plant, p.metrics.bound)
        before = _at((ctx.k - 1).astype(float_dtype()) * ctx.dt, ctx.dt, p, ~state.diverged)
        at = _at(ctx.t, ctx.dt, p, ~now)
        acc, carried, signals = dict(state.acc), [], {}
        previous = iter(state.sample)
        for m in groups:
            x = m.sample(base, p, ctx)
            if m.carried:
                acc.update(m.update(base, state.acc, next(previous), before))
                carried.append(x)
            else:
                acc.update(m.update(base, state.acc, x, at))
            if m.record is not None:
                signals.update(m.record(x))
        return MetricsState(acc, now, tuple(carried)), {"diverged": now, "signals": signals}

    def finish(p, state: MetricsState, final, k_last: Array, dt: float, horizon: float):
        """The metrics at the end: the last carried samples added (step k_last), divergence
        judged on the final state `final` too."""
        diverged = state.diverged | diverged_state(final, p.metrics.bound)
        acc, last = dict(state.acc), _at(k_last.astype(float_dtype()) * dt, dt, p, ~state.diverged)
        for m, x in zip((m for m in groups if m.carried), state.sample, strict=True):
            acc.update(m.update(base, state.acc, x, last))
        end, out = End(horizon, p, diverged), {}
        setup = base._replace(estimates=_estimates_in(state.acc))
        for m in groups:
            out.update(m.finalize(setup, acc, end))
        out["diverged"] = diverged
        return out

    return MetricsPart(init, step, finish)


def _estimates_in(acc: dict) -> tuple[str, ...]:
    return tuple(k[: -len("_est_ise")] for k in acc if k.endswith("_est_ise"))


class MetricsPart(NamedTuple):
    """The metrics part (`parts.Part`'s init and step) and its read-out at the end:
    `finish(params, state, final plant state, last step, dt, horizon) -> metrics`."""

    init: Callable
    step: Callable
    finish: Callable
