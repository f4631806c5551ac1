"""MIMO intelligent PID (3.10) of model-free control (Fliess & Join 2013, docs/equations.md §6).

Per channel of theta = (v, omega), on the ultra-local model (3.9) theta' = F + alpha u:

    u = alpha^-1 (theta_d' - F_hat + K_P e + K_I int e + K_D e'),   e = theta_d - theta,

with F_hat from the algebraic-window estimator of `observers/ultralocal.py` and alpha a design
leaf (defaults: the nominal DC-servo k1, k3; the law never reads the model, which is what
makes it model-free). Substituting the law into (3.9) gives, with E = int e,

    (1 + K_D) E'' + K_P E' + K_I E = F_hat - F,

so F_hat = F gives the second-order response of Theorem 3.1 and a bounded F_hat - F a bounded
error; K_P = 2 omega_c, K_I = omega_c^2 (omega_c = 10 rad/s), K_D = 0 place a double pole at
-omega_c (docs/equations.md §6). Discretisation: the integral by forward Euler and e' as the
backward difference (e_k - e_{k-1})/dt (zero at the first sample). e' depends on u itself through
(3.9), and the backward difference breaks that algebraic loop with a one-sample delay, which
adds a parasitic discrete mode z = -K_D: the loop is stable only for K_D < 1, hence the range
of the leaves (with K_D = 0, the default, there is no such mode). F_hat_k is the estimate of
the last window completed before t_k (one-sample causal delay, exact for a constant F). The
estimator is fed the input as applied: `ipid_step` takes the actuator saturation as an
argument, so a clipped command does not bias F_hat.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from jax import Array

from ..observers import ultralocal as _ul
from ..params import leaf, pytree_dataclass
from . import InnerLoop


@pytree_dataclass
class IPIDGains:
    """Ultra-local model, estimator window and iPID gains per channel; defaults of docs/equations.md
    §6."""

    alpha_v: float = leaf(
        0.289, "input gain alpha of the v channel of (3.9) (nominal k1)", gt=0, unit="m/s^2/V"
    )
    alpha_w: float = leaf(
        1.269, "input gain alpha of the omega channel of (3.9) (nominal k3)", gt=0, unit="rad/s^2/V"
    )
    window: float = leaf(0.02, "window T of the algebraic estimator of F", gt=0, unit="s")
    kp_v: float = leaf(20.0, "K_P of the v channel (2 omega_c)", ge=0, unit="1/s")
    ki_v: float = leaf(100.0, "K_I of the v channel (omega_c^2)", ge=0, unit="1/s^2")
    kd_v: float = leaf(0.0, "K_D of the v channel (< 1: see the module docstring)", ge=0, lt=1)
    kp_w: float = leaf(20.0, "K_P of the omega channel (2 omega_c)", ge=0, unit="1/s")
    ki_w: float = leaf(100.0, "K_I of the omega channel (omega_c^2)", ge=0, unit="1/s^2")
    kd_w: float = leaf(0.0, "K_D of the omega channel (< 1)", ge=0, lt=1)

    def estimator(self) -> _ul.UltraLocalParams:
        """The estimator's parameters: the same alpha as the law, the window T."""
        return _ul.UltraLocalParams(alpha_v=self.alpha_v, alpha_w=self.alpha_w, window=self.window)


class IPIDState(NamedTuple):
    """Error integrals, the previous errors (for e'), whether they exist, the estimator."""

    i_v: Array
    i_w: Array
    e_v: Array
    e_w: Array
    primed: Array
    est: _ul.AlgebraicState


def ipid_init(g: IPIDGains, v: Array, w: Array) -> IPIDState:
    zero = 0.0 * v
    return IPIDState(
        zero, zero, zero, zero, zero, _ul.init_algebraic(g.estimator(), _ul.ChannelMeas(v, w))
    )


def f_hat(s: IPIDState) -> tuple[Array, Array]:
    """The current estimate (F_v, F_omega) of the ultra-local model's F."""
    return s.est.F_v, s.est.F_w


def ipid_step(
    g: IPIDGains,
    s: IPIDState,
    ref: tuple[Array, Array, Array, Array],
    v: Array,
    w: Array,
    dt: float,
    saturate: Callable | None = None,
) -> tuple[IPIDState, tuple[Array, Array]]:
    """The law (3.10) at one sample; ref = (v_d, omega_d, v_d', omega_d').

    Returns the new state and the input (u1, u2) after `saturate` (identity when None),
    which is also what the estimator records as applied over the coming period.
    """
    v_d, w_d, dv_d, dw_d = ref
    e_v, e_w = v_d - v, w_d - w
    de_v, de_w = s.primed * (e_v - s.e_v) / dt, s.primed * (e_w - s.e_w) / dt
    F_v, F_w = f_hat(s)
    u1 = (dv_d - F_v + g.kp_v * e_v + g.ki_v * s.i_v + g.kd_v * de_v) / g.alpha_v
    u2 = (dw_d - F_w + g.kp_w * e_w + g.ki_w * s.i_w + g.kd_w * de_w) / g.alpha_w
    if saturate is not None:
        u1, u2 = saturate(u1, u2)
    est = _ul.step_algebraic(g.estimator(), s.est, _ul.ChannelMeas(v, w), (u1, u2), dt)
    new = IPIDState(s.i_v + e_v * dt, s.i_w + e_w * dt, e_v, e_w, 1.0 + 0.0 * s.primed, est)
    return new, (u1, u2)


def estimates(g: IPIDGains, model, s: IPIDState, u1: Array, u2: Array, v: Array, w: Array) -> dict:
    """`Fv`, `Fw`: the F_hat the law used (no truth); `Dv`, `Dw`: the lumped disturbance of
    (2.30) relative to the nominal k-model that F_hat implies, D_hat = F_hat + (alpha - k1) u
    - k2 v (k from the nominal model, only for reporting)."""
    F_v, F_w = f_hat(s)
    k1, k2, k3, k4 = model.coefficients()
    return {
        "Fv": F_v,
        "Fw": F_w,
        "Dv": F_v + (g.alpha_v - k1) * u1 - k2 * v,
        "Dw": F_w + (g.alpha_w - k3) * u2 - k4 * w,
    }


def _loop_init(g: IPIDGains, ctx) -> IPIDState:
    return ipid_init(g, ctx.meas.v, ctx.meas.w)


def _loop_step(g: IPIDGains, s: IPIDState, ctx, cmd, signals):
    """(3.10) on the measured velocities, saturated with the nominal model's limits."""
    meas = ctx.meas
    new, (u1, u2) = ipid_step(g, s, tuple(cmd), meas.v, meas.w, ctx.dt, ctx.model.saturate)
    return new, (u1, u2), estimates(g, ctx.model, s, u1, u2, meas.v, meas.w)


IPID = InnerLoop(_loop_init, _loop_step, rates=True, gains=IPIDGains)
"""The iPID (3.10) of model-free control as an inner loop, with its F_hat and D_hat."""
