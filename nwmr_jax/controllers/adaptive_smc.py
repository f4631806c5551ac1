"""Sliding mode torque laws on (3.15): the adaptive SMC of DOA-SMC and the fixed-gain baseline.

Plant (3.15) in the velocities: z2' = B tau + D, z2 = (v, omega). With the velocity command
theta_c = (v_c, omega_c) of the kinematic law (3.25) and the sliding variable

    delta = z2_hat - theta_c                          (one per channel, (3.27))

the law (docs/equations.md §7, the stable replacement of (3.31)) is

    tau = B_hat^-1 (theta_c' - D_hat - lambda delta - lambda_hat tanh(delta / phi)),

so that with B_hat = B and exact z2_hat, delta' = (D - D_hat) - lambda delta -
lambda_hat tanh(delta / phi): with an exact D_hat, |delta| decays at least as
|delta(0)| e^{-lambda t}. theta_c' is the `jax.jvp` of (3.25) (the scheme computes it).

(3.31) as printed cannot be used: its adaptation is multiplicative (lambda_hat' proportional
to lambda_hat, so lambda_hat(0) = 0 stays 0 and any lambda_hat > 0 grows without bound) and
atan2(xi, delta) is asymmetric in delta (docs/equations.md §7). Replacement, after Huang, Kuo &
Chang (IEEE TSMC-B 2008) with leakage and projection against over-estimation (Plestan et al. 2010;
Roy et al. 2019), one switching gain per channel:

    lambda_hat' = gamma |delta| (1 + (2 / (pi e_lambda)) arctan(|delta| / xi)) [|delta| >= dz]
                  - sigma (lambda_hat - lambda_min),
    lambda_hat in [lambda_min, lambda_max] (projection after each Euler step).

Inside the dead zone |delta| < dz only the leakage acts, so lambda_hat returns to lambda_min
as lambda_min + (lambda_hat - lambda_min)(1 - sigma dt)^k once the sliding variable is small.
One gain per channel (the summary's lambda_sw / lambda_kw are one variable, docs/equations.md §7)
because the v and omega channels see disturbances of different size.

`fixed_smc` is the B-SMC baseline's law: the same structure without D_hat and with a fixed
switching gain per channel.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from . import InnerLoop


@pytree_dataclass
class AdaptiveSMCGains:
    """Adaptive SMC of docs/equations.md §7, with its defaults."""

    lam: float = leaf(5.0, "linear gain lambda of the sliding variable delta", ge=0, unit="1/s")
    gamma: float = leaf(5.0, "adaptation rate gamma_lambda of the switching gain", ge=0, unit="1/s")
    xi: float = leaf(0.05, "scale xi of the arctan boost of the adaptation", gt=0, unit="m/s")
    e_lam: float = leaf(1.0, "e_lambda: the arctan boost is at most 1/e_lambda", gt=0)
    sigma: float = leaf(0.1, "leakage sigma_lambda towards lambda_min", ge=0, unit="1/s")
    lam_min: float = leaf(0.1, "lower projection bound (and initial value) of lambda_hat", ge=0)
    lam_max: float = leaf(30.0, "upper projection bound of lambda_hat", gt=0)
    phi: float = leaf(0.05, "boundary layer: tanh(delta / phi) replaces sign(delta)", gt=0)
    dead_zone: float = leaf(
        0.005, "no adaptation while |delta| < dead_zone (leakage only)", ge=0, unit="m/s"
    )


@pytree_dataclass
class FixedSMCGains:
    """B-SMC: the SMC law with a fixed switching gain and no disturbance estimate."""

    lam: float = leaf(5.0, "linear gain lambda of the sliding variable delta", ge=0, unit="1/s")
    k_sw_v: float = leaf(5.0, "switching gain of the v channel", ge=0, unit="m/s^2")
    k_sw_w: float = leaf(5.0, "switching gain of the omega channel", ge=0, unit="rad/s^2")
    phi: float = leaf(0.05, "boundary layer: tanh(delta / phi) replaces sign(delta)", gt=0)


class AdaptiveSMCState(NamedTuple):
    """The adaptive switching gains lambda_hat of the two channels."""

    lam_v: Array
    lam_w: Array


def adaptive_smc_init(g: AdaptiveSMCGains, zero: Array) -> AdaptiveSMCState:
    """lambda_hat(0) = lambda_min."""
    return AdaptiveSMCState(g.lam_min + zero, g.lam_min + zero)


def smc_accel(
    lam: Array, k_sw: Array, phi: Array, dtheta_c: Array, d_hat: Array, delta: Array
) -> Array:
    """One channel's desired acceleration theta_c' - D_hat - lam delta - k_sw tanh(delta/phi)."""
    return dtheta_c - d_hat - lam * delta - k_sw * jnp.tanh(delta / phi)


def gain_rate(g: AdaptiveSMCGains, lam_hat: Array, delta: Array) -> Array:
    """lambda_hat' of one channel (the adaptive law above, before projection)."""
    a = jnp.abs(delta)
    grow = g.gamma * a * (1.0 + 2.0 / (jnp.pi * g.e_lam) * jnp.arctan(a / g.xi))
    return jnp.where(a >= g.dead_zone, grow, 0.0) - g.sigma * (lam_hat - g.lam_min)


