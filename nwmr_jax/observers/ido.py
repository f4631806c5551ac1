"""Improved disturbance observer (4.14)-(4.22) for the torque-level model (4.10).

Model (4.10): z1' = z2, z2' = N tau + Q + z3, z3' = Delta_d, with z1 measured and z3 the
lumped fault / slip / disturbance / uncertainty. Written per output channel; two channels
(a, b), which for chapter 4 are the centre-of-mass coordinates (x_c, y_c) (docs/equations.md §12).

Resolutions (docs/equations.md §10):

- Sign: with e1 = z1_hat - z1 the summary's "+" gains are unstable (e1' = e2 + 4 xi e1). Used:
      z1_hat' = z2_hat - 4 xi e1
      z2_hat' = u + z3_hat - 4 xi^2 e1          u = N tau + Q, computed by the caller
      z3_hat' = -xi^3 e1 - beta_hat tanh(sigma_d)
  The linear error has s^3 + 4 xi s^2 + 4 xi^2 s + xi^3 = (s + xi)(s^2 + 3 xi s + xi^2):
  poles -xi, -0.382 xi, -2.618 xi, all real; for z3 = A sin(w t) the linear estimation error
  is A |G(jw)|, G(s) = s (s + 2 xi)^2 / (s^3 + 4 xi s^2 + 4 xi^2 s + xi^3).
- (4.19) needs the unmeasured e2, e3 (psi^T P_m B_m). Used: sigma_d = e1 / phi and
      beta_hat' = (alpha1 / xi) (sum_i sigma_d,i tanh(sigma_d,i) - k_l beta_hat),
  projected onto [0, beta_max] (leakage k_l keeps it bounded).
- Alarm (4.22): F_D = 1 while ||LPF(z3_hat)|| > threshold has held for `alarm_hold` seconds
  (a debounced (4.22), not latched: it falls back when the estimate does), and not before
  `alarm_after` seconds from the start (the start-up transient of a closed loop).

Discretisation: forward Euler, z_hat+ = z_hat + dt f(z_hat, z1_k, u_k), then the projection
of beta_hat. Not RK4 with the measurement held: the intra-step error z1_hat(t) - z1(t_k) then
grows linearly inside every step, and the xi^3 gain turns it into a bias of about
-xi^3 dt^2 z2 / 12 in z3_hat (measured: -0.084 z2 at xi = 100, dt = 1 ms, scaling with dt^2),
while Euler is a consistent discrete observer on the samples (bias O(dt) z3', no xi^3). The
fastest pole 2.618 xi dt = 0.26 is well inside Euler's stability region. The alarm LPF is
discretised exactly for a held input.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass
from ..trig import cos_sin
from . import Observer


@pytree_dataclass
class IDOParams:
    """IDO gains (docs/equations.md §10 defaults) and the fault alarm (4.22)."""

    xi: float = leaf(100.0, "observer gain xi_1 of (4.14)", gt=0, unit="rad/s")
    alpha1: float = leaf(50.0, "adaptation gain alpha_1 of beta_hat (4.19)", ge=0)
    phi: float = leaf(1.0e-3, "sigma_d = e1 / phi: boundary width of the robust term", gt=0)
    k_l: float = leaf(0.1, "leakage of the adaptive gain beta_hat", ge=0)
    beta_max: float = leaf(20.0, "upper bound of beta_hat (projection)", ge=0)
    alarm_threshold: float = leaf(
        10.0, "fault alarm (4.22): ||LPF(z3_hat)|| above this raises F_D", gt=0
    )
    alarm_tau: float = leaf(0.02, "time constant of the alarm's LPF of z3_hat", gt=0, unit="s")
    alarm_hold: float = leaf(0.1, "the excess must hold this long before F_D = 1", ge=0, unit="s")
    alarm_after: float = leaf(
        0.0, "F_D stays 0 this long after the start (the start-up transient)", ge=0, unit="s"
    )


class IDOState(NamedTuple):
    z1a: Array
    z1b: Array
    z2a: Array
    z2b: Array
    z3a: Array
    z3b: Array
    beta: Array
    fa: Array
    fb: Array
    t_over: Array
    alarm: Array
    age: Array  # time since init


class OutputMeas(NamedTuple):
    """Measured outputs z1 = (a, b)."""

    a: Array
    b: Array


def init(params: IDOParams, meas: OutputMeas, z2a: Array = 0.0, z2b: Array = 0.0) -> IDOState:
    zero = 0.0 * meas.a
    return IDOState(meas.a + zero, meas.b + zero, z2a + zero, z2b + zero, *(zero,) * 8)


def estimate(params: IDOParams, state: IDOState) -> dict[str, Array]:
    """z2_hat, the lumped disturbance z3_hat, beta_hat and the alarm F_D (0/1)."""
    return {
        "z2a": state.z2a,
        "z2b": state.z2b,
        "z3a": state.z3a,
        "z3b": state.z3b,
        "beta": state.beta,
        "alarm": state.alarm,
    }


def _rhs(params: IDOParams, x, meas: OutputMeas, u):
    z1a, z1b, z2a, z2b, z3a, z3b, beta = x
    xi = params.xi
    e1a, e1b = z1a - meas.a, z1b - meas.b
    sa, sb = e1a / params.phi, e1b / params.phi
    ta, tb = jnp.tanh(sa), jnp.tanh(sb)
    return (
        z2a - 4.0 * xi * e1a,
        z2b - 4.0 * xi * e1b,
        u[0] + z3a - 4.0 * xi**2 * e1a,
        u[1] + z3b - 4.0 * xi**2 * e1b,
        -(xi**3) * e1a - beta * ta,
        -(xi**3) * e1b - beta * tb,
        params.alpha1 / xi * (sa * ta + sb * tb - params.k_l * beta),
    )


def step(
    params: IDOParams, state: IDOState, meas: OutputMeas, u: tuple[Array, Array], dt: float
) -> IDOState:
    """One Euler step with z1 and u = N tau + Q at the sample; then projection and the alarm."""
    x = tuple(state[:7])
    x = tuple(xi + dt * fi for xi, fi in zip(x, _rhs(params, x, meas, u), strict=True))
    beta = jnp.clip(x[6], 0.0, params.beta_max)
    g = 1.0 - jnp.exp(-dt / params.alarm_tau)
    fa = state.fa + g * (x[4] - state.fa)
    fb = state.fb + g * (x[5] - state.fb)
    over = jnp.sqrt(fa**2 + fb**2) > params.alarm_threshold
    t_over = jnp.where(over, state.t_over + dt, 0.0)
    # half a step of slack: t_over is a sum of dt's, compared against the hold time
    armed = state.age >= params.alarm_after - 0.5 * dt
    alarm = jnp.where(armed & over & (t_over >= params.alarm_hold - 0.5 * dt), 1.0, 0.0)
    return IDOState(*x[:6], beta, fa, fb, t_over, alarm, state.age + dt)


# --- the closed loop's output map (chapter 4, docs/equations.md §12) and the Observer object
# -------------


class CoMOutput(NamedTuple):
    """The centre of mass z1 = (x + d cos theta, y + d sin theta), its measured velocity
    z1' = J theta_v, J = [[c, -d s], [s, d c]], and (c, s) = (cos theta, sin theta)."""

    z1: tuple
    dz1: tuple
    c: Any
    s: Any


