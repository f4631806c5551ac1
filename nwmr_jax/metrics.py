"""Tracking metrics as running accumulators (notes 14), so sweeps keep O(1) memory per draw.

For each error signal e in (x_e, y_e, theta_e, pos), pos = |(x_e, y_e)|:
IAE = int |e| dt, ISE = int e^2 dt, MAE = IAE/T, MSE = ISE/T, RMSE = sqrt(MSE), and the
largest |e| at or after the settling time. Integrals are left Riemann sums over the control
samples t_k = k dt, k = 0..N-1, T = N dt, so they equal the same sums over a recorded
trajectory. On the torque plant (chapter 4, CoM offset d) there is also `com`, the distance
of the centre of mass (x + d cos theta, y + d sin theta) from the reference's point d ahead,
the point chapter 4's schemes control (`sim.com_error`), with the same statistics (`com_*`);
`pos` is always the axle centre, the pose. effort = int (u1^2 + u2^2) dt. A draw whose
state stops being finite or leaves the bound is flagged `diverged` and its accumulators
freeze at the last good step, so no NaN reaches an aggregate.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from jax import Array

from .params import leaf, pytree_dataclass

ERROR_SIGNALS = ("x_e", "y_e", "theta_e", "pos")
COM_SIGNALS = ("com",)  # only on the torque plant (`sim.has_com`)
STATS = ("mse", "mae", "rmse", "iae", "ise", "max")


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


def signals(com: bool = False) -> tuple[str, ...]:
    return ERROR_SIGNALS + (COM_SIGNALS if com else ())


def names(com: bool = False) -> list[str]:
    """The metric names `finalize` returns, in order (with `com`: also the `com_*` ones)."""
    return [f"{s}_{k}" for s in signals(com) for k in STATS] + ["effort", "diverged"]


def init(zero: Array, com: bool = False) -> dict[str, Array]:
    acc = {}
    for s in signals(com):
        acc[f"{s}_iae"] = zero
        acc[f"{s}_ise"] = zero
        acc[f"{s}_max"] = zero
    acc["effort"] = zero
    return acc


def _norm(a: Array, b: Array) -> Array:
    r2 = a**2 + b**2
    return jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)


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


def update(
    acc: dict[str, Array],
    e: dict[str, Array],
    u1: Array,
    u2: Array,
    t: Array,
    dt: float,
    mp: MetricParams,
    live: Array,
) -> dict[str, Array]:
    """Add one control sample; `live` is False once the draw has diverged.

    Masked by selects, never by multiplying with 0, so the non-finite errors of a diverged
    draw never reach its accumulators.
    """
    settled = live & (t >= mp.t_settle)
    out = {}
    for s in e:
        a = jnp.abs(e[s])
        out[f"{s}_iae"] = jnp.where(live, acc[f"{s}_iae"] + dt * a, acc[f"{s}_iae"])
        out[f"{s}_ise"] = jnp.where(live, acc[f"{s}_ise"] + dt * a * a, acc[f"{s}_ise"])
        out[f"{s}_max"] = jnp.where(settled, jnp.maximum(acc[f"{s}_max"], a), acc[f"{s}_max"])
    out["effort"] = jnp.where(live, acc["effort"] + dt * (u1 * u1 + u2 * u2), acc["effort"])
    return out


def finalize(acc: dict[str, Array], horizon: float, diverged: Array) -> dict[str, Array]:
    """Accumulators -> the metrics of `names()`."""
    out = {}
    for s in (s for s in ERROR_SIGNALS + COM_SIGNALS if f"{s}_iae" in acc):
        iae, ise = acc[f"{s}_iae"], acc[f"{s}_ise"]
        mse = ise / horizon
        out[f"{s}_mse"] = mse
        out[f"{s}_mae"] = iae / horizon
        out[f"{s}_rmse"] = jnp.sqrt(mse)
        out[f"{s}_iae"] = iae
        out[f"{s}_ise"] = ise
        out[f"{s}_max"] = acc[f"{s}_max"]
    out["effort"] = acc["effort"]
    out["diverged"] = diverged
    return out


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


# --- units (issue 13): what every metric is measured in, for honest axes and tables ------

SIGNAL_UNITS = {"x_e": "m", "y_e": "m", "theta_e": "rad", "pos": "m", "com": "m"}
# the estimated quantities (sim.truths) and their units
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
SETTLED = {f"{s}_max" for s in ERROR_SIGNALS + COM_SIGNALS}  # over t >= t_settle only


def _stat_unit(stat: str, u: str) -> str:
    return {"mse": f"{u}^2", "ise": f"{u}^2 s", "iae": f"{u} s"}.get(stat, u)


def unit(name: str, plant: str | None = None) -> str | None:
    """The unit of metric `name`; `plant` ("kinematic" or the model kind of a plant with
    motors: "dc_servo", "pioneer", "torque") decides effort's. None where unknown (a metric
    defined elsewhere, or effort without a plant)."""
    if name == "effort":
        return EFFORT_UNITS.get(plant) if plant else None
    if name == "diverged":
        return ""
    if name.startswith("det_"):  # detection (detection_names): times in s, 0/1 indicators
        if name == "det_onset" or name.endswith(("_t_alarm", "_delay", "_window")):
            return "s"
        if name.endswith(("_false_alarm", "_detected")):
            return ""
    for s, u in SIGNAL_UNITS.items():
        for k in STATS:
            if name == f"{s}_{k}":
                return _stat_unit(k, u)
    for n, u in ESTIMATE_UNITS.items():
        if name in (f"{n}_est_rms", f"{n}_est_peak"):
            return u
        if name == f"{n}_delay":
            return "s"
    return None


def input_kind(plant: str, model) -> str:
    """What u1, u2 are (the key of EFFORT_UNITS): "kinematic" on the kinematic plant, else
    the kind of `model` (a model object or its kind)."""
    if plant == "kinematic":
        return "kinematic"
    if isinstance(model, str):
        return model
    from .robot import MODELS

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
