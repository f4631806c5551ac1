"""The closed loop: RK4 with zero-order hold, one control step, and rollouts by `lax.scan`.

One step (period dt, the command held over it):

    r = reference(t);  y = measure(plant)
    cstate, cmd, est = scheme.step(gains, cstate, Context(nominal model, limits, y, r, t, dt))
    u = saturate(true model, cmd)                  actuator limits
    plant = RK4(plant derivative with faults and disturbances at each stage, u held, dt)
    acc = metrics.update(acc, error(y, r), u)     running IAE / ISE / max / effort

`make_rollout(scheme, spec)` returns `rollout(scenario) -> (metrics, signals)`; it closes over
structure only (the scheme, dt, the number of steps), every number is a leaf of `scenario`.
Jit it, vmap it over draws: `jax.jit(jax.vmap(rollout, in_axes=(axes,)))`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from . import disturbances as _dist
from . import faults as _faults
from . import metrics
from . import sensors as _sensors
from .barrier import materialize
from .controllers.kinematic import VelocityLimits
from .disturbances import DisturbanceWindow, Uncertainty
from .dtype import float_dtype
from .faults import FaultWindow
from .observers import Context
from .params import group, leaf, pytree_dataclass
from .references import Figure8, evaluate
from .robot import PLANTS, DCServo, PlantState, realised_velocity, tracking_error
from .scan import checkpointed_scan
from .schemes import Scheme, get_scheme, scheme_name


@pytree_dataclass
class InitialCondition:
    """Initial state: an offset from the reference pose at t = 0, and the drive velocities.

    The position offset is (dx, dy) plus `offset` in the direction `offset_angle` measured
    from the reference's heading at t = 0 (0: ahead of it, pi/2: to its left), so a sweep can
    draw the direction and the size of the offset (section 3.3: the fuzzy tables are not
    symmetric in the sign of the error).
    """

    dx: float = leaf(0.0, "initial x minus the reference's x at t = 0", unit="m")
    dy: float = leaf(0.0, "initial y minus the reference's y at t = 0", unit="m")
    offset: float = leaf(
        0.0, "size of a further initial offset along offset_angle, added to dx, dy", unit="m"
    )
    offset_angle: float = leaf(
        0.0,
        "direction of `offset` from the reference's heading at t = 0 (0 ahead, pi/2 left)",
        unit="rad",
    )
    dtheta: float = leaf(0.0, "initial heading minus the reference's heading", unit="rad")
    v: float = leaf(0.0, "initial linear velocity of the drive", unit="m/s")
    w: float = leaf(0.0, "initial angular velocity of the drive", unit="rad/s")


@pytree_dataclass
class Scenario:
    """Every number of one closed-loop run; each field a leaf or a tree of leaves."""

    reference: Any = group(Figure8, "reference trajectory")
    model: Any = group(DCServo, "nominal model the controllers use; the plant is it perturbed")
    uncertainty: Uncertainty = group(Uncertainty, "true plant vs nominal model")
    limits: VelocityLimits = group(VelocityLimits, "command limits")
    initial: InitialCondition = group(InitialCondition, "initial condition")
    metrics: metrics.MetricParams = group(metrics.MetricParams, "metric settings")
    gains: Any = None
    faults: tuple[FaultWindow, ...] = ()
    disturbances: tuple[DisturbanceWindow, ...] = ()
    sensors: _sensors.SensorParams = group(_sensors.SensorParams, "measurement model")
    detection: tuple[metrics.DetectorParams, ...] = ()  # one per SimSpec.detection estimate


@dataclasses.dataclass(frozen=True)
class SimSpec:
    """The static structure of a run: fixed at trace time, not drawable.

    `scheme` is a registered scheme's name or a `Scheme` itself (`nwmr_jax.sim_spec` builds
    one with the config file's checks).
    """

    scheme: str | Scheme
    dt: float
    n_steps: int
    substeps: int = 1
    record_every: int = 1
    sensors: _sensors.SensorSpec = _sensors.SensorSpec()
    detection: metrics.DetectionSpec | None = None

    @property
    def horizon(self) -> float:
        return self.n_steps * self.dt

    @property
    def scheme_name(self) -> str:
        return scheme_name(self.scheme)


class Carry(NamedTuple):
    plant: PlantState
    ctrl: Any
    acc: dict
    diverged: Array
    sample: tuple  # (x_e, y_e, theta_e, u1, u2[, com_x_e, com_y_e]) of the previous step
    sensor: Any = ()  # the measurement model's state (sensors.SensorState), () without one


def rk4(f: Callable, t: Array, s: Any, dt: float, substeps: int = 1) -> Any:
    """Classical RK4 of s' = f(t, s) over [t, t + dt] in `substeps` equal steps."""
    h = dt / substeps

    def axpy(a, x, y):
        return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)

    def one(i, s):
        ti = t + i * h
        k1 = f(ti, s)
        k2 = f(ti + 0.5 * h, axpy(0.5 * h, k1, s))
        k3 = f(ti + 0.5 * h, axpy(0.5 * h, k2, s))
        k4 = f(ti + h, axpy(h, k3, s))
        return jax.tree.map(
            lambda si, a, b, c, d: si + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d), s, k1, k2, k3, k4
        )

    if substeps == 1:
        return one(0, s)
    return jax.lax.fori_loop(0, substeps, one, s)


