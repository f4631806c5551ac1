"""Measurement model: what the controllers and observers see instead of the plant's state.

For the measured pose (x, y, theta) and drive velocities (v, omega), in this order:

    velocities  wheel encoders (if ticks > 0): each wheel's angle advances by its true speed
                (v +- h omega) / r over the control period (true r, h); the encoder counts the
                whole ticks crossed, keeping the fraction of a tick for the next period, and the
                robot turns the counts back into (v, omega) with its *nominal* r and h;
    every channel  + bias + std_scale * std * n_k, n_k standard normal, white over the steps;
    delay       the sample of d steps ago (d a whole number <= the static delay_max; before
                step d the first sample), from a ring buffer of delay_max + 1 samples.

Randomness (DESIGN: Randomness): the draw's key is jax.random's fold_in(key(seed), draw); the
noise of step k and channel c (x, y, theta, v, omega) is a counter-based hash of (that key,
k, c) turned into a standard normal (`step_noise`), so a draw's noise depends only on (seed,
draw, step, channel), never on the chunk size, device count, process count or on which
channels are on. `draw` is a leaf: a sweep
sets it to the global draw index, `nwmr run` to 0 (or the config's `sensors.draw`).

Each of the four is a sensor part (`Sensor`: init and step over its own state, turning the
measurement so far into the next) in the registry `SENSORS`, in the order above: `encoders`,
`bias`, `noise`, `delay`; `register` adds one, with its own keys in the [sensors] table. What
is on is static (`SensorSpec.parts`, fixed at trace time from the config's nonzero keys and
the sweep's drawn keys): a scenario without `[sensors]` compiles to exactly the step it had
before, with no random-number work and the plant state passed through as the measurement.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .barrier import materialize
from .params import leaf, pytree_dataclass
from .parts import Part
from .robot import PlantState
from .trig import cos_sin

CHANNELS = ("x", "y", "theta", "v", "omega")


@pytree_dataclass
class BaseSensorParams:
    """The numbers of the measurement model (all zero: exact measurements)."""

    std_x: float = leaf(0.0, "white noise std on the measured x", ge=0, unit="m")
    std_y: float = leaf(0.0, "white noise std on the measured y", ge=0, unit="m")
    std_theta: float = leaf(0.0, "white noise std on the measured heading", ge=0, unit="rad")
    std_v: float = leaf(0.0, "white noise std on the measured linear velocity", ge=0, unit="m/s")
    std_w: float = leaf(0.0, "white noise std on the measured angular velocity", ge=0, unit="rad/s")
    std_scale: float = leaf(
        1.0, "multiplies every std_* (one noise-level axis for sweeps to draw or grid)", ge=0
    )
    bias_x: float = leaf(0.0, "constant bias of the measured x", unit="m")
    bias_y: float = leaf(0.0, "constant bias of the measured y", unit="m")
    bias_theta: float = leaf(0.0, "constant bias of the measured heading", unit="rad")
    bias_v: float = leaf(0.0, "constant bias of the measured linear velocity", unit="m/s")
    bias_w: float = leaf(0.0, "constant bias of the measured angular velocity", unit="rad/s")
    ticks: float = leaf(
        0.0, "wheel-encoder ticks per revolution (0: velocities not quantised)", ge=0
    )
    delay: float = leaf(
        0.0,
        "measurement delay in control samples, a whole number <= sensors.delay_max "
        "(drawn values are rounded)",
        ge=0,
    )
    seed: int = leaf(
        0,
        "seed of the noise streams (`nwmr run --seed`; a sweep sets its seed)",
        ge=0,
        le=2**31 - 1,
    )
    draw: int = leaf(
        0, "draw index of the noise stream (a sweep sets the global draw index)", ge=0, le=2**31 - 1
    )


SensorParams = BaseSensorParams  # with the registered parts' own keys (`register`)

NOISE_KEYS = ("std_x", "std_y", "std_theta", "std_v", "std_w")
BIAS_KEYS = ("bias_x", "bias_y", "bias_theta", "bias_v", "bias_w")


class SensorContext(NamedTuple):
    """What a sensor part may read: the true plant (its model and the state measured), the
    nominal model (what the robot's own conversions use), the step index and dt."""

    truth: Any
    model: Any
    plant: PlantState
    k: Array
    dt: float


class Sensor(NamedTuple):
    """One part of the measurement model: it turns the measurement so far into the next.

        init(spec, params, sctx, y) -> (state, y)     the measurement at step 0
        step(spec, params, state, sctx, y) -> (state, y)

    `y` is a `PlantState` of the measured channels (the plant's state before the first
    part), `params` the scenario's `SensorParams`, `sctx` a `SensorContext`, `spec` the
    static `SensorSpec`. `keys`: the fields of `SensorParams` that switch the part on where
    one is nonzero or drawn (`spec_for`, `SensorSpec.with_keys`); `params`: a parameter
    dataclass of its own numbers, added to the [sensors] table (`register`); `static`:
    whether the static spec alone switches it on (the delay, by the length of its buffer).
    """

    name: str
    keys: tuple[str, ...]
    init: Callable
    step: Callable
    params: type | None = None
    static: Callable[[Any], bool] | None = None


SENSORS: dict[str, Sensor] = {}  # in the order the parts act on the measurement


@dataclasses.dataclass(frozen=True)
class SensorSpec:
    """Which parts of the measurement model are compiled in (static): `parts`, their names
    (`SENSORS`), and the length of the delay buffer."""

    parts: tuple[str, ...] = ()
    delay_max: int = 0

    def compiled(self) -> list[Sensor]:
        """The parts compiled in, in the order they act."""
        return [
            s
            for s in SENSORS.values()
            if (s.static(self) if s.static is not None else s.name in self.parts)
        ]

    @property
    def on(self) -> bool:
        return bool(self.compiled())

    @property
    def noise(self) -> bool:
        return "noise" in self.parts

    @property
    def bias(self) -> bool:
        return "bias" in self.parts

    @property
    def ticks(self) -> bool:
        return "encoders" in self.parts

    def with_keys(self, keys) -> SensorSpec:
        """This spec with the parts switched on that drawn `sensors.*` keys need."""
        names = {k.split(".", 1)[1] for k in keys if k.startswith("sensors.")}
        drawn = {s.name for s in SENSORS.values() if s.static is None and names & set(s.keys)}
        return dataclasses.replace(self, parts=_ordered(set(self.parts) | drawn))


def _ordered(names) -> tuple[str, ...]:
    return tuple(n for n in SENSORS if n in names)


def spec_for(p: SensorParams, delay_max: int = 0) -> SensorSpec:
    """The static spec a scenario's sensor numbers need (a part is on where one of its keys
    is nonzero)."""
    on = {
        s.name
        for s in SENSORS.values()
        if s.static is None and any(getattr(p, k) != 0 for k in s.keys)
    }
    return SensorSpec(_ordered(on), int(delay_max))


def draw_key(p: SensorParams) -> tuple[Array, Array]:
    """The draw's key, fold_in(key(seed), draw), as its two uint32 words (carried)."""
    kd = jax.random.key_data(jax.random.fold_in(jax.random.key(p.seed), p.draw))
    return kd[..., 0], kd[..., 1]


_GOLDEN = np.uint32(0x9E3779B9)


def _mix(x: Array) -> Array:
    """lowbias32 (C. Wellons' integer hash): a bijection of uint32 with full avalanche."""
    x = x ^ (x >> 16)
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> 16)


