"""Unicycle kinematics (2.3), body-frame tracking error (2.4) and its dynamics (2.8)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ..trig import cos_sin


def wrap_angle(a: Array) -> Array:
    """Wrap an angle to (-pi, pi]; smooth (derivative 1) away from the cut.

    a - 2 pi ceil((a - pi) / 2 pi) instead of atan2(sin a, cos a): the same value (to
    rounding) at a fraction of the cost in the closed loop's hot path.
    """
    two_pi = 2.0 * jnp.pi
    w = a - two_pi * jnp.ceil((a - jnp.pi) / two_pi)
    return jnp.where(w <= -jnp.pi, w + two_pi, jnp.where(w > jnp.pi, w - two_pi, w))


def unicycle(theta: Array, v: Array, w: Array) -> tuple[Array, Array, Array]:
    """Kinematic model (2.3): (x', y', theta') of a differential-drive robot."""
    c, s = cos_sin(theta)
    return v * c, v * s, w


def tracking_error(
    x: Array, y: Array, theta: Array, x_d: Array, y_d: Array, theta_d: Array
) -> tuple[Array, Array, Array]:
    """Body-frame tracking error (2.4), heading error wrapped to (-pi, pi].

    >>> from nwmr_jax import tracking_error
    >>> [round(float(e), 6) for e in tracking_error(0.0, 0.0, 1.5707963, 0.0, 1.0, 1.5707963)]
    [1.0, 0.0, 0.0]
    """
    dx, dy = x_d - x, y_d - y
    c, s = cos_sin(theta)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(theta_d - theta)


def error_dynamics(
    x_e: Array,
    y_e: Array,
    theta_e: Array,
    v: Array,
    w: Array,
    v_d: Array,
    w_d: Array,
    dv: Array = 0.0,
    dw: Array = 0.0,
) -> tuple[Array, Array, Array]:
    """Tracking-error dynamics (2.8) with velocity faults (dv, dw) of (2.7).

    `v`, `w` are the fault-free velocities; the robot realises v - dv, w - dw. Written as
    (2.34): z' = f(z) + g(z) u + g(z) F with F = (dv, dw), which the fault observers reuse.
    """
    wr, vr = w - dw, v - dv
    c, s = cos_sin(theta_e)
    return (
        wr * y_e - vr + v_d * c,
        -wr * x_e + v_d * s,
        w_d - wr,
    )
