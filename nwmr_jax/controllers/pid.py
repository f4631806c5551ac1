"""PI velocity loop: the baseline inner loop that turns velocity commands into motor inputs."""

from __future__ import annotations

from typing import NamedTuple

from jax import Array

from ..params import leaf, pytree_dataclass


@pytree_dataclass
class PIGains:
    """PI gains per channel.

    The defaults place both closed-loop poles of the DC-servo channel (notes 2b:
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