def _uniform(bits: Array, dtype) -> Array:
    """A uniform in (0, 1) from 32 random bits (24 of them in float32)."""
    if np.dtype(dtype) == np.float32:
        return ((bits >> 8).astype(dtype) + 0.5) * np.float32(2.0**-24)
    return (bits.astype(dtype) + 0.5) * (2.0**-32)


def step_noise(key: tuple[Array, Array], k: Array, dtype) -> tuple[Array, ...]:
    """The 5 standard normals of step k, channel order `CHANNELS`.

    Counter-based: 6 uniforms u_j = mix(h_k + (j + 1) golden) from the step's hash
    h_k = mix(mix(k ^ key_1) + key_0), paired by Box-Muller into normals (the sixth unused).
    Not `jax.random` per step: on CPU a fold_in and a `normal` per step cost about 4x the whole
    closed-loop step (measured with `nwmr bench`), this about a third of it; the draw's key
    itself is jax.random's fold_in(key(seed), draw).
    """
    k0, k1 = key
    t = jnp.asarray(k).astype(dtype)
    h = materialize(_mix(_mix(jnp.asarray(k).astype(jnp.uint32) ^ k1) + k0), t)
    u = [_uniform(_mix(h + np.uint32((int(_GOLDEN) * (j + 1)) % 2**32)), dtype) for j in range(6)]
    u = materialize(u, t)
    out = []
    for a, b in ((0, 1), (2, 3), (4, 5)):
        r = jnp.sqrt(-2.0 * jnp.log(u[a]))
        c, s = cos_sin((2.0 * math.pi) * u[b])
        out += [r * c, r * s]
    return tuple(out[: len(CHANNELS)])


