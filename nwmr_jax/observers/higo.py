"""Extended high-gain observer (3.16) in Khalil's form, with the input term and D_hat.

Plant (3.15): z1 = (x, y, theta) measured, z2 = (v, omega), z1' = S(theta) z2,
z2' = B tau + D, S = [[cos, 0], [sin, 0], [0, 1]]. The summary's (3.16) leaves out B tau and
the extended state, so it gives no D_hat (docs/equations.md §5). Resolution, after Freidovich &
Khalil (IEEE TAC 2008) and Khalil & Praly (IJRNC 2014), with S^+ = S^T (orthonormal columns):

    z1_hat' = S(theta) z2_hat + (a1/eps) (z1 - z1_hat)
    z2_hat' = b + z3_hat + (a2/eps^2) S^T (z1 - z1_hat)
    z3_hat' = (a3/eps^3) S^T (z1 - z1_hat),     D_hat = z3_hat

where b = B_hat tau is the nominal model's input acceleration, computed by the caller. Along
the heading the error obeys s^3 + (a1/eps) s^2 + (a2/eps^2) s + a3/eps^3, a triple pole at
-1/eps for a = (3, 3, 1). The heading error is wrapped with atan2.

Peaking: the estimates handed out by `estimate` are saturated, |v_hat| <= v_max,
|omega_hat| <= w_max, |D_hat| <= d_max per channel (Khalil's remedy: saturate outside the
observer, the observer state itself stays free so its convergence is unchanged).

Discretisation: forward Euler with the measurement held over the period; the fastest pole
is 1/eps = 100 rad/s, so dt/eps = 0.1 at dt = 1 ms.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from ..robot import wrap_angle
from ..trig import cos_sin
from . import Observer


@pytree_dataclass
class HiGOParams:
    """Extended HGO gains and the saturation levels of its estimates; defaults of docs/equations.md
    §5."""

    a1: float = leaf(3.0, "HGO gain alpha1 (position error)", gt=0)
    a2: float = leaf(3.0, "HGO gain alpha2 (velocity channel)", gt=0)
    a3: float = leaf(1.0, "HGO gain alpha3 (extended disturbance state)", gt=0)
    eps: float = leaf(0.01, "high-gain parameter epsilon", gt=0, unit="s")
    v_max: float = leaf(2.5, "saturation of v_hat against peaking", gt=0, unit="m/s")
    w_max: float = leaf(3.0, "saturation of omega_hat against peaking", gt=0, unit="rad/s")
    d_max: float = leaf(20.0, "saturation of each D_hat channel", gt=0, unit="m/s^2")


class PoseMeas(NamedTuple):
    x: Array
    y: Array
    theta: Array


class HiGOState(NamedTuple):
    x_hat: Array
    y_hat: Array
    theta_hat: Array
    v_hat: Array
    w_hat: Array
    Dv_hat: Array
    Dw_hat: Array


def init(params: HiGOParams, meas: PoseMeas, v0: Array = 0.0, w0: Array = 0.0) -> HiGOState:
    """Start at the measured pose, the given velocity guess and zero disturbance."""
    zero = 0.0 * meas.x
    return HiGOState(meas.x, meas.y, meas.theta, v0 + zero, w0 + zero, zero, zero)


def estimate(params: HiGOParams, state: HiGOState) -> dict[str, Array]:
    """Saturated estimates v, omega, D_v, D_omega."""
    return {
        "v": jnp.clip(state.v_hat, -params.v_max, params.v_max),
        "w": jnp.clip(state.w_hat, -params.w_max, params.w_max),
        "Dv": jnp.clip(state.Dv_hat, -params.d_max, params.d_max),
        "Dw": jnp.clip(state.Dw_hat, -params.d_max, params.d_max),
    }


def step(
    params: HiGOParams, state: HiGOState, meas: PoseMeas, u: tuple[Array, Array], dt: float
) -> HiGOState:
    """One Euler step; u = (b_v, b_omega) = B_hat tau."""
    b_v, b_w = u
    c, s = cos_sin(meas.theta)
    ex, ey = meas.x - state.x_hat, meas.y - state.y_hat
    eth = wrap_angle(meas.theta - state.theta_hat)
    e_long, e_th = c * ex + s * ey, eth  # S^T (z1 - z1_hat)
    k1, k2, k3 = params.a1 / params.eps, params.a2 / params.eps**2, params.a3 / params.eps**3
    return HiGOState(
        state.x_hat + dt * (c * state.v_hat + k1 * ex),
        state.y_hat + dt * (s * state.v_hat + k1 * ey),
        state.theta_hat + dt * (state.w_hat + k1 * eth),
        state.v_hat + dt * (b_v + state.Dv_hat + k2 * e_long),
        state.w_hat + dt * (b_w + state.Dw_hat + k2 * e_th),
        state.Dv_hat + dt * k3 * e_long,
        state.Dw_hat + dt * k3 * e_th,
    )


def _pose(meas) -> PoseMeas:
    return PoseMeas(meas.x, meas.y, meas.theta)


def _obs_init(params: HiGOParams, ctx) -> HiGOState:
    return init(params, _pose(ctx.meas))


def _obs_estimate(params: HiGOParams, state: HiGOState, ctx) -> dict[str, Array]:
    return estimate(params, state)


def _obs_update(params: HiGOParams, state: HiGOState, ctx, cmd) -> HiGOState:
    """b = B_hat tau with the applied torques (u1, u2) = (tau_R, tau_L)."""
    return step(params, state, _pose(ctx.meas), ctx.model.input_accel(cmd.u1, cmd.u2), ctx.dt)


HIGO = Observer(_obs_init, _obs_estimate, _obs_update, HiGOParams, ("v", "w", "Dv", "Dw"))
"""The extended HiGO (3.16) on the measured pose and the applied torques of the nominal torque
model: saturated estimates `v`, `w`, `Dv`, `Dw` (of the realised motion, see ch3_2)."""