def true_model(p: Scenario):
    """The plant's parameters: the nominal model moved by the scenario's uncertainty."""
    return p.model.perturbed(p.uncertainty)


def initial_state(p: Scenario) -> PlantState:
    r0 = evaluate(p.reference, jnp.asarray(0.0, dtype=float_dtype()))
    i = p.initial
    x0 = r0.x + i.dx + i.offset * jnp.cos(r0.theta + i.offset_angle)
    y0 = r0.y + i.dy + i.offset * jnp.sin(r0.theta + i.offset_angle)
    return PlantState(x0, y0, r0.theta + i.dtheta, 0.0 * r0.x + i.v, 0.0 * r0.x + i.w)


def truths(p: Scenario, plant, truth, t, s: PlantState, u1, u2) -> dict[str, Array]:
    """True values of the quantities observers estimate, for `<name>_true` columns.

    dv, dw: the velocity faults (2.7)/(4.1), the fault alone. A fault observer fed the
    commanded velocities (notes 3) estimates the command minus the realised velocity, which
    is the fault plus the inner loop's error v_c - v (plus slip): the recording holds that as
    `dv_lumped_true`, `dw_lumped_true` beside `dv_true`, `dw_true` (the metrics `dv_est_*`
    compare with the fault alone). v, w: the drive velocities; Dv, Dw: the lumped
    disturbance relative to the *nominal* model, v' minus the part of it the plant kind says
    that model knows (`known_accel`: k1 u1 + k2 v for the velocity plant (2.30), B tau for the
    torque plant (3.15)), which holds input faults, model error and external disturbances
    together.
    """
    dv, dw = _faults.velocity_deviation(p.faults, t, s.v, s.w, truth.h)
    out = {"dv": dv, "dw": dw, "v": s.v, "w": s.w}
    if plant.has_motors:
        ds = plant.derivative(truth, p.faults, p.disturbances, t, s, u1, u2)
        a_v, a_w = plant.known_accel(p.model, s, u1, u2)
        out["Dv"] = ds.v - a_v
        out["Dw"] = ds.w - a_w
        ext_v, ext_w = _dist.lumped(p.disturbances, t)
        out["Dv_ext"], out["Dw_ext"] = ext_v + 0.0 * s.v, ext_w + 0.0 * s.v
    return out


def truth_names(plant) -> tuple[str, ...]:
    """The keys `truths` returns for `plant`."""
    motors = ("Dv", "Dw", "Dv_ext", "Dw_ext") if plant.has_motors else ()
    return ("dv", "dw", "v", "w", *motors)


def fault_onset(p: Scenario) -> Array:
    """The earliest fault window's t_on (inf without faults): where detection delays start."""
    onset = jnp.asarray(jnp.inf, dtype=float_dtype())
    for f in p.faults:
        onset = jnp.minimum(onset, f.t_on)
    return onset