def com_output(model, meas) -> CoMOutput:
    """z1, J theta_v of the measured pose and drive velocities, d from the nominal model."""
    c, s = cos_sin(meas.theta)
    d = model.d
    z1 = (meas.x + d * c, meas.y + d * s)
    dz1 = (c * meas.v - d * s * meas.w, s * meas.v + d * c * meas.w)
    return CoMOutput(z1, dz1, c, s)


def com_j(model, o: CoMOutput, a_v, a_w):
    """J (a_v, a_w)."""
    return o.c * a_v - model.d * o.s * a_w, o.s * a_v + model.d * o.c * a_w


def com_q(model, meas, o: CoMOutput):
    """Q = J' theta_v + J C_hat(theta_v) of the nominal model (4.10)."""
    v, w, d = meas.v, meas.w, model.d
    cv, cw = model.coriolis_accel(v, w)
    jc = com_j(model, o, cv, cw)
    return (w * (-o.s * v - d * o.c * w) + jc[0], w * (o.c * v - d * o.s * w) + jc[1])


def com_input(model, meas, o: CoMOutput, tau_r, tau_l):
    """u = N tau + Q, N = J B_hat: what the IDO's z2_hat' is driven by, for applied torques."""
    q = com_q(model, meas, o)
    b_v, b_w = model.input_accel(tau_r, tau_l)
    n_tau = com_j(model, o, b_v, b_w)
    return n_tau[0] + q[0], n_tau[1] + q[1]


def _obs_init(params: IDOParams, ctx) -> IDOState:
    o = com_output(ctx.model, ctx.meas)
    return init(params, OutputMeas(*o.z1), *o.dz1)


def _obs_estimate(params: IDOParams, state: IDOState, ctx) -> dict[str, Array]:
    return estimate(params, state)


def _obs_update(params: IDOParams, state: IDOState, ctx, cmd) -> IDOState:
    """With z1 the centre of mass and u = N tau + Q of the applied torques (u1, u2)."""
    o = com_output(ctx.model, ctx.meas)
    u = com_input(ctx.model, ctx.meas, o, cmd.u1, cmd.u2)
    return step(params, state, OutputMeas(*o.z1), u, ctx.dt)


IDO = Observer(
    _obs_init,
    _obs_estimate,
    _obs_update,
    IDOParams,
    ("z2a", "z2b", "z3a", "z3b", "beta", "alarm"),
)
"""The IDO (4.14) on the centre of mass of the torque plant (4.10) (chapter 4,
docs/equations.md §12), started at z2_hat = J theta_v: estimates `z2a`, `z2b`, `z3a`, `z3b`,
`beta`, `alarm`."""
