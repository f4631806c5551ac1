"""Kinematic law of chapter 3.1: the virtual control point (3.1) and its tracking law (3.5).

The point P1 sits at a distance Delta_l ahead of the wheel-axle centre (3.1):

    p1 = (x + Delta_l cos theta, y + Delta_l sin theta),
    p1' = [[cos theta, -Delta_l sin theta], [sin theta, Delta_l cos theta]] (v, omega),

and the matrix has determinant Delta_l != 0, so (3.5) inverts it (docs/equations.md §1):

    (v, omega) = J(theta)^-1 (p1d' + K e1),   e1 = p1d - p1,   K = diag(k31, k32),

which on the kinematic model (2.3) gives e1' = -K e1 exactly (continuous time). Resolution of
the summary's notation: p1d is the *offset point of the reference*, p1d = (x_d + Delta_l cos
theta_d, y_d + Delta_l sin theta_d) (docs/equations.md §1), so e1 = 0 means the robot's pose
coincides with the reference pose; its derivatives come from the reference's closed-form path
derivatives, with cos theta_d = x_d'/v_d and sin theta_d = y_d'/v_d (no trigonometry):

    p1d'  = (x_d' - Delta_l sin theta_d omega_d,  y_d' + Delta_l cos theta_d omega_d),
    p1d'' = (x_d'' - Delta_l (cos theta_d omega_d^2 + sin theta_d omega_d'),
             y_d'' + Delta_l (cos theta_d omega_d' - sin theta_d omega_d^2)).

The heading is internal dynamics: only the point is steered.
"""

from __future__ import annotations

from typing import NamedTuple

from jax import Array

from ..params import leaf, pytree_dataclass
from ..references import Reference
from ..trig import cos_sin


@pytree_dataclass
class OffsetPointGains:
    """Offset distance and gains of (3.1), (3.5); defaults of docs/equations.md §1 (AuRoRA Pioneer a
    = 0.15)."""

    dl: float = leaf(
        0.15, "offset Delta_l of the control point P1 ahead of the axle", gt=0, unit="m"
    )
    k31: float = leaf(1.5, "gain k31 of the x error of P1 (3.5)", gt=0, unit="1/s")
    k32: float = leaf(1.5, "gain k32 of the y error of P1 (3.5)", gt=0, unit="1/s")


class OffsetReference(NamedTuple):
    """The reference's offset point p1d and its first two time derivatives."""

    x: Array
    y: Array
    dx: Array
    dy: Array
    ddx: Array
    ddy: Array


def control_point(dl: Array, x: Array, y: Array, theta: Array) -> tuple[Array, Array]:
    """The virtual control point P1 (3.1)."""
    c, s = cos_sin(theta)
    return x + dl * c, y + dl * s


def offset_reference(dl: Array, ref: Reference) -> OffsetReference:
    """p1d, p1d', p1d'' of the reference pose (module docstring), in closed form."""
    c, s = ref.dx / ref.v, ref.dy / ref.v
    w, dw = ref.w, ref.dw
    return OffsetReference(
        ref.x + dl * c,
        ref.y + dl * s,
        ref.dx - dl * s * w,
        ref.dy + dl * c * w,
        ref.ddx - dl * (c * w * w + s * dw),
        ref.ddy + dl * (c * dw - s * w * w),
    )


def offset_point_law(
    g: OffsetPointGains, x: Array, y: Array, theta: Array, x1d: Array, y1d: Array, dx1d, dy1d
) -> tuple[Array, Array]:
    """Velocity commands (3.5) that drive P1 to p1d: e1' = -diag(k31, k32) e1 on (2.3)."""
    c, s = cos_sin(theta)
    x1, y1 = x + g.dl * c, y + g.dl * s
    a = dx1d + g.k31 * (x1d - x1)
    b = dy1d + g.k32 * (y1d - y1)
    return c * a + s * b, (c * b - s * a) / g.dl
