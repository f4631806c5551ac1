"""Chapter 4: GISMC with prescribed performance and the IDO, and the baselines of Table 4.3.

All three run on the `torque` plant (model kind "torque", CoM offset d != 0) and control the
centre of mass (docs/equations.md §12): z1 = (x_c, y_c) = (x + d cos theta, y + d sin theta) with
z1' = J theta_v, J = [[c, -d s], [s, d c]] (det J = d), theta_v = (v, omega), so

    z1'' = N tau + Q + z3,   N = J B_hat,   Q = J' theta_v + J C_hat(theta_v),

(4.10), with B_hat tau and C_hat the nominal model's input and Coriolis accelerations
(`TorqueDrive.input_accel`, `coriolis_accel`) and z3 everything else: model error, input and
velocity faults, wheel slip, external forces. The centre of mass tracks the reference's point
d ahead, z1_d = (x_d + d cos theta_d, y_d + d sin theta_d), so that the axle centre (the pose
the metrics judge) follows the reference once the heading does; theta is the internal
dynamics (stable for forward motion with d > 0).

- `gismc`: prescribed performance (4.28)-(4.31) on each channel of e = z1 - z1_d, the global
  integral sliding surface (4.33) and law (4.36) as corrected in `controllers/ppc.py`, the IDO
  (4.14) (`observers/ido.py`, docs/equations.md §10) for z1' (in e') and z3 (its plain functions,
  not the `ido.IDO` object: the torque law and the IDO's input N tau + Q share one Q here);
- `smc_ido`: the same sliding law on the raw error (no funnel, no global term: an integral
  sliding mode, delta(0) != 0) with the IDO;
- `asmc`: the integral sliding mode on the raw error with the measured velocities, no
  disturbance estimate, and an adaptive switching gain per channel (the adaptation of
  docs/equations.md §7: `controllers/adaptive_smc.gain_rate`, leakage and projection).

The torque is tau = B_hat^-1 J^-1 (z1_d'' + e''_law - Q - z3_hat), clipped to the nominal
torque limit. There is no velocity command at torque level; `Command.v_c, w_c` report
J^-1 z1_d', the drive velocities that move z1 along its reference. The velocity limits of
section 4.3.2 (|v| <= 2, |omega| <= 2.5) are not imposed. Recorded estimates: the IDO's
z3_hat in the two output channels (`z3a`, `z3b`), its adaptive gain (`ido_beta`) and its fault
alarm F_D (4.22) (`ido_alarm`); these have no simulator truth, so they get no error metrics.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from ..barrier import materialize
from ..controllers import adaptive_smc as _asmc
from ..controllers import ppc as _ppc
from ..observers import ido as _ido
from ..params import group, leaf, pytree_dataclass
from ..trig import cos_sin
from . import Command, Scheme, register


@pytree_dataclass
class GISMCGains:
    ppc: _ppc.PPCParams = group(_ppc.PPCParams, "prescribed performance (4.28)-(4.31)")
    gismc: _ppc.GISMCParams = group(_ppc.GISMCParams, "global integral SMC (4.33)-(4.36)")
    ido: _ido.IDOParams = group(_ido.IDOParams, "improved disturbance observer (4.14)")


@pytree_dataclass
class ISMCParams:
    """Integral sliding surface on the raw error and its reaching law (the baselines)."""

    kappa0: float = leaf(2.0, "surface gain kappa_0 (double pole of the error dynamics)", gt=0)
    kappa1: float = leaf(1.0, "switching gain kappa_1 of tanh(delta/phi)", ge=0)
    kappa2: float = leaf(15.0, "linear reaching gain kappa_2", ge=0, unit="1/s")
    phi: float = leaf(0.05, "boundary layer of tanh(delta/phi)", gt=0)


@pytree_dataclass
class SMCIDOGains:
    ismc: ISMCParams = group(ISMCParams, "integral sliding mode on the raw error")
    ido: _ido.IDOParams = group(_ido.IDOParams, "improved disturbance observer (4.14)")


@pytree_dataclass
class ASMCGains:
    kappa0: float = leaf(2.0, "surface gain kappa_0 (double pole of the error dynamics)", gt=0)
    smc: _asmc.AdaptiveSMCGains = group(
        _asmc.AdaptiveSMCGains,
        "reaching law: linear gain lam, adaptive switching gain (docs/equations.md §7), "
        "boundary layer phi",
    )


class Chapter4State(NamedTuple):
    law: _ppc.GISMCState
    ido: Any  # IDOState, or () for asmc
    adapt: Any  # AdaptiveSMCState, or () without the adaptive switching gain


def _reference(model, ref):
    """z1_d, z1_d', z1_d'' of the reference's point d ahead."""
    c, s = cos_sin(ref.theta)
    d, w = model.d, ref.w
    z = (ref.x + d * c, ref.y + d * s)
    dz = (ref.dx - d * s * w, ref.dy + d * c * w)
    ddz = (ref.ddx - d * (c * w * w + s * ref.dw), ref.ddy - d * (s * w * w - c * ref.dw))
    return z, dz, ddz


def _j_inv(model, o: _ido.CoMOutput, a, b):
    """J^-1 (a, b) = (c a + s b, (-s a + c b) / d)."""
    return o.c * a + o.s * b, (-o.s * a + o.c * b) / model.d


def _torques(model, meas, o: _ido.CoMOutput, accel, z3_hat, t):
    """tau = B_hat^-1 J^-1 (z1'' - Q - z3_hat), saturated; and N tau + Q for the IDO."""
    q = _ido.com_q(model, meas, o)
    a_v, a_w = _j_inv(model, o, accel[0] - q[0] - z3_hat[0], accel[1] - q[1] - z3_hat[1])
    tau = materialize(model.saturate(*model.torques_for(a_v, a_w)), t)
    b_v, b_w = model.input_accel(*tau)
    n_tau = _ido.com_j(model, o, b_v, b_w)
    return tau, (n_tau[0] + q[0], n_tau[1] + q[1])


def _variant(name: str, gains_cls: type, prescribed: bool, with_ido: bool, doc: str) -> Scheme:
    def law_params(gains):
        if prescribed:
            return gains.gismc, gains.ppc
        if with_ido:
            k = gains.ismc
            g = _ppc.GISMCParams(
                kappa0=k.kappa0, kappa1=k.kappa1, kappa2=k.kappa2, lam_p=1.0, phi=k.phi
            )
        else:
            a = gains.smc
            g = _ppc.GISMCParams(
                kappa0=gains.kappa0, kappa1=0.0, kappa2=a.lam, lam_p=1.0, phi=a.phi
            )
        return g, _ppc.PPCParams()  # the funnel is not used without `prescribed`

    def init(gains, ctx):
        model, meas, ref = ctx.model, ctx.meas, ctx.ref
        g, pp = law_params(gains)
        o = _ido.com_output(model, meas)
        z1d, dz1d, _ = _reference(model, ref)
        e = (o.z1[0] - z1d[0], o.z1[1] - z1d[1])
        de = (o.dz1[0] - dz1d[0], o.dz1[1] - dz1d[1])
        t0 = 0.0 * meas.x
        law = _ppc.gismc_init(g, pp, t0, e, de, prescribed=prescribed, glob=prescribed)
        ido = _ido.init(gains.ido, _ido.OutputMeas(*o.z1), *o.dz1) if with_ido else ()
        adapt = () if with_ido else _asmc.adaptive_smc_init(gains.smc, t0)
        return Chapter4State(law, ido, adapt)

    def step(gains, cstate, ctx):
        model, meas, ref, t, dt = ctx.model, ctx.meas, ctx.ref, ctx.t, ctx.dt
        g, pp = law_params(gains)
        o = _ido.com_output(model, meas)
        z1d, dz1d, ddz1d = _reference(model, ref)
        e = (o.z1[0] - z1d[0], o.z1[1] - z1d[1])
        if with_ido:
            est = _ido.estimate(gains.ido, cstate.ido)
            vel, z3_hat = (est["z2a"], est["z2b"]), (est["z3a"], est["z3b"])
            switch = None
        else:
            vel, z3_hat = o.dz1, (0.0, 0.0)
            switch = (cstate.adapt.lam_v, cstate.adapt.lam_w)
        de = (vel[0] - dz1d[0], vel[1] - dz1d[1])
        law, acc, delta = _ppc.gismc_step(
            g, pp, cstate.law, t, e, de, dt, prescribed=prescribed, switch_gains=switch
        )
        accel = (ddz1d[0] + acc[0], ddz1d[1] + acc[1])
        (tau_r, tau_l), u_ido = _torques(model, meas, o, accel, z3_hat, t)
        v_c, w_c = _j_inv(model, o, *dz1d)
        out = {}
        if with_ido:
            ido = _ido.step(gains.ido, cstate.ido, _ido.OutputMeas(*o.z1), u_ido, dt)
            out = {
                "z3a": z3_hat[0],
                "z3b": z3_hat[1],
                "ido_beta": est["beta"],
                "ido_alarm": est["alarm"],
            }
            adapt = ()
        else:
            ido = ()
            a, s = gains.smc, cstate.adapt
            adapt = _asmc.AdaptiveSMCState(
                _asmc.project(a, s.lam_v + dt * _asmc.gain_rate(a, s.lam_v, delta[0])),
                _asmc.project(a, s.lam_w + dt * _asmc.gain_rate(a, s.lam_w, delta[1])),
            )
        return Chapter4State(law, ido, adapt), Command(tau_r, tau_l, v_c, w_c), out

    return register(Scheme(name, "torque", gains_cls, init, step, doc), checks=[_needs_offset])


def _needs_offset(p) -> str | None:
    if float(p.model.d) == 0.0:
        return (
            "model.d = 0.0: the chapter-4 schemes control the centre of mass, which needs an "
            "offset d != 0 from the wheel axle (docs/equations.md §12; det J = d); allowed: "
            "[-1, 0) or (0, 1]"
        )
    return None


_variant(
    "gismc",
    GISMCGains,
    True,
    True,
    "GISMC (ch. 4): prescribed performance (4.28)-(4.31), global integral SMC (4.33)-(4.36), "
    "IDO (4.14) for the CoM velocity and the lumped disturbance",
)
_variant(
    "smc_ido",
    SMCIDOGains,
    False,
    True,
    "SMC-IDO (ch. 4 baseline): integral SMC on the raw CoM error, IDO (4.14) velocity and z3",
)
_variant(
    "asmc",
    ASMCGains,
    False,
    False,
    "ASMC (ch. 4 baseline): integral SMC on the raw CoM error, measured velocities, adaptive "
    "switching gain (docs/equations.md §7), no disturbance estimate",
)
