"""Estimator of F in the ultra-local model (3.9) of model-free control (Fliess & Join 2013).

Ultra-local model per channel: theta' = F + alpha u, here for theta = (v, omega) with
alpha = (alpha_v, alpha_w) the nominal input gains (docs/equations.md §6: alpha = diag(k1, k3)). Two
variants (docs/equations.md §6):

- Algebraic window. Continuous form F_hat = -(6/T^3) int_0^T [(T - 2s) y(s) + alpha s (T - s)
  u(s)] ds, exact for constant F and blind to constant offsets. Coded as its discrete
  counterpart on the n + 1 samples of a window (n = T/dt): F_hat = sum_k w_k y_k + sum_j c_j u_j
  with w_k = b (k - n/2), b = 12 / (dt n (n+1) (n+2)) (the unique linear weights with
  sum w_k = 0 and sum w_k k dt = 1) and c_j = -alpha dt b (n - j)(j + 1) / 2 (which cancels
  the input exactly for a zero-order-held u). It is therefore exact to rounding for constant F
  and held inputs, and tends to the continuous kernels as n grows.
  Resolution: the window is a *resetting* one (the estimate is refreshed every T and held in
  between), because a sliding window would need a ring buffer of n samples in the state,
  while the resetting one needs four scalars per channel.
- Simple difference: F_hat_k = LPF((y_k - y_{k-1}) / dt - alpha u_{k-1}), tau = 10 ms; using
  u_{k-1} avoids an algebraic loop. Exact discretisation of the LPF for a held input.

`step(params, state, meas, u, dt)`: meas = the samples (v, omega) at t_k, u = the input
(u1, u2) applied from t_k on.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from . import Observer


@pytree_dataclass
class UltraLocalParams:
    """Ultra-local model gains and estimator settings; defaults of docs/equations.md §6 (DC-servo
    k1, k3)."""

    alpha_v: float = leaf(0.289, "input gain alpha of the v channel (nominal k1)")
    alpha_w: float = leaf(1.269, "input gain alpha of the omega channel (nominal k3)")
    window: float = leaf(0.02, "algebraic estimator window T", gt=0, unit="s")
    tau: float = leaf(0.01, "LPF time constant of the simple-difference variant", gt=0, unit="s")


class ChannelMeas(NamedTuple):
    v: Array
    w: Array


class AlgebraicState(NamedTuple):
    """Sample index in the window, the two weighted sums per channel, the held estimates."""

    k: Array
    sy_v: Array
    sy_w: Array
    su_v: Array
    su_w: Array
    F_v: Array
    F_w: Array


class DifferenceState(NamedTuple):
    y_v: Array
    y_w: Array
    u_v: Array
    u_w: Array
    F_v: Array
    F_w: Array


def _n(params: UltraLocalParams, dt: float) -> Array:
    return jnp.maximum(jnp.round(params.window / dt), 1.0)


def init_algebraic(params: UltraLocalParams, meas: ChannelMeas) -> AlgebraicState:
    zero = 0.0 * meas.v
    return AlgebraicState(*(zero,) * 7)


def step_algebraic(
    params: UltraLocalParams,
    state: AlgebraicState,
    meas: ChannelMeas,
    u: tuple[Array, Array],
    dt: float,
) -> AlgebraicState:
    """Add sample k of the window; at k = n output F_hat and start the next window here."""
    n = _n(params, dt)
    b = 12.0 / (dt * n * (n + 1.0) * (n + 2.0))

    def w(k):
        return b * (k - 0.5 * n)

    def c(j, alpha):
        return -alpha * dt * b * (n - j) * (j + 1.0) / 2.0

    k = state.k
    last = k >= n
    sy_v = state.sy_v + w(k) * meas.v
    sy_w = state.sy_w + w(k) * meas.w
    F_v = jnp.where(last, sy_v + state.su_v, state.F_v)
    F_w = jnp.where(last, sy_w + state.su_w, state.F_w)
    # the last sample of a window is sample 0 of the next; u_k belongs to the next interval
    kk = jnp.where(last, 0.0, k)
    sy_v = jnp.where(last, w(0.0) * meas.v, sy_v)
    sy_w = jnp.where(last, w(0.0) * meas.w, sy_w)
    su_v = jnp.where(last, 0.0, state.su_v) + c(kk, params.alpha_v) * u[0]
    su_w = jnp.where(last, 0.0, state.su_w) + c(kk, params.alpha_w) * u[1]
    return AlgebraicState(kk + 1.0, sy_v, sy_w, su_v, su_w, F_v, F_w)


def init_difference(params: UltraLocalParams, meas: ChannelMeas) -> DifferenceState:
    """The first difference is taken at the second sample; the estimate starts at 0."""
    zero = 0.0 * meas.v
    return DifferenceState(meas.v + zero, meas.w + zero, zero, zero, zero, zero)


def step_difference(
    params: UltraLocalParams,
    state: DifferenceState,
    meas: ChannelMeas,
    u: tuple[Array, Array],
    dt: float,
) -> DifferenceState:
    """F_raw = (y_k - y_{k-1}) / dt - alpha u_{k-1}, then the LPF; remember y_k and u_k."""
    raw_v = (meas.v - state.y_v) / dt - params.alpha_v * state.u_v
    raw_w = (meas.w - state.y_w) / dt - params.alpha_w * state.u_w
    g = 1.0 - jnp.exp(-dt / params.tau)
    return DifferenceState(
        meas.v + 0.0 * state.y_v,
        meas.w + 0.0 * state.y_w,
        u[0] + 0.0 * state.u_v,
        u[1] + 0.0 * state.u_w,
        state.F_v + g * (raw_v - state.F_v),
        state.F_w + g * (raw_w - state.F_w),
    )


def estimate(params: UltraLocalParams, state: AlgebraicState | DifferenceState) -> dict:
    return {"Fv": state.F_v, "Fw": state.F_w}


def _channel_observer(init_fn, step_fn) -> Observer:
    """The `Observer` of an F estimator on the drive velocities and the applied inputs."""

    def channels(ctx) -> ChannelMeas:
        return ChannelMeas(ctx.meas.v, ctx.meas.w)

    return Observer(
        lambda p, ctx: init_fn(p, channels(ctx)),
        lambda p, s, ctx: estimate(p, s),
        lambda p, s, ctx, cmd: step_fn(p, s, channels(ctx), (cmd.u1, cmd.u2), ctx.dt),
        UltraLocalParams,
        ("Fv", "Fw"),
    )


ALGEBRAIC = _channel_observer(init_algebraic, step_algebraic)
"""The resetting algebraic-window estimator of F on the drive velocities and the applied
inputs: estimates `Fv`, `Fw`."""
DIFFERENCE = _channel_observer(init_difference, step_difference)
"""The filtered simple-difference estimator of F: estimates `Fv`, `Fw`."""
