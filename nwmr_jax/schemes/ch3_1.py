"""Chapter 3.1: MFC-iPID with a fault observer, and its iPID and PID baselines.

All three velocity-plant schemes share the outer loop, the offset-point law (3.1), (3.5), and
differ in what the summary's comparison ("the proposed MFC-iPID controller was compared with
conventional PID and iPID controllers") changes one at a time:

| scheme        | fault observer + compensation (3.71) | inner loop                          |
| ------------- | ------------------------------------ | ----------------------------------- |
| `mfc_ipid`    | IFO (2.37)-(2.39), v_c + c Delta_hat | iPID (3.10), F_hat, theta_d' ff     |
| `offset_ipid` | none                                 | iPID (3.10), F_hat, theta_d' ff     |
| `offset_pid`  | none                                 | conventional PID, no F_hat, no ff   |

Resolutions:
- The fault observer of section 3.1 is not named; (3.71) (v_c + Delta_v_hat, with the estimates,
  docs/equations.md §1) is the IFO's compensation in section 3.3, so `mfc_ipid` uses the IFO in the
  corrected form of docs/equations.md §3, fed the tracking error (2.4) of the axle centre and the
  *commanded* (compensated) velocities, as the chapter-2 schemes do. The error model (2.34) does not
  depend on the outer law, so the observer is unchanged under (3.5).
- The velocity faults (2.7) act between the drive and the pose, so the inner loop cannot see
  them (its F holds the model error and disturbances of (2.30)); only the kinematic
  compensation can remove them. That is what separates `mfc_ipid` from `offset_ipid`.
- theta_d' of (3.10) is the time derivative of the commanded (v_c, omega_c), by `jax.jvp` of
  the outer law along the pose rate the controller believes, (v - Delta_v_hat, omega -
  Delta_omega_hat) from the measured drive velocities, and along p1d'' of the reference;
  Delta_hat is held constant in it (slowly varying fault, as the observer assumes).
- The iPID's input is saturated with the nominal model's limits before the ultra-local
  estimator records it (the controller knows its actuator limits).

Estimates: `dv`, `dw` (IFO), `Fv`, `Fw` (the F_hat the law used; no truth) and `Dv`, `Dw`,
the lumped disturbance of (2.30) relative to the nominal k-model that F_hat implies:
D_hat = F_hat + (alpha - k1) u - k2 v (k from the nominal model, only for reporting).

`offset_point` is the law (3.5) alone on the kinematic plant, the check of its inversion.
"""

from __future__ import annotations

import jax

from ..controllers import OuterLaw, VelocityCommand
from ..controllers.ipid import IPID, IPIDGains
from ..controllers.offset_point import OffsetPointGains, offset_point_law, offset_reference
from ..controllers.pid import PID, PIDGains
from ..observers import ifo as _ifo
from ..params import group, leaf, pytree_dataclass
from ..trig import cos_sin
from . import register
from .cascade import cascade


def _outer(g: OffsetPointGains, limits, meas, ref, c, f_v, f_w):
    """(v_c, omega_c) of (3.5) + c Delta_hat (3.71), clipped, and their time derivatives."""
    o = offset_reference(g.dl, ref)

    def command(x, y, th, x1d, y1d, dx1d, dy1d):
        v, w = offset_point_law(g, x, y, th, x1d, y1d, dx1d, dy1d)
        return limits.clip(v + c * f_v, w + c * f_w)

    v_r, w_r = meas.v - f_v, meas.w - f_w
    cth, sth = cos_sin(meas.theta)
    return jax.jvp(
        command,
        (meas.x, meas.y, meas.theta, o.x, o.y, o.dx, o.dy),
        (v_r * cth, v_r * sth, w_r, o.dx, o.dy, o.ddx, o.ddy),
    )


def _command(g: OffsetPointGains, limits, meas, ref):
    o = offset_reference(g.dl, ref)
    return limits.clip(*offset_point_law(g, meas.x, meas.y, meas.theta, o.x, o.y, o.dx, o.dy))


def _offset_point_command(g: OffsetPointGains, ctx, signals, fault, rates) -> VelocityCommand:
    """(3.5) (+ c Delta_hat (3.71)); with `rates`, v_c' and omega_c' along the pose rate the
    controller believes (see the module docstring)."""
    meas, limits, ref = ctx.meas, ctx.limits, ctx.ref
    if not rates and fault is None:
        return VelocityCommand(*_command(g, limits, meas, ref))
    if fault is None:
        zero = 0.0 * meas.v
        fault = (0.0, zero, zero)
    (v_c, w_c), (dv_c, dw_c) = _outer(g, limits, meas, ref, *fault)
    return VelocityCommand(v_c, w_c, *((dv_c, dw_c) if rates else ()))


OFFSET_POINT = OuterLaw(_offset_point_command, OffsetPointGains)
"""The offset-point law (3.1), (3.5) as an outer law, compensated (3.71) with a fault observer."""


# --- offset_point: (3.5) on the kinematic plant -------------------------------------------

register(
    cascade(
        OFFSET_POINT,
        plant="kinematic",
        name="offset_point",
        gains=OffsetPointGains,
        outer_key=None,
        doc="offset-point law (3.1), (3.5) on the kinematic plant (velocities applied directly)",
    )
)


# --- offset_pid: (3.5) outer loop, conventional PID inner loop ------------------------------


@pytree_dataclass
class OffsetPIDGains:
    kinematic: OffsetPointGains = group(OffsetPointGains, "outer loop: offset-point law (3.5)")
    inner: PIDGains = group(PIDGains, "inner loop: conventional PID on the velocity errors")


register(
    cascade(
        OFFSET_POINT,
        PID,
        name="offset_pid",
        gains=OffsetPIDGains,
        doc="chapter 3.1 baseline: offset-point law (3.5), conventional PID inner loop on "
        "(2.30), no fault observer",
    )
)


# --- offset_ipid: (3.5) outer loop, iPID inner loop, no fault observer ---------------------


@pytree_dataclass
class OffsetIPIDGains:
    kinematic: OffsetPointGains = group(OffsetPointGains, "outer loop: offset-point law (3.5)")
    inner: IPIDGains = group(IPIDGains, "inner loop: iPID (3.10) on the ultra-local model (3.9)")


register(
    cascade(
        OFFSET_POINT,
        IPID,
        name="offset_ipid",
        gains=OffsetIPIDGains,
        doc="chapter 3.1 baseline: offset-point law (3.5), iPID (3.10) inner loop on (2.30), "
        "no fault observer",
    )
)


# --- mfc_ipid: (3.5) + IFO compensation (3.71), iPID inner loop ----------------------------


@pytree_dataclass
class MFCIPIDGains:
    kinematic: OffsetPointGains = group(OffsetPointGains, "outer loop: offset-point law (3.5)")
    observer: _ifo.IFOParams = group(_ifo.IFOParams, "improved fault observer IFO (2.37)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.71)", ge=0, le=1
    )
    inner: IPIDGains = group(IPIDGains, "inner loop: iPID (3.10) on the ultra-local model (3.9)")


register(
    cascade(
        OFFSET_POINT,
        IPID,
        {"observer": _ifo.IFO},
        name="mfc_ipid",
        gains=MFCIPIDGains,
        doc="chapter 3.1: offset-point law (3.5) compensated by the IFO estimate (3.71), "
        "MFC-iPID (3.10) inner loop on (2.30)",
    )
)
