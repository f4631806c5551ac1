"""Improved actuator fault observer (2.37)-(2.39), in the corrected form of docs/equations.md §3.

The summary's (2.37) cannot be used as written: with a time-varying gain L(t) the observer
function must be p = L(t) z, and the term dp/dt = L'(t) z it produces is left uncompensated;
K(t) also scales only part of the model term, so the cancellation that makes F_hat unbiased
fails while K < 1 (the literal version gave spurious first-second peaks of (0.63, 1.9)).
Resolution (docs/equations.md §3):

    zeta' = -L(t) [f(z) + g(z) (u + F_hat)] - L'(t) z,   F_hat = zeta + L(t) z,
    L(t) = (1 - exp(-t/tau_L)) L0                    soft start (2.38)
    K(t) = 1 - exp(-(t/T_init)^2)                     warm-up (2.38), an *output* gate
    F_hat_c = K(t) LPF(F_hat),  LPF: tau_f f' = F_hat - f       smoothing (2.39)

so that F_hat' = L(t) g (F - F_hat) exactly, with L0 = diag-form (l1, l2) as in the FO.
F_hat_c is what the outer loop compensates with (3.71) and what `estimate` returns.
Since L(0) = 0, F_hat(0) = zeta(0) = 0 without any special initialisation. As for the FO
(`fo.py`), u is the commanded velocities, so F is the command minus the realised velocity:
the fault plus the inner loop's error (recorded as `dv_lumped_true`, `dw_lumped_true`).

Discretisation: forward Euler on zeta with z and u held over the period, but with the exact
increment L(t_k+1) - L(t_k) in place of dt L'(t_k), so that the discrete F_hat is exactly
consistent with the discrete p = L z; the LPF is discretised exactly for a held input
(f += (1 - exp(-dt/tau_f)) (F_hat - f)), updated with the current sample so that the output
at t_k uses F_hat(t_k).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from ..robot import error_dynamics
from .fo import ErrorMeas, fault_observer

__all__ = [
    "IFO",
    "ErrorMeas",
    "IFOParams",
    "IFOState",
    "estimate",
    "init",
    "raw_estimate",
    "step",
]


@pytree_dataclass
class IFOParams:
    """Gains and schedules of the improved fault observer.

    tau_L, T_init, tau_f are the defaults of docs/equations.md §3; L0 = 40 s^-1 (§3 gives 20)
    because the LPF adds its own lag: a fault ramp F' leaves an error of about F' (1/l + tau_f),
    which is 0.045 F' at l = 40, below the plain FO's F'/20 = 0.05 F', so the smoothed estimate is
    no slower than the FO (at l = 20 it missed the 5 % band on chapter 3.1's fault, 5.8 %).
    """

    l1: float = leaf(40.0, "final gain l1 of L0 (Delta_v channel)", gt=0, unit="1/s")
    l2: float = leaf(40.0, "final gain l2 of L0 (Delta_omega channel)", gt=0, unit="1/s")
    tau_L: float = leaf(0.3, "soft-start time constant of L(t) (2.38)", gt=0, unit="s")
    T_init: float = leaf(0.5, "warm-up time of the output gate K(t) (2.38)", gt=0, unit="s")
    tau_f: float = leaf(0.02, "time constant of the smoothing LPF (2.39)", gt=0, unit="s")


class IFOState(NamedTuple):
    """Observer clock, zeta, and the smoothed estimate (the LPF state)."""

    t: Array
    zeta_v: Array
    zeta_w: Array
    f_v: Array
    f_w: Array


def _gains(params: IFOParams, t: Array) -> tuple[Array, Array]:
    s = 1.0 - jnp.exp(-t / params.tau_L)
    return s * params.l1, s * params.l2


def init(params: IFOParams, meas: ErrorMeas) -> IFOState:
    zero = 0.0 * meas.x_e
    return IFOState(zero, zero, zero, zero, zero)


def raw_estimate(params: IFOParams, state: IFOState, meas: ErrorMeas) -> tuple[Array, Array]:
    """F_hat = zeta + L(t) z, before smoothing and gating."""
    g1, g2 = _gains(params, state.t)
    return state.zeta_v + g1 * meas.x_e, state.zeta_w + g2 * meas.theta_e


def _smoothed(params, state, meas, dt):
    f_v, f_w = raw_estimate(params, state, meas)
    a = 1.0 - jnp.exp(-dt / params.tau_f)
    return state.f_v + a * (f_v - state.f_v), state.f_w + a * (f_w - state.f_w)


def estimate(params: IFOParams, state: IFOState, meas: ErrorMeas, dt: float) -> tuple[Array, Array]:
    """F_hat_c = K(t) LPF(F_hat): the gated, smoothed fault estimate used for compensation."""
    k = 1.0 - jnp.exp(-((state.t / params.T_init) ** 2))
    s_v, s_w = _smoothed(params, state, meas, dt)
    return k * s_v, k * s_w


def step(
    params: IFOParams, state: IFOState, meas: ErrorMeas, u: tuple[Array, Array], dt: float
) -> IFOState:
    """Advance zeta, the LPF and the clock by dt; u = commanded (v, omega)."""
    v, w = u
    f_v, f_w = raw_estimate(params, state, meas)
    dx_e, _, dth_e = error_dynamics(
        meas.x_e, meas.y_e, meas.theta_e, v, w, meas.v_d, meas.w_d, f_v, f_w
    )
    g1, g2 = _gains(params, state.t)
    n1, n2 = _gains(params, state.t + dt)
    s_v, s_w = _smoothed(params, state, meas, dt)
    return IFOState(
        state.t + dt,
        state.zeta_v - dt * g1 * dx_e - (n1 - g1) * meas.x_e,
        state.zeta_w - dt * g2 * dth_e - (n2 - g2) * meas.theta_e,
        s_v,
        s_w,
    )


IFO = fault_observer(init, estimate, step, IFOParams)
"""The IFO (2.37)-(2.39) on the tracking error and the commanded velocities: estimates `dv`,
`dw` (the gated, smoothed F_hat_c the outer loop compensates with)."""
