"""Torque-level dynamics of a differential drive with centre-of-mass offset (docs/equations.md
§2(c)).

Fierro & Lewis (J. Robot. Syst. 14(3), 1997): generalized coordinates q = (x, y, theta) of
the wheel-axle centre P0, the centre of mass C a signed distance d ahead of P0 on the body
axis, no lateral slip at the axle (-x' sin(theta) + y' cos(theta) = 0). With q' = S(theta)
(v, omega), S = [[c, 0], [s, 0], [0, 1]] (the unicycle (2.3), as (3.15) needs), the
constrained Lagrangian reduces (S^T M S, S^T M S') to

    M_bar theta' + V_bar theta = B_bar tau,     theta = (v, omega), tau = (tau_R, tau_L),
    M_bar = diag(m, I + m d^2),  V_bar = [[0, -m d omega], [m d omega, 0]],
    B_bar = (1/r) [[1, 1], [h, -h]],

with I the yaw inertia about C. Written as (3.15), z2' = B tau + D:

    v'     = (tau_R + tau_L) / (m r)            + d omega^2               + D_v
    omega' = h (tau_R - tau_L) / ((I + m d^2) r) - m d v omega / (I + m d^2) + D_omega

B = M_bar^-1 B_bar is what the controllers and the HiGO know; the Coriolis terms, model error,
faults and external disturbances are the lumped D. The reduced dynamics of (v, omega) do not
depend on which body point the pose names; the pose here is P0, so the kinematics are (2.3)
and chapter 4's CoM output is (x + d cos(theta), y + d sin(theta)). d = 0 puts C on the axle
and gives the B of docs/equations.md §2(c), [[0.144, 0.144], [0.634, -0.634]].
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass


@pytree_dataclass
class TorqueDrive:
    """Differential drive with CoM offset d (Fierro & Lewis); the inputs are wheel torques.

    (u1, u2) = (tau_R, tau_L); the pose is the wheel-axle centre (module docstring)."""

    m: float = leaf(69.263, "robot mass", gt=0, unit="kg")
    I: float = leaf(4.729, "yaw inertia about the centre of mass", gt=0, unit="kg m^2")
    r: float = leaf(0.10, "wheel radius", gt=0, unit="m")
    h: float = leaf(0.30, "half the distance between the wheels", gt=0, unit="m")
    d: float = leaf(
        0.10,
        "centre of mass ahead of the wheel-axle centre (0: on the axle)",
        ge=-1,
        le=1,
        unit="m",
    )
    tau_max: float = leaf(
        40.0, "per-wheel torque limit |tau_R|, |tau_L| <= tau_max", gt=0, unit="N m"
    )

    def inertia(self) -> tuple[Array, Array]:
        """The diagonal of M_bar: (m, I + m d^2)."""
        return self.m, self.I + self.m * self.d**2

    def input_accel(self, tau_r: Array, tau_l: Array) -> tuple[Array, Array]:
        """B tau of (3.15): the accelerations the torques give, B = M_bar^-1 B_bar."""
        m, j = self.inertia()
        return (tau_r + tau_l) / (m * self.r), self.h * (tau_r - tau_l) / (j * self.r)

    def torques_for(self, a_v: Array, a_w: Array) -> tuple[Array, Array]:
        """B^-1 a: the torques (tau_R, tau_L) whose B tau is (a_v, a_w)."""
        m, j = self.inertia()
        s, dif = m * self.r * a_v, j * self.r * a_w / self.h  # tau_R + tau_L, tau_R - tau_L
        return 0.5 * (s + dif), 0.5 * (s - dif)

    def coriolis_accel(self, v: Array, w: Array) -> tuple[Array, Array]:
        """-M_bar^-1 V_bar theta: (d omega^2, -m d v omega / (I + m d^2))."""
        m, j = self.inertia()
        return self.d * w * w, -m * self.d * v * w / j

    def saturate(self, u1: Array, u2: Array) -> tuple[Array, Array]:
        """Clip each wheel torque to +-tau_max."""
        return (
            jnp.clip(u1, -self.tau_max, self.tau_max),
            jnp.clip(u2, -self.tau_max, self.tau_max),
        )

    def perturbed(self, unc) -> TorqueDrive:
        """The true plant: chapter 3.2's m = m + m_per_eta eta, I = I + I_per_eta eta (69.263
        + 7 eta, 4.729 + 0.5 eta at the defaults), and the relative errors mass_rel, inertia_rel."""
        return dataclasses.replace(
            self,
            m=self.m * (1.0 + unc.mass_rel) + unc.m_per_eta * unc.eta,
            I=self.I * (1.0 + unc.inertia_rel) + unc.I_per_eta * unc.eta,
        )


def torque_dynamics(
    model: TorqueDrive,
    v: Array,
    w: Array,
    tau_r: Array,
    tau_l: Array,
    d_v: Array,
    d_w: Array,
) -> tuple[Array, Array]:
    """(v', omega') of the reduced model for the true `model`, delivered torques and external
    disturbances (d_v, d_w) entering v', omega' directly."""
    b_v, b_w = model.input_accel(tau_r, tau_l)
    c_v, c_w = model.coriolis_accel(v, w)
    return b_v + c_v + d_v, b_w + c_w + d_w
