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

What is on is static (`SensorSpec`, fixed at trace time from the config and the sweep's drawn
keys): a scenario without `[sensors]` compiles to exactly the step it had before, with no
random-number work and the plant state passed through as the measurement.
"""

from __future__ import annotations

import dataclasses
import math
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
class SensorParams:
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


NOISE_KEYS = ("std_x", "std_y", "std_theta", "std_v", "std_w")
BIAS_KEYS = ("bias_x", "bias_y", "bias_theta", "bias_v", "bias_w")


@dataclasses.dataclass(frozen=True)
class SensorSpec:
    """Which parts of the measurement model are compiled in (static)."""

    noise: bool = False
    bias: bool = False
    ticks: bool = False
    delay_max: int = 0

    @property
    def on(self) -> bool:
        return self.noise or self.bias or self.ticks or self.delay_max > 0

    def with_keys(self, keys) -> SensorSpec:
        """This spec with the parts switched on that drawn `sensors.*` keys need."""
        names = {k.split(".", 1)[1] for k in keys if k.startswith("sensors.")}
        return dataclasses.replace(
            self,
            noise=self.noise or bool(names & set(NOISE_KEYS)),
            bias=self.bias or bool(names & set(BIAS_KEYS)),
            ticks=self.ticks or "ticks" in names,
        )


def spec_for(p: SensorParams, delay_max: int = 0) -> SensorSpec:
    """The static spec a scenario's sensor numbers need (a part is on where it is nonzero)."""
    return SensorSpec(
        noise=any(getattr(p, k) != 0 for k in NOISE_KEYS),
        bias=any(getattr(p, k) != 0 for k in BIAS_KEYS),
        ticks=p.ticks != 0,
        delay_max=int(delay_max),
    )


class SensorState(NamedTuple):
    """Carried between steps: the draw's noise key, the encoders' tick fractions, the ring
    buffer of past samples (one array of delay_max + 1 per channel); () where a part is off."""

    key: Any
    frac: Any
    buf: Any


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


def _sample(
    spec: SensorSpec,
    p: SensorParams,
    truth,
    model,
    s: PlantState,
    key: Any,
    frac: Any,
    k: Array,
    dt: float,
) -> tuple[tuple, Any]:
    """This step's (undelayed) measurement of `s` and the encoders' new fractions."""
    x, y, th, v, w = s
    if spec.ticks:
        tk = p.ticks
        on = tk > 0
        n_r, f_r = encoder_counts(frac[0], (v + truth.h * w) / truth.r, tk, dt)
        n_l, f_l = encoder_counts(frac[1], (v - truth.h * w) / truth.r, tk, dt)
        scale = 2.0 * math.pi / (jnp.where(on, tk, 1.0) * dt)
        rate_r, rate_l = n_r * scale, n_l * scale
        v = jnp.where(on, 0.5 * model.r * (rate_r + rate_l), v)
        w = jnp.where(on, 0.5 * model.r * (rate_r - rate_l) / model.h, w)
        frac = (jnp.where(on, f_r, frac[0]), jnp.where(on, f_l, frac[1]))
    out = [x, y, th, v, w]
    if spec.bias:
        out = [a + getattr(p, b) for a, b in zip(out, BIAS_KEYS, strict=True)]
    if spec.noise:
        n = step_noise(key, k, jnp.result_type(x))  # a tuple of 5 scalars
        stds = [p.std_scale * getattr(p, sd) for sd in NOISE_KEYS]
        out = [a + sd * n[c] for c, (a, sd) in enumerate(zip(out, stds, strict=True))]
    return tuple(out), frac


def init(spec: SensorSpec, p: SensorParams, truth, model, s0: PlantState, dt: float):
    """(state, measurement at step 0) for a run starting in plant state `s0`."""
    key = draw_key(p) if spec.noise else ()
    frac = (0.0 * s0.v, 0.0 * s0.v) if spec.ticks else ()
    y0, frac = _sample(spec, p, truth, model, s0, key, frac, jnp.int32(0), dt)
    buf = ()
    if spec.delay_max > 0:
        buf = tuple(jnp.full((spec.delay_max + 1,), a) for a in y0)
    # step 0 measures again from the initial fractions: keep them, so step 0 repeats y0
    frac0 = (0.0 * s0.v, 0.0 * s0.v) if spec.ticks else ()
    return SensorState(key, frac0, buf), PlantState(*y0)


def measure(
    spec: SensorSpec,
    p: SensorParams,
    truth,
    model,
    state: SensorState,
    s: PlantState,
    k: Array,
    dt: float,
) -> tuple[SensorState, PlantState]:
    """One step: the measurement the controller sees at step k of plant state `s`."""
    y, frac = _sample(spec, p, truth, model, s, state.key, state.frac, k, dt)
    buf = state.buf
    if spec.delay_max > 0:
        size = spec.delay_max + 1
        slot = jnp.mod(k, size)
        buf = tuple(
            jax.lax.dynamic_update_index_in_dim(b, a, slot, 0) for b, a in zip(buf, y, strict=True)
        )
        d = jnp.clip(jnp.round(p.delay), 0, spec.delay_max).astype(jnp.int32)
        read = jnp.mod(k - d, size)
        y = tuple(jax.lax.dynamic_index_in_dim(b, read, 0, keepdims=False) for b in buf)
    return SensorState(state.key, frac, buf), PlantState(*y)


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
