"""Velocity-level dynamics (2.26)/(2.30) and the two parameter sets that give k1..k4.

    v'     = k1 u1 + k2 v     + D_v
    omega' = k3 u2 + k4 omega + D_omega

`DCServo` derives k1..k4 from physical parameters (implementation docs/equations.md §2(b)): tau_i =
(N k_a / R_a)(u_i - N k_b phi_i'), u1 = u_R + u_L, u2 = u_R - u_L [V], so mass and inertia
variations act physically. `Pioneer` is the identified Pioneer 3-DX velocity-input model of
Martins et al. (docs/equations.md §2(a)); its small theta3/theta5 cross terms are kept in the plant
(the nominal k-model folds them into D). The torque-level model of chapter 3.2 (`TorqueDrive`,
model kind "torque") lives in `torque.py`.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from .torque import TorqueDrive


@pytree_dataclass
class DCServo:
    """Differential drive with DC servo motors; the inputs are motor voltages."""

    m: float = leaf(69.263, "robot mass", gt=0, unit="kg")
    I: float = leaf(4.729, "yaw inertia about the wheel-axle centre", gt=0, unit="kg m^2")
    r: float = leaf(0.10, "wheel radius", gt=0, unit="m")
    h: float = leaf(0.30, "half the distance between the wheels", gt=0, unit="m")
    N: float = leaf(20.0, "gear ratio", gt=0)
    k_a: float = leaf(0.05, "motor torque constant", gt=0, unit="N m/A")
    k_b: float = leaf(0.05, "motor back-EMF constant", gt=0, unit="V s/rad")
    R_a: float = leaf(0.5, "armature resistance", gt=0, unit="ohm")
    u_max: float = leaf(24.0, "per-motor voltage limit |u_R|, |u_L| <= u_max", gt=0, unit="V")

    def coefficients(self) -> tuple[Array, Array, Array, Array]:
        """k1..k4 of (2.26) (docs/equations.md §2(b))."""
        g = self.N * self.k_a / self.R_a
        k1 = g / (self.r * self.m)
        k2 = -2.0 * g * self.N * self.k_b / (self.r**2 * self.m)
        k3 = self.h * g / (self.r * self.I)
        k4 = -2.0 * self.h**2 * g * self.N * self.k_b / (self.r**2 * self.I)
        return k1, k2, k3, k4

    def cross_terms(self, v: Array, w: Array) -> tuple[Array, Array]:
        """Terms of the true plant beyond the k-model: none for the DC-servo derivation."""
        return jnp.zeros_like(v), jnp.zeros_like(w)

    def saturate(self, u1: Array, u2: Array) -> tuple[Array, Array]:
        """Clip each motor's voltage u_R = (u1 + u2)/2, u_L = (u1 - u2)/2 to +-u_max."""
        u_r = jnp.clip(0.5 * (u1 + u2), -self.u_max, self.u_max)
        u_l = jnp.clip(0.5 * (u1 - u2), -self.u_max, self.u_max)
        return u_r + u_l, u_r - u_l

    def perturbed(self, unc) -> DCServo:
        """The true plant: m and I moved away from these nominal values by `unc`."""
        return dataclasses.replace(
            self,
            m=self.m * (1.0 + unc.mass_rel) + unc.m_per_eta * unc.eta,
            I=self.I * (1.0 + unc.inertia_rel) + unc.I_per_eta * unc.eta,
        )


@pytree_dataclass
class Pioneer:
    """Identified Pioneer 3-DX (with laser); the inputs are velocity references."""

    theta1: float = leaf(0.2604, "identified theta1 (mass-like)", gt=0, unit="s")
    theta2: float = leaf(0.2509, "identified theta2 (inertia-like)", gt=0, unit="s")
    theta3: float = leaf(-0.000499, "identified theta3 (omega^2 cross term)", unit="s m/rad^2")
    theta4: float = leaf(0.9965, "identified theta4 (linear damping)", gt=0)
    theta5: float = leaf(0.00263, "identified theta5 (v omega cross term)", unit="s/m")
    theta6: float = leaf(1.0768, "identified theta6 (angular damping)", gt=0)
    r: float = leaf(0.0975, "wheel radius (for wheel-level faults)", gt=0, unit="m")
    h: float = leaf(0.1655, "half the wheel track (for wheel-level faults)", gt=0, unit="m")
    u1_max: float = leaf(2.0, "limit of the linear-velocity reference |u1|", gt=0, unit="m/s")
    u2_max: float = leaf(2.5, "limit of the angular-velocity reference |u2|", gt=0, unit="rad/s")

    def coefficients(self) -> tuple[Array, Array, Array, Array]:
        """k1..k4 of (2.26): 1/theta1, -theta4/theta1, 1/theta2, -theta6/theta2 (docs/equations.md
        §2(a))."""
        return (
            1.0 / self.theta1,
            -self.theta4 / self.theta1,
            1.0 / self.theta2,
            -self.theta6 / self.theta2,
        )

    def cross_terms(self, v: Array, w: Array) -> tuple[Array, Array]:
        """(theta3/theta1) omega^2 and -(theta5/theta2) v omega, folded into D by (2.26)."""
        return self.theta3 / self.theta1 * w**2, -self.theta5 / self.theta2 * v * w

    def saturate(self, u1: Array, u2: Array) -> tuple[Array, Array]:
        """Clip each velocity reference to its limit."""
        return jnp.clip(u1, -self.u1_max, self.u1_max), jnp.clip(u2, -self.u2_max, self.u2_max)

    def perturbed(self, unc) -> Pioneer:
        """The true plant: theta1 and theta2 scaled by the relative mass / inertia errors."""
        return dataclasses.replace(
            self,
            theta1=self.theta1 * (1.0 + unc.mass_rel),
            theta2=self.theta2 * (1.0 + unc.inertia_rel),
        )


MODELS = {"dc_servo": DCServo, "pioneer": Pioneer, "torque": TorqueDrive}


def velocity_dynamics(
    model: DCServo | Pioneer, v: Array, w: Array, u1: Array, u2: Array, d_v: Array, d_w: Array
) -> tuple[Array, Array]:
    """Right-hand side of (2.30) for the true `model`, plus its cross terms."""
    k1, k2, k3, k4 = model.coefficients()
    c_v, c_w = model.cross_terms(v, w)
    return k1 * u1 + k2 * v + c_v + d_v, k3 * u2 + k4 * w + c_w + d_w
