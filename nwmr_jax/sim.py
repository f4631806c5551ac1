"""The closed loop: its parts composed into one control step, and rollouts by `lax.scan`.

One step (period dt, the command held over it) runs the loop's parts (`parts.Part`) in the
order of `PARTS`, each over its own state in `Carry`, sharing a `parts.LoopContext`:

    sensors    meas = measure(plant state)                  sensors.part (exact: the state)
    scheme     cstate, cmd, est = scheme.step(gains, cstate, Context(nominal model, limits,
                                                               meas, ref, t, dt))
    actuator   u = saturate(true model, cmd)                actuator limits
    metrics    diverged, acc = the metric groups' accumulators, metrics.part
    plant      plant = RK4(derivative with faults and disturbances at each stage, u held, dt)

`make_rollout(spec)` returns `rollout(scenario) -> (metrics, signals)`; it closes over
structure only (the scheme, dt, the number of steps, which metrics and sensor parts are
compiled), every number is a leaf of `scenario`. Jit it, vmap it over draws:
`jax.jit(jax.vmap(rollout, in_axes=(axes,)))`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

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
from .parts import LoopContext, Part, stateless
from .references import Figure8, evaluate
from .robot import PLANTS, DCServo, PlantState, realised_velocity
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
    sensors: Any = dataclasses.field(  # the registered sensor parts' keys too (sensors.register)
        default_factory=lambda: _sensors.SensorParams(), metadata={"doc": "measurement model"}
    )
    detection: tuple[metrics.DetectorParams, ...] = ()  # one per SimSpec.detection estimate


@dataclasses.dataclass(frozen=True)
class SimSpec:
    """The static structure of a run: fixed at trace time, not drawable.

    `scheme` is a registered scheme's name or a `Scheme` itself (`nwmr_jax.sim_spec` builds
    one with the config file's checks). `metrics`: the metric groups compiled
    (`metrics.METRICS`, those that apply to the run); None: every group.
    """

    scheme: str | Scheme
    dt: float
    n_steps: int
    substeps: int = 1
    record_every: int = 1
    sensors: _sensors.SensorSpec = _sensors.SensorSpec()
    detection: metrics.DetectionSpec | None = None
    metrics: tuple[str, ...] | None = None

    @property
    def horizon(self) -> float:
        return self.n_steps * self.dt

    @property
    def scheme_name(self) -> str:
        return scheme_name(self.scheme)

    def asking(self, metric_names: Iterable[str]) -> SimSpec:
        """This spec compiling the metric groups a study asks for with `metric_names` (a
        sweep's [plots] metrics, a tune's objective): every group that is not on demand, and
        the on-demand ones a name needs (`metrics.asked`: com_*)."""
        return dataclasses.replace(self, metrics=metrics.asked(metric_names))


class Carry(NamedTuple):
    """The loop's state: each part's own (`PARTS`), by name. The field order is the layout of
    the compiled loop's carry, kept from before the loop was composed of parts (a permuted
    carry compiles to a permuted program)."""

    plant: PlantState
    scheme: Any
    actuator: Any
    metrics: metrics.MetricsState
    sensors: Any = ()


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


def scheme_context(p: Scenario, meas, ref, t, dt: float) -> Context:
    """What the scheme sees at time t (None at init): its nominal model, the command limits,
    the measurement and the reference; never the true plant."""
    return Context(p.model, p.limits, meas, ref, None, t, dt)


def scheme_estimates(scheme_name: str | Scheme, p: Scenario, dt: float) -> list[str]:
    """Every estimate `scheme_name`'s step returns, with or without a truth (traced only)."""
    scheme = get_scheme(scheme_name)

    def estimates(p):
        s0 = initial_state(p)
        ref0 = evaluate(p.reference, jnp.asarray(0.0, dtype=float_dtype()))
        c0 = scheme.init(p.gains, scheme_context(p, s0, ref0, None, dt))
        return scheme.step(p.gains, c0, scheme_context(p, s0, ref0, 0.0 * s0.x, dt))[2]

    return list(jax.eval_shape(estimates, p))