def detection_onset(p: Scenario) -> Array:
    """The earliest t_on of the fault windows that change anything (inf if none does): a draw
    whose magnitudes are all drawn at rest is fault-free for the detection statistics."""
    onset = jnp.asarray(jnp.inf, dtype=float_dtype())
    for f in p.faults:
        onset = jnp.minimum(onset, jnp.where(_faults.is_fault(f), f.t_on, jnp.inf))
    return onset


def scheme_context(p: Scenario, meas, ref, t, dt: float) -> Context:
    """What the scheme sees at time t (None at init): its nominal model, the command limits,
    the measurement and the reference; never the true plant."""
    return Context(p.model, p.limits, meas, ref, None, t, dt)


def estimated_names(scheme, p: Scenario, c0, s0, ref0, dt: float) -> list[str]:
    """The estimates of `scheme` that have a truth, found by tracing its step (no compute)."""
    out = jax.eval_shape(
        lambda p, c, s, r: scheme.step(p.gains, c, scheme_context(p, s, r, 0.0 * s.x, dt))[2],
        p,
        c0,
        s0,
        ref0,
    )
    return [n for n in out if n in truth_names(PLANTS[scheme.plant])]


def scheme_estimates(scheme_name: str | Scheme, p: Scenario, dt: float) -> list[str]:
    """Every estimate `scheme_name`'s step returns, with or without a truth (traced only)."""
    scheme = get_scheme(scheme_name)

    def estimates(p):
        s0 = initial_state(p)
        ref0 = evaluate(p.reference, jnp.asarray(0.0, dtype=float_dtype()))
        c0 = scheme.init(p.gains, scheme_context(p, s0, ref0, None, dt))
        return scheme.step(p.gains, c0, scheme_context(p, s0, ref0, 0.0 * s0.x, dt))[2]

    return list(jax.eval_shape(estimates, p))


def diverged_state(s: PlantState, bound: Array) -> Array:
    """A state that is not finite or leaves the bound (|x|, |y|, |v| or |omega| > bound)."""
    bad = ~jnp.all(jnp.stack([jnp.isfinite(a) for a in s]))
    bad = bad | (jnp.maximum(jnp.abs(s.x), jnp.abs(s.y)) > bound)
    return bad | (jnp.maximum(jnp.abs(s.v), jnp.abs(s.w)) > bound)


def accumulate(acc: dict, sample: tuple, k: Array, dt: float, mp, live: Array) -> dict:
    """Add the sample of step k (errors and inputs) to the running metrics.

    The closed-loop step adds the *previous* step's sample, carried over, and `rollout` adds
    the last one at the end: the sums are the same, and the accumulators read carried (stored)
    values instead of recomputing the tracking error inside each of their XLA fusions.
    Step -1 is a zero sample, which adds nothing.
    """
    x_e, y_e, th_e, u1, u2, *com = sample
    t = k.astype(float_dtype()) * dt
    e = metrics.errors(x_e, y_e, th_e, tuple(com) or None)
    return metrics.update(acc, e, u1, u2, t, dt, mp, live)


def has_com(plant) -> bool:
    """Whether runs on `plant` get the centre-of-mass metrics `com_*` (static, by plant kind:
    the torque plant, whose pose is the axle centre and whose CoM sits d ahead of it)."""
    return plant.name == "torque"


def com_error(x, y, theta, ref, d) -> tuple[Array, Array]:
    """The centre of mass (x + d cos theta, y + d sin theta) minus the reference's point d
    ahead (x_d + d cos theta_d, y_d + d sin theta_d), the point chapter 4's schemes track
    (notes 12), in world axes; d is the true plant's offset."""
    return (
        x + d * jnp.cos(theta) - ref.x - d * jnp.cos(ref.theta),
        y + d * jnp.sin(theta) - ref.y - d * jnp.sin(ref.theta),
    )


