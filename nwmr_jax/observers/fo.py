"""Actuator fault observer (2.35), Chen's nonlinear disturbance observer on the error model.

The tracking-error model (2.34) is z' = f(z) + g(z) u + g(z) F with z = (x_e, y_e, theta_e),
F = (Delta_v, Delta_omega) and u built from the *commanded* velocities (v_c, omega_c) the
drive is asked to deliver. Why the commands (docs/equations.md §3, restated): z moves with the
velocities the pose really moves with (`robot.realised_velocity`, recorded as `v_real`,
`omega_real`); fed those, F_hat would be identically zero, but no sensor here gives them: a
drive-side measurement is the velocity *before* the fault, which would hide the fault just as well.
Fed the commands, F_hat estimates F = (v_c - v_real, omega_c - omega_real): the fault
Delta plus the inner loop's tracking error v_c - v (and any wheel slip). Only on the
kinematic plant is that the fault alone; the recording holds it as `dv_lumped_true`,
`dw_lumped_true` beside the fault alone `dv_true`, `dw_true`, and the metrics
`dv_est_*` compare with the fault alone (so `dv_est_peak` there is mostly the inner loop's
start-up). In Chen's form (Li et al. 2014, eq. 7.15), with the observer state called zeta
(the summary reuses "z" for it):

    zeta' = -L(z) [f(z) + g(z) (u + F_hat)],   F_hat = zeta + p(z),

    p(z) = (l1 x_e, l2 theta_e),   L = dp/dz = [[l1, 0, 0], [0, 0, l2]].

Then e_f = F - F_hat obeys e_f' = -L g e_f + F' with L g = [[l1, -l1 y_e], [0, l2]]:
triangular, eigenvalues l1 and l2 for every z (docs/equations.md §3). The bracket is exactly the
error dynamics (2.8) evaluated with the estimated fault, so `robot.error_dynamics` is reused.

Initialisation: zeta(0) = -c p(z(0)) with the leaf c = `init_blend`; c = 1 gives
F_hat(0) = 0 (docs/equations.md §3, first-second peak ~2 -> ~1e-3), c = 0 is the naive zeta(0) = 0.

Discretisation: forward Euler on zeta with z and u held over the control period. The loop
gain is l dt = 0.02 at the defaults, so Euler is stable and its decay rate
-ln(1 - l dt)/dt differs from l by 1 %; z is only known at the samples, so a higher-order
rule would not add accuracy.
"""

from __future__ import annotations

from typing import NamedTuple

from jax import Array

from ..params import leaf, pytree_dataclass
from ..robot import error_dynamics
from . import Observer


@pytree_dataclass
class FOParams:
    """Gains of the fault observer (2.35); defaults of docs/equations.md §3."""

    l1: float = leaf(
        20.0, "FO gain l1 of p(z) = (l1 x_e, l2 theta_e): Delta_v rate", gt=0, unit="1/s"
    )
    l2: float = leaf(20.0, "FO gain l2 of p(z): Delta_omega rate", gt=0, unit="1/s")
    init_blend: float = leaf(
        1.0,
        "zeta(0) = -init_blend p(z(0)): 1 gives F_hat(0) = 0, 0 is the naive zeta(0) = 0",
        ge=0,
        le=1,
    )


class ErrorMeas(NamedTuple):
    """What the fault observers see: the tracking error (2.4) and the reference velocities."""

    x_e: Array
    y_e: Array
    theta_e: Array
    v_d: Array
    w_d: Array


class FOState(NamedTuple):
    """Observer state zeta of (2.35), one scalar per fault channel."""

    zeta_v: Array
    zeta_w: Array


def init(params: FOParams, meas: ErrorMeas) -> FOState:
    """zeta(0) = -init_blend p(z(0))."""
    c = params.init_blend
    return FOState(-c * params.l1 * meas.x_e, -c * params.l2 * meas.theta_e)


def estimate(
    params: FOParams, state: FOState, meas: ErrorMeas, dt: float = 0.0
) -> tuple[Array, Array]:
    """F_hat = zeta + p(z) = (Delta_v_hat, Delta_omega_hat); `dt` is unused (same call as IFO)."""
    return state.zeta_v + params.l1 * meas.x_e, state.zeta_w + params.l2 * meas.theta_e


def step(
    params: FOParams, state: FOState, meas: ErrorMeas, u: tuple[Array, Array], dt: float
) -> FOState:
    """One forward-Euler step of zeta' = -L (f + g (u + F_hat)); u = commanded (v, omega)."""
    v, w = u
    f_v, f_w = estimate(params, state, meas)
    dx_e, _, dth_e = error_dynamics(
        meas.x_e, meas.y_e, meas.theta_e, v, w, meas.v_d, meas.w_d, f_v, f_w
    )
    return FOState(state.zeta_v - dt * params.l1 * dx_e, state.zeta_w - dt * params.l2 * dth_e)


def fault_observer(init_fn, estimate_fn, step_fn, params: type) -> Observer:
    """The `Observer` of a velocity-fault observer on the tracking error `ctx.err` and the
    commanded velocities, from its `init(p, meas)`, `estimate(p, s, meas, dt)` and
    `step(p, s, meas, (v_c, w_c), dt)` (the FO's and the IFO's calls): estimates `dv`, `dw`."""

    def obs_estimate(p, s, ctx) -> dict[str, Array]:
        f_v, f_w = estimate_fn(p, s, ctx.err, ctx.dt)
        return {"dv": f_v, "dw": f_w}

    def obs_update(p, s, ctx, cmd):
        return step_fn(p, s, ctx.err, (cmd.v_c, cmd.w_c), ctx.dt)

    return Observer(
        lambda p, ctx: init_fn(p, ctx.err), obs_estimate, obs_update, params, ("dv", "dw")
    )


FO = fault_observer(init, estimate, step, FOParams)
"""The FO (2.35) on the tracking error and the commanded velocities: estimates `dv`, `dw`."""