def encoder_counts(frac: Array, rate: Array, ticks: Array, dt: float) -> tuple[Array, Array]:
    """Whole ticks crossed in one period by a wheel turning at `rate` [rad/s], and the new
    fraction of a tick: c = frac + rate dt ticks / (2 pi), counts = floor(c), frac' = c - counts.
    """
    c = frac + rate * dt * ticks / (2.0 * math.pi)
    n = jnp.floor(c)
    return n, c - n


# --- the built-in sensor parts, in the order they act -----------------------------------


def _encoders(spec, p, frac, sc: SensorContext, y: PlantState):
    """Wheel encoders: the whole ticks each wheel's true angle crossed over the period (true
    r, h), turned back into (v, omega) with the nominal r, h; frac: each wheel's fraction of a
    tick kept for the next period (`encoder_counts`)."""
    truth, model, s, dt = sc.truth, sc.model, sc.plant, sc.dt
    tk = p.ticks
    on = tk > 0
    n_r, f_r = encoder_counts(frac[0], (s.v + truth.h * s.w) / truth.r, tk, dt)
    n_l, f_l = encoder_counts(frac[1], (s.v - truth.h * s.w) / truth.r, tk, dt)
    scale = 2.0 * math.pi / (jnp.where(on, tk, 1.0) * dt)
    rate_r, rate_l = n_r * scale, n_l * scale
    v = jnp.where(on, 0.5 * model.r * (rate_r + rate_l), y.v)
    w = jnp.where(on, 0.5 * model.r * (rate_r - rate_l) / model.h, y.w)
    frac = (jnp.where(on, f_r, frac[0]), jnp.where(on, f_l, frac[1]))
    return frac, y._replace(v=v, w=w)


def _encoders_init(spec, p, sc: SensorContext, y: PlantState):
    # step 0 measures again from the initial fractions: keep them, so step 0 repeats y0
    _, y0 = _encoders(spec, p, (0.0 * sc.plant.v, 0.0 * sc.plant.v), sc, y)
    return (0.0 * sc.plant.v, 0.0 * sc.plant.v), y0


def _bias(spec, p, state, sc: SensorContext, y: PlantState):
    return (), PlantState(*(a + getattr(p, b) for a, b in zip(y, BIAS_KEYS, strict=True)))


def _noise(spec, p, key, sc: SensorContext, y: PlantState):
    """White noise: std_scale * std * n_k on each channel, n_k of step k (`step_noise`)."""
    n = step_noise(key, sc.k, jnp.result_type(y.x))  # a tuple of 5 scalars
    stds = [p.std_scale * getattr(p, sd) for sd in NOISE_KEYS]
    return key, PlantState(*(a + sd * n[c] for c, (a, sd) in enumerate(zip(y, stds, strict=True))))


def _delay_init(spec, p, sc: SensorContext, y: PlantState):
    return tuple(jnp.full((spec.delay_max + 1,), a) for a in y), y


def _delay(spec, p, buf, sc: SensorContext, y: PlantState):
    """The sample of d = round(p.delay) steps ago, from a ring buffer of delay_max + 1."""
    size, k = spec.delay_max + 1, sc.k
    slot = jnp.mod(k, size)
    buf = tuple(
        jax.lax.dynamic_update_index_in_dim(b, a, slot, 0) for b, a in zip(buf, y, strict=True)
    )
    d = jnp.clip(jnp.round(p.delay), 0, spec.delay_max).astype(jnp.int32)
    read = jnp.mod(k - d, size)
    return buf, PlantState(*(jax.lax.dynamic_index_in_dim(b, read, 0, keepdims=False) for b in buf))


