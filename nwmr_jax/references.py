"""Reference trajectories in closed form: pose, v_d, omega_d and their time derivatives.

Each path gives x(t), y(t) and their first three derivatives in closed form; the unicycle
reference follows from them:

    v_d = |p'|,  theta_d = atan2(y', x'),  omega_d = (x' y'' - y' x'') / v_d^2,
    v_d' = (x' x'' + y' y'') / v_d,
    omega_d' = (x' y''' - y' x''') / v_d^2 - 2 (x' y'' - y' x'')(x' x'' + y' y'') / v_d^4.

Every path has v_d > 0 at all times for its allowed parameters.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from .params import leaf, pytree_dataclass


class Reference(NamedTuple):
    """The desired motion at one instant."""

    x: Array
    y: Array
    theta: Array
    v: Array
    w: Array
    dv: Array
    dw: Array
    dx: Array
    dy: Array
    ddx: Array
    ddy: Array


@pytree_dataclass
class Circle:
    """x = x0 + R sin(omega t), y = y0 - R cos(omega t): starts at (x0, y0 - R) heading +x."""

    radius: float = leaf(2.0, "circle radius R", gt=0, unit="m")
    omega: float = leaf(
        0.25, "angular rate along the circle (counter-clockwise)", gt=0, unit="rad/s"
    )
    x0: float = leaf(0.0, "centre x", unit="m")
    y0: float = leaf(2.0, "centre y", unit="m")

    def path(self, t):
        a, wt = self.radius, self.omega * t
        s, c, w = jnp.sin(wt), jnp.cos(wt), self.omega
        return (
            (self.x0 + a * s, a * w * c, -a * w**2 * s, -a * w**3 * c),
            (self.y0 - a * c, a * w * s, a * w**2 * c, -a * w**3 * s),
        )


@pytree_dataclass
class Figure8:
    """Lemniscate of Gerono: x = x0 + A sin(omega t), y = y0 + (A/2) sin(2 omega t)."""

    amplitude: float = leaf(2.0, "half-width A of the figure-eight", gt=0, unit="m")
    omega: float = leaf(
        0.25, "angular rate: one loop of the eight takes 2 pi / omega", gt=0, unit="rad/s"
    )
    x0: float = leaf(0.0, "centre x", unit="m")
    y0: float = leaf(0.0, "centre y", unit="m")

    def path(self, t):
        a, w = self.amplitude, self.omega
        s1, c1 = jnp.sin(w * t), jnp.cos(w * t)
        s2, c2 = jnp.sin(2 * w * t), jnp.cos(2 * w * t)
        return (
            (self.x0 + a * s1, a * w * c1, -a * w**2 * s1, -a * w**3 * c1),
            (self.y0 + 0.5 * a * s2, a * w * c2, -2 * a * w**2 * s2, -4 * a * w**3 * c2),
        )


@pytree_dataclass
class Line:
    """Straight line at constant speed from (x0, y0) along heading psi."""

    speed: float = leaf(0.5, "speed along the line", gt=0, unit="m/s")
    heading: float = leaf(0.0, "direction psi of the line", unit="rad")
    x0: float = leaf(0.0, "start x", unit="m")
    y0: float = leaf(0.0, "start y", unit="m")

    def path(self, t):
        vx, vy = self.speed * jnp.cos(self.heading), self.speed * jnp.sin(self.heading)
        z = jnp.zeros_like(t * vx)
        return (self.x0 + vx * t, vx + z, z, z), (self.y0 + vy * t, vy + z, z, z)


@pytree_dataclass
class Sine:
    """Sinusoidal path: x = x0 + speed t, y = y0 + A sin(omega t)."""

    speed: float = leaf(0.5, "forward speed along x", gt=0, unit="m/s")
    amplitude: float = leaf(1.0, "lateral amplitude A", ge=0, unit="m")
    omega: float = leaf(0.5, "angular frequency of the lateral motion", ge=0, unit="rad/s")
    x0: float = leaf(0.0, "start x", unit="m")
    y0: float = leaf(0.0, "centre line y", unit="m")

    def path(self, t):
        a, w = self.amplitude, self.omega
        s, c = jnp.sin(w * t), jnp.cos(w * t)
        z = jnp.zeros_like(t * self.speed)
        return (
            (self.x0 + self.speed * t, self.speed + z, z, z),
            (self.y0 + a * s, a * w * c, -a * w**2 * s, -a * w**3 * c),
        )


REFERENCES = {"circle": Circle, "figure8": Figure8, "line": Line, "sine": Sine}


def evaluate(ref: Circle | Figure8 | Line | Sine, t: Array) -> Reference:
    """The unicycle reference of `ref` at time t (formulas in the module docstring)."""
    (x, dx, ddx, dddx), (y, dy, ddy, dddy) = ref.path(t)
    v2 = dx**2 + dy**2
    v = jnp.sqrt(v2)
    cross = dx * ddy - dy * ddx
    dot = dx * ddx + dy * ddy
    w = cross / v2
    dv = dot / v
    dw = (dx * dddy - dy * dddx) / v2 - 2.0 * cross * dot / v2**2
    return Reference(x, y, jnp.arctan2(dy, dx), v, w, dv, dw, dx, dy, ddx, ddy)
