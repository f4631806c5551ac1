"""External disturbances and parameter uncertainty of the plant.

Additive disturbances D_v, D_omega of (2.30) are sums of windowed sinusoids with a bias,
which covers (3.78), D = [6 sin(5t + pi/2), 5 cos(4t + pi)], and chapter 3.2's
[3 sin t, 2 cos t] on [10, 35) s (cos x = sin(x + pi/2)). A window can also carry chapter 4's
wheel slip (`slip_velocity`), which takes velocity from the pose instead of acceleration from
the drive; its longitudinal force delta_sl (docs/equations.md §13: a force and 0.2 delta_sl of yaw
moment) is the window's v_/w_ terms divided by the mass and the inertia.

`Uncertainty` moves the true plant away from the controllers' nominal model: chapter 3.2's
m = 69.263 + 7 eta, I = 4.729 + 0.5 eta, and relative errors such as chapter 4's 10 %.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .params import leaf, pytree_dataclass

INF = float("inf")


@pytree_dataclass
class DisturbanceWindow:
    """D = amp sin(freq t + phase) + bias on each channel, for t_on <= t < t_off."""

    t_on: float = leaf(0.0, "time the disturbance starts", ge=0, unit="s")
    t_off: float = leaf(INF, "time the disturbance ends (inf: never)", gt=0, unit="s", inf=True)
    v_amp: float = leaf(0.0, "D_v amplitude", unit="m/s^2")
    v_freq: float = leaf(0.0, "D_v angular frequency", ge=0, unit="rad/s")
    v_phase: float = leaf(0.0, "D_v phase", unit="rad")
    v_bias: float = leaf(0.0, "D_v constant part", unit="m/s^2")
    w_amp: float = leaf(0.0, "D_omega amplitude", unit="rad/s^2")
    w_freq: float = leaf(0.0, "D_omega angular frequency", ge=0, unit="rad/s")
    w_phase: float = leaf(0.0, "D_omega phase", unit="rad")
    w_bias: float = leaf(0.0, "D_omega constant part", unit="rad/s^2")
    slip_beta: float = leaf(
        0.0,
        "wheel slip amplitude beta: varpi_R = beta sin(f t), varpi_L = beta cos(f t)",
        ge=0,
        unit="rad/s",
    )
    slip_freq: float = leaf(1.0, "wheel slip angular frequency f", ge=0, unit="rad/s")


def lumped(
    dists: tuple[DisturbanceWindow, ...], t: Array, on: tuple[Array, ...] | None = None
) -> tuple[Array, Array]:
    """External (D_v, D_omega) at time t; `on` gives each window's switch state (default:
    sampled at t; the closed loop samples it at the control instant, as for faults)."""
    if on is None:
        on = tuple(jnp.where((t >= d.t_on) & (t < d.t_off), 1.0, 0.0) for d in dists)
    d_v = jnp.zeros_like(t)
    d_w = jnp.zeros_like(t)
    for d, on_d in zip(dists, on, strict=True):
        d_v = d_v + on_d * (d.v_amp * jnp.sin(d.v_freq * t + d.v_phase) + d.v_bias)
        d_w = d_w + on_d * (d.w_amp * jnp.sin(d.w_freq * t + d.w_phase) + d.w_bias)
    return d_v, d_w


def slip_velocity(
    dists: tuple[DisturbanceWindow, ...],
    t: Array,
    r: Array,
    h: Array,
    on: tuple[Array, ...] | None = None,
) -> tuple[Array, Array]:
    """Body velocities lost to wheel slip, chapter 4's Stage II (docs/equations.md §13, Wang & Low
    2008).

    The slip constraints A(q) q' = Delta_S give v = (r/2)(phi_R' + phi_L' - varpi_R -
    varpi_L) and omega = (r/2h)(phi_R' - phi_L' - varpi_R + varpi_L): the pose moves with the
    drive velocities less (r/2)(varpi_R + varpi_L) and (r/2h)(varpi_R - varpi_L), with
    varpi_R = beta sin(f t), varpi_L = beta cos(f t) [rad/s] while the window is on.
    """
    if on is None:
        on = tuple(jnp.where((t >= d.t_on) & (t < d.t_off), 1.0, 0.0) for d in dists)
    s_v = jnp.zeros_like(t)
    s_w = jnp.zeros_like(t)
    for d, on_d in zip(dists, on, strict=True):
        wr = d.slip_beta * jnp.sin(d.slip_freq * t)
        wl = d.slip_beta * jnp.cos(d.slip_freq * t)
        s_v = s_v + on_d * (0.5 * r * (wr + wl))
        s_w = s_w + on_d * (0.5 * r / h * (wr - wl))
    return s_v, s_w


@pytree_dataclass
class Uncertainty:
    """How the true plant differs from the nominal model the controllers use."""

    eta: float = leaf(0.0, "chapter 3.2's eta: m += m_per_eta*eta, I += I_per_eta*eta", ge=0, le=1)
    m_per_eta: float = leaf(7.0, "mass added per unit eta (dc_servo and torque models)", unit="kg")
    I_per_eta: float = leaf(
        0.5, "inertia added per unit eta (dc_servo and torque models)", unit="kg m^2"
    )
    mass_rel: float = leaf(0.0, "relative mass error (theta1 for pioneer)", gt=-1, lt=10)
    inertia_rel: float = leaf(0.0, "relative inertia error (theta2 for pioneer)", gt=-1, lt=10)
