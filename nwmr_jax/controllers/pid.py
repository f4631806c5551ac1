"""PI velocity loop: the baseline inner loop that turns velocity commands into motor inputs."""

from __future__ import annotations

from typing import NamedTuple

from jax import Array

from ..params import leaf, pytree_dataclass
from . import InnerLoop


@pytree_dataclass
class PIGains:
    """PI gains per channel.

    The defaults place both closed-loop poles of the DC-servo channel (docs/equations.md §2(b):
    v' = 0.289 u1 - 5.78 v) near -20 rad/s: kp = (40 - 5.78)/0.289, ki = 400/0.289, and
    likewise for omega with k3 = 1.269, k4 = -7.61.
    """

    kp_v: float = leaf(118.0, "proportional gain of the linear-velocity loop", ge=0, unit="V s/m")
    ki_v: float = leaf(1384.0, "integral gain of the linear-velocity loop", ge=0, unit="V/m")
    kp_w: float = leaf(25.5, "proportional gain of the angular-velocity loop", ge=0, unit="V s/rad")
    ki_w: float = leaf(315.0, "integral gain of the angular-velocity loop", ge=0, unit="V/rad")


class PIState(NamedTuple):
    """Integrals of the velocity errors."""

    i_v: Array
    i_w: Array


def pi_init(zero: Array) -> PIState:
    return PIState(zero, zero)


def pi_step(
    g: PIGains, s: PIState, v_c: Array, w_c: Array, v: Array, w: Array, dt: float
) -> tuple[PIState, tuple[Array, Array]]:
    """u = kp e + ki (integral of e), e = command - measured, integral by forward Euler."""
    e_v, e_w = v_c - v, w_c - w
    u1 = g.kp_v * e_v + g.ki_v * s.i_v
    u2 = g.kp_w * e_w + g.ki_w * s.i_w
    return PIState(s.i_v + e_v * dt, s.i_w + e_w * dt), (u1, u2)


@pytree_dataclass
class PIDGains:
    """Conventional PID gains per channel: the baseline of chapter 3.1's iPID.

    The defaults give the nominal DC-servo channel (docs/equations.md §2(b), v' = k1 u1 + k2 v) the
    iPID's closed-loop poles, a double pole at -omega_c = -10 rad/s, with a derivative term that
    adds 10 % to the channel's inertia: (1 + k1 kd) s^2 + (k1 kp - k2) s + k1 ki = 1.1 (s + 10)^2,
    so kd = 0.1/k1, kp = (22 + k2)/k1, ki = 110/k1 with k1 = 0.2888, k2 = -5.775 (and k3 =
    1.2688, k4 = -7.613 for omega). What separates it from the iPID is what it lacks: no F_hat,
    no alpha^-1 scaling, no theta_d' feedforward. As for the iPID, the backward-difference
    derivative adds a discrete mode z = -k1 kd (z = -k3 kd for omega): keep k1 kd < 1.
    """

    kp_v: float = leaf(56.2, "proportional gain of the linear-velocity loop", ge=0, unit="V s/m")
    ki_v: float = leaf(381.0, "integral gain of the linear-velocity loop", ge=0, unit="V/m")
    kd_v: float = leaf(0.346, "derivative gain of the linear-velocity loop", ge=0, unit="V s^2/m")
    kp_w: float = leaf(11.3, "proportional gain of the angular-velocity loop", ge=0, unit="V s/rad")
    ki_w: float = leaf(86.7, "integral gain of the angular-velocity loop", ge=0, unit="V/rad")
    kd_w: float = leaf(
        0.0788, "derivative gain of the angular-velocity loop", ge=0, unit="V s^2/rad"
    )


class PIDState(NamedTuple):
    """Integrals of the velocity errors, the previous errors, whether they exist."""

    i_v: Array
    i_w: Array
    e_v: Array
    e_w: Array
    primed: Array


def pid_init(zero: Array) -> PIDState:
    return PIDState(zero, zero, zero, zero, zero)


def pid_step(
    g: PIDGains, s: PIDState, v_c: Array, w_c: Array, v: Array, w: Array, dt: float
) -> tuple[PIDState, tuple[Array, Array]]:
    """u = kp e + ki (integral of e) + kd e', e = command - measured; the integral by forward
    Euler, e' by the backward difference (e_k - e_{k-1})/dt (zero at the first sample)."""
    e_v, e_w = v_c - v, w_c - w
    de_v, de_w = s.primed * (e_v - s.e_v) / dt, s.primed * (e_w - s.e_w) / dt
    u1 = g.kp_v * e_v + g.ki_v * s.i_v + g.kd_v * de_v
    u2 = g.kp_w * e_w + g.ki_w * s.i_w + g.kd_w * de_w
    new = PIDState(s.i_v + e_v * dt, s.i_w + e_w * dt, e_v, e_w, 1.0 + 0.0 * s.primed)
    return new, (u1, u2)


def _pi_loop_init(g: PIGains, ctx) -> PIState:
    return pi_init(0.0 * ctx.meas.v)


def _pi_loop_step(g: PIGains, s: PIState, ctx, cmd, signals):
    s, u = pi_step(g, s, cmd.v_c, cmd.w_c, ctx.meas.v, ctx.meas.w, ctx.dt)
    return s, u, {}


def _pid_loop_init(g: PIDGains, ctx) -> PIDState:
    return pid_init(0.0 * ctx.meas.v)


def _pid_loop_step(g: PIDGains, s: PIDState, ctx, cmd, signals):
    s, u = pid_step(g, s, cmd.v_c, cmd.w_c, ctx.meas.v, ctx.meas.w, ctx.dt)
    return s, u, {}


PI = InnerLoop(_pi_loop_init, _pi_loop_step, gains=PIGains)
"""PI on the measured drive velocities (no saturation: the plant's actuators clip)."""
PID = InnerLoop(_pid_loop_init, _pid_loop_step, gains=PIDGains)
"""Conventional PID on the measured drive velocities (chapter 3.1's baseline)."""
