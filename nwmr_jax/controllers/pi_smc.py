"""PI-surface sliding mode velocity controller with ESO compensation (3.48), (3.54)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from . import InnerLoop


@pytree_dataclass
class PISMCGains:
    """Gains of (3.54); defaults of docs/equations.md §8 for the DC-servo k's."""

    k_v: float = leaf(
        10.0, "integral weight k_v of the PI surface sigma_1 (3.48)", gt=0, unit="1/s"
    )
    k_w: float = leaf(10.0, "integral weight k_omega of sigma_2 (3.48)", gt=0, unit="1/s")
    k_sw1: float = leaf(3.0, "switching gain k_sw1 of u1 (3.54)", ge=0, unit="input units")
    k_sw2: float = leaf(0.5, "switching gain k_sw2 of u2 (3.54)", ge=0, unit="input units")
    phi: float = leaf(0.05, "boundary layer: tanh(sigma / phi) replaces sign(sigma)", gt=0)


class PISMCState(NamedTuple):
    """Integrals of the velocity tracking errors e_v = v_ref - v, e_omega = omega_ref - omega."""

    i_v: Array
    i_w: Array


def pi_smc_init(zero: Array) -> PISMCState:
    return PISMCState(zero, zero)


def pi_smc_step(
    g: PISMCGains,
    s: PISMCState,
    k: tuple[Array, Array, Array, Array],
    ref: tuple[Array, Array, Array, Array],
    v: Array,
    w: Array,
    d_hat: tuple[Array, Array],
    dt: float,
) -> tuple[PISMCState, tuple[Array, Array]]:
    """The law (3.54) with sigma of (3.48); ref = (v_ref, omega_ref, v_ref', omega_ref').

    u1 = (k_v e_v + v_ref' - k2 v - D_v_hat) / k1 + k_sw1 tanh(sigma_1 / phi), likewise u2,
    which gives sigma' = -(D - D_hat) - k1 k_sw tanh(sigma / phi) (docs/equations.md §8: e_v is the
    tracking error v_ref - v, not the ESO's error). Integral by forward Euler.
    """
    k1, k2, k3, k4 = k
    v_r, w_r, dv_r, dw_r = ref
    e_v, e_w = v_r - v, w_r - w
    sig_v, sig_w = e_v + g.k_v * s.i_v, e_w + g.k_w * s.i_w
    u1 = (g.k_v * e_v + dv_r - k2 * v - d_hat[0]) / k1 + g.k_sw1 * jnp.tanh(sig_v / g.phi)
    u2 = (g.k_w * e_w + dw_r - k4 * w - d_hat[1]) / k3 + g.k_sw2 * jnp.tanh(sig_w / g.phi)
    return PISMCState(s.i_v + e_v * dt, s.i_w + e_w * dt), (u1, u2)


def _loop_init(g: PISMCGains, ctx) -> PISMCState:
    return pi_smc_init(0.0 * ctx.meas.v)


def _loop_step(g: PISMCGains, s: PISMCState, ctx, cmd, signals):
    """(3.54) on the measured velocities with the disturbance estimate `Dv`, `Dw` of the
    signals (zero without one), then the nominal model's saturation."""
    k = ctx.model.coefficients()
    d_hat = (signals["Dv"], signals["Dw"]) if "Dv" in signals else (0.0, 0.0)
    meas = ctx.meas
    s, (u1, u2) = pi_smc_step(g, s, k, tuple(cmd), meas.v, meas.w, d_hat, ctx.dt)
    return s, ctx.model.saturate(u1, u2), {}


PI_SMC = InnerLoop(_loop_init, _loop_step, rates=True, gains=PISMCGains)
"""The PI-surface SMC (3.54) as an inner loop (section 3.3): D_hat from an observer's `Dv`,
`Dw` (the ESO (2.50) in `kanayama_smc_eso`), inputs saturated with the nominal limits."""