def register(sensor: Sensor, overwrite: bool = False) -> Sensor:
    """Add a sensor part to the measurement model, after the registered ones.

    Its `params` (a parameter dataclass) become keys of the [sensors] table: `SensorParams`
    is rebuilt with their fields after the others (so register a part before building the
    scenarios that use it). A part of a registered name is a `ValueError` unless
    `overwrite`."""
    if sensor.name in SENSORS and not overwrite:
        raise ValueError(
            f"sensor {sensor.name!r} is already registered; overwrite=True replaces it"
        )
    SENSORS[sensor.name] = sensor
    _rebuild_params()
    return sensor


def unregister(name: str) -> Sensor:
    """Remove the sensor part `name` (and its keys) from the measurement model; return it."""
    sensor = SENSORS.pop(name)
    _rebuild_params()
    return sensor


def _rebuild_params() -> None:
    """`SensorParams`: the built-in keys, then each registered part's own (`Sensor.params`)."""
    global SensorParams
    extra = [
        (f.name, f.type, dataclasses.field(default=f.default, metadata=f.metadata))
        for s in SENSORS.values()
        if s.params is not None
        for f in dataclasses.fields(s.params)
    ]
    if not extra:
        SensorParams = BaseSensorParams
        return
    cls = dataclasses.make_dataclass("SensorParams", extra, bases=(BaseSensorParams,), frozen=True)
    cls.__doc__ = BaseSensorParams.__doc__
    cls.__module__ = __name__
    SensorParams = jax.tree_util.register_dataclass(cls)


for _s in (
    Sensor("encoders", ("ticks",), _encoders_init, _encoders),
    Sensor("bias", BIAS_KEYS, lambda spec, p, sc, y: _bias(spec, p, (), sc, y), _bias),
    Sensor("noise", NOISE_KEYS, lambda spec, p, sc, y: _noise(spec, p, draw_key(p), sc, y), _noise),
    Sensor("delay", (), _delay_init, _delay, static=lambda spec: spec.delay_max > 0),
):
    register(_s)


# --- the measurement model: its parts in order ------------------------------------------


def init(spec: SensorSpec, p: SensorParams, truth, model, s0: PlantState, dt: float):
    """(state, measurement at step 0) for a run starting in plant state `s0`: each compiled
    part's state, in the order they act."""
    sc = SensorContext(truth, model, s0, jnp.int32(0), dt)
    states, y = [], s0
    for sensor in spec.compiled():
        st, y = sensor.init(spec, p, sc, y)
        states.append(st)
    return tuple(states), PlantState(*y)


def measure(
    spec: SensorSpec,
    p: SensorParams,
    truth,
    model,
    state: tuple,
    s: PlantState,
    k: Array,
    dt: float,
) -> tuple[tuple, PlantState]:
    """One step: the measurement the controller sees at step k of plant state `s`."""
    sc = SensorContext(truth, model, s, k, dt)
    states, y = [], s
    for sensor, st in zip(spec.compiled(), state, strict=True):
        st, y = sensor.step(spec, p, st, sc, y)
        states.append(st)
    return tuple(states), PlantState(*y)


def part(spec: SensorSpec) -> Part:
    """The measurement model as a loop part (`parts.Part`): its output `meas` is what the
    scheme sees, the plant's state itself where no sensor model is compiled in (`spec.on`)."""
    if not spec.on:
        return Part(
            lambda p, ctx: ((), {"meas": ctx.plant}),
            lambda p, state, ctx: ((), {"meas": ctx.plant}),
        )

    def init_(p, ctx):
        state, y0 = init(spec, p.sensors, ctx.truth, p.model, ctx.plant, ctx.dt)
        return state, {"meas": y0}

    def step(p, state, ctx):
        state, y = measure(spec, p.sensors, ctx.truth, p.model, state, ctx.plant, ctx.k, ctx.dt)
        return state, {"meas": materialize(y, ctx.t)}  # computed once, not in each consumer

    return Part(init_, step)