# --- the parts of the loop that belong to no lower module ----------------------------------


def scheme_part(scheme: Scheme) -> Part:
    """The scheme as a loop part: its outputs `cmd` (the `Command`) and `est` (its estimates;
    at init their shapes, traced without compute, for the metrics' accumulators)."""

    def init(p, ctx):
        meas = ctx.out["meas"]
        c0 = scheme.init(p.gains, scheme_context(p, meas, ctx.ref, None, ctx.dt))
        t0 = 0.0 * meas.x
        est = jax.eval_shape(
            lambda: scheme.step(p.gains, c0, scheme_context(p, meas, ctx.ref, t0, ctx.dt))[2]
        )
        return c0, {"est": est}

    def step(p, cstate, ctx):
        c = scheme_context(p, ctx.out["meas"], ctx.ref, ctx.t, ctx.dt)
        cstate, cmd, est = scheme.step(p.gains, cstate, c)
        return cstate, {"cmd": cmd, "est": est}

    return Part(init, step)


def actuator_part(plant) -> Part:
    """The actuators: the true model's limits on the commanded inputs (plants with motors);
    the faults act on what they deliver inside the plant's derivative (`plant_part`)."""

    def step(p, ctx):
        cmd = ctx.out["cmd"]
        u1, u2 = ctx.truth.saturate(cmd.u1, cmd.u2) if plant.has_motors else (cmd.u1, cmd.u2)
        return {"u1": u1, "u2": u2}

    return stateless(step)


def plant_part(plant, substeps: int) -> Part:
    """The plant: RK4 with zero-order hold of its derivative, the faults and disturbances
    switched at the control instant; a draw the metrics judged diverged keeps its state."""

    def init(p, ctx):
        return initial_state(p), {}

    def step(p, s, ctx):
        t, truth, u1, u2 = ctx.t, ctx.truth, ctx.out["u1"], ctx.out["u2"]
        s0 = plant.hold(s, u1, u2)
        on = (_faults.windows_on(p.faults, t), _faults.windows_on(p.disturbances, t))

        def f(tt, ss):
            return plant.derivative(truth, p.faults, p.disturbances, tt, ss, u1, u2, on)

        s1 = rk4(f, t, s0, ctx.dt, substeps)
        # Divergence is judged on the state the step starts from (and on the final state at
        # the end), so the flag and every accumulator read the carried state instead of each
        # recomputing the RK4 chain and the controller (XLA's CPU fusions make one output per
        # fusion). The accumulated samples are the same as judging s1: a sample counts while
        # its state is good.
        now = ctx.out["diverged"]
        s1 = jax.tree.map(lambda new, old: jnp.where(now, old, new), s1, s)
        v_real, w_real = realised_velocity(truth, p.faults, p.disturbances, t, s0, on)
        return s1, {"v_real": v_real, "omega_real": w_real}

    return Part(init, step)


# the order of the parts in a step; the parts of a tuple are computed once together: the
# scheme's and the actuator's outputs feed every state variable, accumulator and observer
# update, and XLA's CPU backend would otherwise recompute them in each (`barrier`)
PARTS = ("sensors", ("scheme", "actuator"), "metrics", "plant")


def _stages() -> list[tuple[str, ...]]:
    return [stage if isinstance(stage, tuple) else (stage,) for stage in PARTS]


def parts_of(spec: SimSpec) -> dict[str, Part]:
    """The loop's parts for `spec`, by name (structure only: every number is a leaf)."""
    scheme = get_scheme(spec.scheme)
    plant = PLANTS[scheme.plant]
    return {
        "sensors": _sensors.part(spec.sensors),
        "scheme": scheme_part(scheme),
        "actuator": actuator_part(plant),
        "metrics": metrics.part(plant, spec.metrics, spec.detection),
        "plant": plant_part(plant, spec.substeps),
    }