def make_step(spec: SimSpec, record: bool = False) -> Callable:
    """The closed-loop step `step(p, truth, carry, k) -> (carry, signals)` of `spec.scheme`."""
    scheme = get_scheme(spec.scheme)
    plant = PLANTS[scheme.plant]
    dt, substeps = spec.dt, spec.substeps
    sens, det = spec.sensors, spec.detection
    com = has_com(plant)

    def step(p: Scenario, truth, carry: Carry, k: Array):
        t = k.astype(float_dtype()) * dt
        ref = evaluate(p.reference, t)
        s = carry.plant
        sensor, meas = carry.sensor, s
        if sens.on:  # static: without a measurement model the controller reads the state
            sensor, meas = _sensors.measure(sens, p.sensors, truth, p.model, sensor, s, k, dt)
            meas = materialize(meas, t)  # computed once, not inside each consumer's fusion
        cstate, cmd, est = scheme.step(p.gains, carry.ctrl, scheme_context(p, meas, ref, t, dt))
        u1, u2 = truth.saturate(cmd.u1, cmd.u2) if plant.has_motors else (cmd.u1, cmd.u2)
        # the controller's outputs feed every state variable, accumulator and observer update
        cstate, cmd, est, u1, u2 = materialize((cstate, cmd, est, u1, u2), t)
        s0 = plant.hold(s, u1, u2)

        on = (_faults.windows_on(p.faults, t), _faults.windows_on(p.disturbances, t))

        def f(tt, ss):
            return plant.derivative(truth, p.faults, p.disturbances, tt, ss, u1, u2, on)

        s1 = rk4(f, t, s0, dt, substeps)
        # Divergence is judged on the state the step starts from (and on the final state in
        # `rollout`), so the flag and every accumulator read the carried state instead of each
        # recomputing the RK4 chain and the controller (XLA's CPU fusions make one output per
        # fusion). The accumulated samples are the same as judging s1: a sample counts while
        # its state is good. A non-finite command adds no effort and makes s1 non-finite
        # (the plant integrates it), which flags the draw from the next sample on.
        now = carry.diverged | diverged_state(s, p.metrics.bound)
        live = ~now
        u_ok = jnp.isfinite(u1) & jnp.isfinite(u2)
        s1 = jax.tree.map(lambda new, old: jnp.where(now, old, new), s1, s)
        x_e, y_e, th_e = tracking_error(s.x, s.y, s.theta, ref.x, ref.y, ref.theta)
        sample = (x_e, y_e, th_e, jnp.where(u_ok, u1, 0.0), jnp.where(u_ok, u2, 0.0))
        if com:
            sample = (*sample, *com_error(s.x, s.y, s.theta, ref, truth.d))
        acc = accumulate(carry.acc, carry.sample, k - 1, dt, p.metrics, ~carry.diverged)
        tr = truths(p, plant, truth, t, s, u1, u2) if est else {}
        if est:  # estimation errors and detection delays (issue 3), only where there are estimates
            est_acc = metrics.estimation_update(
                carry.acc, est, tr, t, dt, p.metrics, fault_onset(p), live
            )
            acc = {**acc, **est_acc}
        if det is not None:  # static: the alarm and ROC accumulators only with [detection]
            det_acc = metrics.detection_update(
                carry.acc, det, p.detection, est, t, dt, detection_onset(p), live
            )
            acc = {**acc, **det_acc}
        new = Carry(s1, cstate, acc, now, sample, sensor)
        if not record:
            return new, None
        v_real, w_real = realised_velocity(truth, p.faults, p.disturbances, t, s0, on)
        sig = {
            "t": t,
            "x": s.x,
            "y": s.y,
            "theta": s.theta,
            "x_ref": ref.x,
            "y_ref": ref.y,
            "theta_ref": ref.theta,
            "v_ref": ref.v,
            "omega_ref": ref.w,
            "v": s.v,
            "omega": s.w,
            "v_real": v_real,
            "omega_real": w_real,
            "v_c": cmd.v_c,
            "omega_c": cmd.w_c,
            "u1": u1,
            "u2": u2,
            "x_e": x_e,
            "y_e": y_e,
            "theta_e": th_e,
            "diverged": now,
        }
        if sens.on:
            for name, value in zip(_sensors.CHANNELS, meas, strict=True):
                sig[f"{name}_meas"] = value
        for name, value in est.items():
            sig[f"{name}_hat"] = value
            if name in tr:
                sig[f"{name}_true"] = tr[name]
        if "dv" in est:  # what a fault observer fed the commands estimates (see `truths`)
            sig["dv_lumped_true"] = cmd.v_c - v_real
            sig["dw_lumped_true"] = cmd.w_c - w_real
        if com:
            sig["com_x_e"], sig["com_y_e"] = com_error(s.x, s.y, s.theta, ref, truth.d)
        sig = {k_: jnp.broadcast_to(v_, jnp.shape(s.x)) for k_, v_ in sig.items()}
        return new, sig

    return step


