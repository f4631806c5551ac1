"""Kinematic tracking laws: the outer loop that turns tracking errors into velocity commands."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from ..trig import cos_sin


@pytree_dataclass
class KanayamaGains:
    """Gains of the Kanayama law (2.6); defaults of implementation docs/equations.md §1."""

    k_x: float = leaf(2.0, "longitudinal gain k_x", gt=0, unit="1/s")
    k_y: float = leaf(10.0, "lateral gain k_y", gt=0, unit="1/m^2")
    k_theta: float = leaf(4.0, "heading gain k_theta", gt=0, unit="1/s")


def kanayama(
    g: KanayamaGains, x_e: Array, y_e: Array, theta_e: Array, v_d: Array, w_d: Array
) -> tuple[Array, Array]:
    """Kinematic tracking law (2.6).

    v_c = v_d cos(theta_e) + k_x x_e,  omega_c = omega_d + k_y v_d y_e + k_theta sin(theta_e).
    As in the summary, k_theta is not multiplied by v_d (Kanayama's original has v_r k_theta);
    V = (x_e^2 + y_e^2)/2 + (1 - cos theta_e)/k_y still gives
    V' = -k_x x_e^2 - (k_theta/k_y) sin^2(theta_e) on the kinematic plant (docs/equations.md §1).
    """
    c, s = cos_sin(theta_e)
    return (
        v_d * c + g.k_x * x_e,
        w_d + g.k_y * v_d * y_e + g.k_theta * s,
    )


@pytree_dataclass
class VelocityLimits:
    """Limits on the commanded velocities, known to the controller (chapter 4: 2 m/s, 2.5 rad/s)."""

    v_max: float = leaf(2.0, "limit of the commanded linear velocity |v_c|", gt=0, unit="m/s")
    w_max: float = leaf(
        2.5, "limit of the commanded angular velocity |omega_c|", gt=0, unit="rad/s"
    )

    def clip(self, v: Array, w: Array) -> tuple[Array, Array]:
        return jnp.clip(v, -self.v_max, self.v_max), jnp.clip(w, -self.w_max, self.w_max)