def make_step(spec: SimSpec, record: bool = False) -> Callable:
    """The closed-loop step `step(p, truth, carry, k) -> (carry, signals)` of `spec.scheme`:
    the parts of `parts_of(spec)` in the order of `PARTS`, each over its state in `Carry`."""
    parts, dt = parts_of(spec), spec.dt

    def step(p: Scenario, truth, carry: Carry, k: Array):
        t = k.astype(float_dtype()) * dt
        ctx = LoopContext(k, t, dt, evaluate(p.reference, t), truth, carry.plant, {})
        new = {}
        for names in _stages():
            outs: dict = {}
            for name in names:
                new[name], out = parts[name].step(p, getattr(carry, name), ctx.given(outs))
                outs.update(out)
            if len(names) > 1:
                states = tuple(new[n] for n in names)
                states, values = materialize((states, tuple(outs.values())), t)
                new.update(zip(names, states, strict=True))
                outs = dict(zip(outs, values, strict=True))
            ctx = ctx.given(outs)
        return Carry(**new), (recorded(spec, ctx) if record else None)

    return step


def initial_carry(spec: SimSpec, parts: dict[str, Part], p: Scenario, truth) -> Carry:
    """Every part's initial state: the plant's first (the others start from its state),
    then the others in the order of `PARTS`, each reading the outputs of those before."""
    t0 = jnp.asarray(0.0, dtype=float_dtype())
    ctx = LoopContext(jnp.int32(0), t0, spec.dt, evaluate(p.reference, t0), truth, None, {})
    s0, out = parts["plant"].init(p, ctx)
    ctx = ctx._replace(plant=s0).given(out)
    states = {"plant": s0}
    for name in (n for names in _stages() for n in names if n != "plant"):
        states[name], out = parts[name].init(p, ctx)
        ctx = ctx.given(out)
    return Carry(**states)


def recorded(spec: SimSpec, ctx: LoopContext) -> dict[str, Array]:
    """The signals `nwmr run` records at one step (trajectory.parquet's columns)."""
    s, ref, out = ctx.plant, ctx.ref, ctx.out
    cmd, est = out["cmd"], out["est"]
    sig = {
        "t": ctx.t,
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
        "v_real": out["v_real"],
        "omega_real": out["omega_real"],
        "v_c": cmd.v_c,
        "omega_c": cmd.w_c,
        "u1": out["u1"],
        "u2": out["u2"],
        "diverged": out["diverged"],
        **out["signals"],  # the metrics' own: x_e, y_e, theta_e, <estimate>_true, com_*
    }
    if spec.sensors.on:
        for name, value in zip(_sensors.CHANNELS, out["meas"], strict=True):
            sig[f"{name}_meas"] = value
    for name, value in est.items():
        sig[f"{name}_hat"] = value
    if "dv" in est:  # what a fault observer fed the commands estimates (robot.truths)
        sig["dv_lumped_true"] = cmd.v_c - out["v_real"]
        sig["dw_lumped_true"] = cmd.w_c - out["omega_real"]
    return {k: jnp.broadcast_to(v, jnp.shape(s.x)) for k, v in sig.items()}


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
    parts = parts_of(spec)
    step = make_step(spec, record)
    n, every = spec.n_steps, spec.record_every
    if segments is not None and (record or segments < 1):
        raise ValueError(f"segments={segments}: a positive count, for metrics-only rollouts")
    if record and n % every:
        raise ValueError(f"record_every={every} must divide the number of steps {n}")

    def rollout(p: Scenario):
        truth = true_model(p)
        carry = initial_carry(spec, parts, p, truth)

        def done(c: Carry):
            last = jnp.int32(n - 1)
            return parts["metrics"].finish(p, c.metrics, c.plant, last, spec.dt, spec.horizon)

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