def make_rollout(spec: SimSpec, record: bool = False, segments: int | None = None) -> Callable:
    """`rollout(p) -> (metrics, signals)`: the whole run of `spec` for scenario `p`.

    With `record=False` the scan keeps only the running accumulators (signals is None); with
    `record=True` it also returns every `spec.record_every`-th step's signals. `segments`
    (static, metrics only): `checkpointed_scan` with that many segments (1: the steps under
    jax.checkpoint, no segments), for cheap reverse-mode gradients whose memory does not
    grow with the horizon; None (the default) compiles the plain scan.

    >>> import jax
    >>> import nwmr_jax as nw
    >>> rollout = jax.jit(nw.make_rollout(nw.sim_spec("kanayama", horizon=6.0)))
    >>> metrics, signals = rollout(nw.scenario("kanayama", {"initial.dy": 0.2}))
    >>> signals is None, bool(metrics["pos_max"] < 0.01)
    (True, True)
    """
    scheme = get_scheme(spec.scheme)
    step = make_step(spec, record)
    n, every = spec.n_steps, spec.record_every
    if segments is not None and (record or segments < 1):
        raise ValueError(f"segments={segments}: a positive count, for metrics-only rollouts")
    if record and n % every:
        raise ValueError(f"record_every={every} must divide the number of steps {n}")

    def rollout(p: Scenario):
        truth = true_model(p)
        s0 = initial_state(p)
        ref0 = evaluate(p.reference, jnp.asarray(0.0, dtype=float_dtype()))
        sensor0, meas0 = (), s0
        if spec.sensors.on:
            sensor0, meas0 = _sensors.init(spec.sensors, p.sensors, truth, p.model, s0, spec.dt)
        c0 = scheme.init(p.gains, scheme_context(p, meas0, ref0, None, spec.dt))
        zero = 0.0 * s0.x
        names = estimated_names(scheme, p, c0, meas0, ref0, spec.dt)
        com = has_com(PLANTS[scheme.plant])
        acc0 = {**metrics.init(zero, com), **metrics.estimation_init(names, zero)}
        if spec.detection is not None:
            acc0.update(metrics.detection_init(spec.detection, zero))
        sample0 = (zero,) * (7 if com else 5)
        carry = Carry(s0, c0, acc0, jnp.zeros(jnp.shape(zero), bool), sample0, sensor0)

        def done(c):
            diverged = c.diverged | diverged_state(c.plant, p.metrics.bound)
            acc = accumulate(c.acc, c.sample, jnp.int32(n - 1), spec.dt, p.metrics, ~c.diverged)
            out = metrics.finalize(acc, spec.horizon, diverged)
            out = {**out, **metrics.estimation_finalize(c.acc, names, fault_onset(p))}
            if spec.detection is not None:
                det_out = metrics.detection_finalize(
                    c.acc, spec.detection, p.detection, detection_onset(p)
                )
                out.update(det_out)
            return out

        def body(c, k):
            return step(p, truth, c, k)

        if not record:
            if segments is None:  # the step index carried, not scanned over: no array of
                # the horizon's length (forward-mode gradients' memory stays flat)

                def counted(kc, _):
                    k, c = kc
                    return (k + 1, body(c, k)[0]), None

                (_, carry), _ = jax.lax.scan(counted, (jnp.int32(0), carry), None, length=n)
            else:
                carry = checkpointed_scan(body, carry, n, segments)
            return done(carry), None
        ks = jnp.arange(n, dtype=jnp.int32)

        def block(c, kb):
            c, sig = jax.lax.scan(body, c, kb)
            return c, jax.tree.map(lambda a: a[0], sig)

        carry, sig = jax.lax.scan(block, carry, ks.reshape(n // every, every))
        return done(carry), sig

    return rollout
