"""Actuator faults (2.7), (2.27), (4.1), each active on a time window [t_on, t_off).

One `FaultWindow` covers every fault of the dissertation:

- velocity deviations (2.7) and all cases of chapter 3: the robot realises v - Delta_v,
  omega - Delta_omega with Delta = (a + b sin(freq t + phase)) * signal + c, where the signal
  is the drive's own velocity (v for Delta_v, omega for Delta_omega);
- loss of effectiveness and bias at the motor input (2.27): u_f = alpha u + du;
- wheel-level loss (4.1): omega_R = (1 - mu_R) omega_1, omega_L = (1 - mu_L) omega_2, which
  through (4.2) is a further velocity deviation.

Windows are applied in order; their velocity deviations add up and their input faults
compose. Where the dissertation's fault is "from t = 8 s", t_off is inf. The closed loop
samples the windows at the control instants (`windows_on(faults, t_k)`, passed as `on`): a
window is on for the whole control period [t_k, t_k + dt) when t_on <= t_k < t_off, so every
RK4 stage of a period sees the same switch state and the integration stays fourth order. The
edges are hard switches: a gradient with respect to t_on or t_off is zero almost everywhere.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .dtype import float_dtype
from .params import leaf, pytree_dataclass

INF = float("inf")


@pytree_dataclass
class FaultWindow:
    """One actuator fault, active for t_on <= t < t_off."""

    t_on: float = leaf(0.0, "time the fault starts", ge=0, unit="s")
    t_off: float = leaf(INF, "time the fault ends (inf: never)", gt=0, unit="s", inf=True)
    v_a: float = leaf(0.0, "Delta_v: constant fraction a of v (2.7)", ge=-1, le=1)
    v_b: float = leaf(0.0, "Delta_v: amplitude b of the sinusoidal fraction of v", ge=-1, le=1)
    v_freq: float = leaf(0.0, "Delta_v: angular frequency of the sinusoid", ge=0, unit="rad/s")
    v_phase: float = leaf(0.0, "Delta_v: phase of the sinusoid", unit="rad")
    v_c: float = leaf(0.0, "Delta_v: bias c", unit="m/s")
    w_a: float = leaf(0.0, "Delta_omega: constant fraction a of omega (2.7)", ge=-1, le=1)
    w_b: float = leaf(0.0, "Delta_omega: amplitude b of the sinusoidal fraction", ge=-1, le=1)
    w_freq: float = leaf(0.0, "Delta_omega: angular frequency of the sinusoid", ge=0, unit="rad/s")
    w_phase: float = leaf(0.0, "Delta_omega: phase of the sinusoid", unit="rad")
    w_c: float = leaf(0.0, "Delta_omega: bias c", unit="rad/s")
    alpha_1: float = leaf(1.0, "loss of effectiveness of input u1 (2.27)", gt=0, le=1)
    alpha_2: float = leaf(1.0, "loss of effectiveness of input u2 (2.27)", gt=0, le=1)
    du_1: float = leaf(0.0, "additive bias on input u1 (2.27)", unit="input units")
    du_2: float = leaf(0.0, "additive bias on input u2 (2.27)", unit="input units")
    mu_R: float = leaf(0.0, "right-wheel velocity loss mu_R (4.1)", ge=0, le=1)
    mu_L: float = leaf(0.0, "left-wheel velocity loss mu_L (4.1)", ge=0, le=1)


def windows_on(windows: tuple, t: Array) -> tuple[Array, ...]:
    """Switch state (1.0 or 0.0) of each window at time t: t_on <= t < t_off."""
    return tuple(jnp.where((t >= w.t_on) & (t < w.t_off), 1.0, 0.0) for w in windows)


# the fields whose value at rest (no fault) is listed: a window with all of them there is no fault
NO_FAULT = {
    **{k: 0.0 for k in ("v_a", "v_b", "v_c", "w_a", "w_b", "w_c", "du_1", "du_2", "mu_R", "mu_L")},
    "alpha_1": 1.0,
    "alpha_2": 1.0,
}


def is_fault(w: FaultWindow) -> Array:
    """Whether window `w` changes anything (a magnitude drawn as 0 makes a fault-free draw)."""
    return jnp.any(jnp.stack([jnp.asarray(getattr(w, k) != v) for k, v in NO_FAULT.items()]))


def fault_onset(faults: tuple[FaultWindow, ...]) -> Array:
    """The earliest window's t_on (inf without faults): where detection delays start."""
    onset = jnp.asarray(jnp.inf, dtype=float_dtype())
    for f in faults:
        onset = jnp.minimum(onset, f.t_on)
    return onset


def detection_onset(faults: tuple[FaultWindow, ...]) -> Array:
    """The earliest t_on of the windows that change anything (inf if none does): a draw
    whose magnitudes are all drawn at rest is fault-free for the detection statistics."""
    onset = jnp.asarray(jnp.inf, dtype=float_dtype())
    for f in faults:
        onset = jnp.minimum(onset, jnp.where(is_fault(f), f.t_on, jnp.inf))
    return onset


def velocity_deviation(
    faults: tuple[FaultWindow, ...],
    t: Array,
    v: Array,
    w: Array,
    h: Array,
    on: tuple[Array, ...] | None = None,
) -> tuple[Array, Array]:
    """Total (Delta_v, Delta_omega) at time t for drive velocities (v, w), (2.7) + (4.1)/(4.2).

    `h` is half the wheel track of the true plant, which maps wheel losses to body velocities:
    Delta_v = (mu_R (v + h w) + mu_L (v - h w)) / 2,
    Delta_w = (mu_R (v + h w) - mu_L (v - h w)) / 2h.
    `on` gives each window's switch state (default: `windows_on(faults, t)`).
    """
    on = windows_on(faults, t) if on is None else on
    dv = jnp.zeros_like(v * t)
    dw = jnp.zeros_like(w * t)
    for f, on_f in zip(faults, on, strict=True):
        wr, wl = f.mu_R * (v + h * w), f.mu_L * (v - h * w)
        dv = dv + on_f * (
            (f.v_a + f.v_b * jnp.sin(f.v_freq * t + f.v_phase)) * v + f.v_c + 0.5 * (wr + wl)
        )
        dw = dw + on_f * (
            (f.w_a + f.w_b * jnp.sin(f.w_freq * t + f.w_phase)) * w + f.w_c + (wr - wl) / (2.0 * h)
        )
    return dv, dw


def motor_input(
    faults: tuple[FaultWindow, ...],
    t: Array,
    u1: Array,
    u2: Array,
    on: tuple[Array, ...] | None = None,
) -> tuple[Array, Array]:
    """What the actuators deliver, u_f = alpha u + du (2.27), windows composed in order."""
    on = windows_on(faults, t) if on is None else on
    for f, on_f in zip(faults, on, strict=True):
        u1 = u1 + on_f * ((f.alpha_1 - 1.0) * u1 + f.du_1)
        u2 = u2 + on_f * ((f.alpha_2 - 1.0) * u2 + f.du_2)
    return u1, u2


KINDS = {
    "velocity deviation (2.7)": "Delta = (a + b sin(freq t + phase)) * v + c, keys v_* and w_*",
    "loss of effectiveness + bias (2.27)": "u_f = alpha u + du, keys alpha_1/2, du_1/2",
    "wheel velocity loss (4.1)": "omega_R = (1 - mu_R) omega_1, keys mu_R, mu_L",
}
