"""Extended state observer with Han's fal (2.50)-(2.51), both velocity channels.

    v_hat'  = a_v + D_v_hat - rho1 fal(e_v),   D_v_hat' = -rho2 fal(e_v),   e_v = v_hat - v

and likewise for omega, where a_v = k1 u1 + k2 v is the nominal model's known part, computed
by the caller with the *applied* (saturated) input and the *measured* velocity (docs/equations.md
§4: then e_v' = e_D - rho1 fal(e_v), e_D' = -rho2 fal(e_v) - D', independent of k2). The summary's
gamma is Han's delta, and Han's correction -beta fal(z1 - y) fixes the sign e = v_hat - v.

    fal(e) = e / delta^(1 - alpha)        for |e| <= delta
             |e|^alpha sign(e)            otherwise                           (2.51)

Bandwidth parameterisation (docs/equations.md §4, Gao 2003): inside |e| < delta fal has slope
delta^(alpha - 1), so rho1 = 2 omega_o delta^(1 - alpha), rho2 = omega_o^2 delta^(1 - alpha)
put both poles of the linearised error at -omega_o. The leaves are omega_o per channel,
alpha and delta; rho1, rho2 follow (`rhos`).

Discretisation: forward Euler with the measurement and input held over the period;
omega_o dt = 0.1 at the defaults, well inside Euler's stability region for a double pole.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from . import Observer


@pytree_dataclass
class ESOParams:
    """fal-ESO gains in bandwidth form; defaults of docs/equations.md §4 (rho1 = 20, rho2 =
    1000)."""

    omega_v: float = leaf(100.0, "ESO bandwidth omega_o of the v channel", gt=0, unit="rad/s")
    omega_w: float = leaf(100.0, "ESO bandwidth omega_o of the omega channel", gt=0, unit="rad/s")
    alpha: float = leaf(0.5, "fal exponent alpha (2.51)", gt=0, le=1)
    delta: float = leaf(0.01, "fal linear-zone half-width delta (the summary's gamma)", gt=0)


class ESOState(NamedTuple):
    v_hat: Array
    w_hat: Array
    Dv_hat: Array
    Dw_hat: Array


class VelocityMeas(NamedTuple):
    """Measured drive velocities."""

    v: Array
    w: Array


def fal(e: Array, alpha: Array, delta: Array) -> Array:
    """Han's fal (2.51); the power branch is evaluated on |e| >= delta so gradients stay finite."""
    a = jnp.maximum(jnp.abs(e), delta)
    return jnp.where(jnp.abs(e) <= delta, e * delta ** (alpha - 1.0), jnp.sign(e) * a**alpha)


def rhos(params: ESOParams, omega_o: Array) -> tuple[Array, Array]:
    """(rho1, rho2) of one channel from its bandwidth."""
    s = params.delta ** (1.0 - params.alpha)
    return 2.0 * omega_o * s, omega_o**2 * s


def init(params: ESOParams, meas: VelocityMeas) -> ESOState:
    """Start at the measured velocities with zero disturbance estimates."""
    zero = 0.0 * meas.v
    return ESOState(meas.v + zero, meas.w + zero, zero, zero)


def estimate(params: ESOParams, state: ESOState) -> dict[str, Array]:
    return {"v": state.v_hat, "w": state.w_hat, "Dv": state.Dv_hat, "Dw": state.Dw_hat}


def step(
    params: ESOParams, state: ESOState, meas: VelocityMeas, u: tuple[Array, Array], dt: float
) -> ESOState:
    """One Euler step; u = (a_v, a_w), the nominal model's known accelerations."""
    a_v, a_w = u
    r1v, r2v = rhos(params, params.omega_v)
    r1w, r2w = rhos(params, params.omega_w)
    fv = fal(state.v_hat - meas.v, params.alpha, params.delta)
    fw = fal(state.w_hat - meas.w, params.alpha, params.delta)
    return ESOState(
        state.v_hat + dt * (a_v + state.Dv_hat - r1v * fv),
        state.w_hat + dt * (a_w + state.Dw_hat - r1w * fw),
        state.Dv_hat - dt * r2v * fv,
        state.Dw_hat - dt * r2w * fw,
    )


def _obs_init(params: ESOParams, ctx) -> ESOState:
    return init(params, VelocityMeas(ctx.meas.v, ctx.meas.w))


def _obs_estimate(params: ESOParams, state: ESOState, ctx) -> dict[str, Array]:
    return estimate(params, state)


def _obs_update(params: ESOParams, state: ESOState, ctx, cmd) -> ESOState:
    """The known part a = (k1 u1 + k2 v, k3 u2 + k4 omega) with the applied inputs
    (docs/equations.md §4)."""
    k, meas = ctx.model.coefficients(), ctx.meas
    a = (k[0] * cmd.u1 + k[1] * meas.v, k[2] * cmd.u2 + k[3] * meas.w)
    return step(params, state, VelocityMeas(meas.v, meas.w), a, ctx.dt)


ESO = Observer(_obs_init, _obs_estimate, _obs_update, ESOParams, ("v", "w", "Dv", "Dw"))
"""The fal-ESO (2.50) on the measured drive velocities and the applied inputs of the nominal
velocity model (2.30): estimates `v`, `w`, `Dv`, `Dw`."""