def project(g: AdaptiveSMCGains, lam_hat: Array) -> Array:
    """Clip to [lambda_min, lambda_max] (lambda_max below lambda_min counts as lambda_min)."""
    return jnp.clip(lam_hat, g.lam_min, jnp.maximum(g.lam_min, g.lam_max))


def adaptive_smc_step(
    g: AdaptiveSMCGains,
    s: AdaptiveSMCState,
    model,
    dtheta_c: tuple[Array, Array],
    d_hat: tuple[Array, Array],
    delta: tuple[Array, Array],
    dt: float,
) -> tuple[AdaptiveSMCState, tuple[Array, Array]]:
    """The torques (tau_R, tau_L) from the current lambda_hat, and lambda_hat after one
    projected Euler step; `model` is the nominal model (its `torques_for` is B_hat^-1)."""
    a_v = smc_accel(g.lam, s.lam_v, g.phi, dtheta_c[0], d_hat[0], delta[0])
    a_w = smc_accel(g.lam, s.lam_w, g.phi, dtheta_c[1], d_hat[1], delta[1])
    new = AdaptiveSMCState(
        project(g, s.lam_v + dt * gain_rate(g, s.lam_v, delta[0])),
        project(g, s.lam_w + dt * gain_rate(g, s.lam_w, delta[1])),
    )
    return new, model.torques_for(a_v, a_w)


def fixed_smc(
    g: FixedSMCGains, model, dtheta_c: tuple[Array, Array], delta: tuple[Array, Array]
) -> tuple[Array, Array]:
    """B-SMC torques: B_hat^-1 (theta_c' - lam delta - k_sw tanh(delta / phi)), no D_hat."""
    a_v = smc_accel(g.lam, g.k_sw_v, g.phi, dtheta_c[0], 0.0, delta[0])
    a_w = smc_accel(g.lam, g.k_sw_w, g.phi, dtheta_c[1], 0.0, delta[1])
    return model.torques_for(a_v, a_w)


def _adaptive_init(g: AdaptiveSMCGains, ctx) -> AdaptiveSMCState:
    return adaptive_smc_init(g, 0.0 * ctx.meas.x)


def _adaptive_step(g: AdaptiveSMCGains, s: AdaptiveSMCState, ctx, cmd, signals):
    """delta = z2_hat - theta_c with the observer's `v`, `w` (the measured velocities without
    one), D_hat = its `Dv`, `Dw` (zero without one); torques saturated with the nominal limit."""
    meas, model = ctx.meas, ctx.model
    vel = (signals["v"], signals["w"]) if "v" in signals else (meas.v, meas.w)
    d_hat = (signals["Dv"], signals["Dw"]) if "Dv" in signals else (0.0, 0.0)
    delta = (vel[0] - cmd.v_c, vel[1] - cmd.w_c)
    s, tau = adaptive_smc_step(g, s, model, (cmd.dv_c, cmd.dw_c), d_hat, delta, ctx.dt)
    return s, model.saturate(*tau), {}


def _fixed_init(g: FixedSMCGains, ctx):
    return ()


def _fixed_step(g: FixedSMCGains, s, ctx, cmd, signals):
    """B-SMC on the measured velocities, torques saturated with the nominal limit."""
    meas, model = ctx.meas, ctx.model
    delta = (meas.v - cmd.v_c, meas.w - cmd.w_c)
    return s, model.saturate(*fixed_smc(g, model, (cmd.dv_c, cmd.dw_c), delta)), {}


ADAPTIVE_SMC = InnerLoop(_adaptive_init, _adaptive_step, rates=True, gains=AdaptiveSMCGains)
"""The adaptive SMC of DOA-SMC (3.2) as an inner loop on the torque plant."""
FIXED_SMC = InnerLoop(_fixed_init, _fixed_step, rates=True, gains=FixedSMCGains)
"""The B-SMC baseline's law as an inner loop on the torque plant."""
