"""Section 3.3's FB-IFO-SMC-ESO: fuzzy-scheduled, IFO-compensated Kanayama outer loop (3.71)
with Tables 3.7-3.9, and the PI-surface SMC (3.54) with the fal-ESO (2.50) inner loop.

It is `kanayama_smc_eso` with the Kanayama gains scheduled by `controllers.fuzzy` from the
tracking errors and their rates (2.8) (measured drive velocities, IFO fault estimate). The
inner loop's v_c' and omega_c' are the jvp of (3.71) along the error dynamics, the reference's
accelerations and the gains' own lag dynamics, so the scheduling enters the SMC's
feed-forward exactly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax

from ..barrier import materialize
from ..controllers import VelocityCommand
from ..controllers import fuzzy as _fuzzy
from ..controllers.kinematic import KanayamaGains
from ..controllers.pi_smc import PI_SMC, PISMCGains, PISMCState, pi_smc_init
from ..observers import Context, NominalModel
from ..observers import eso as _eso
from ..observers import fo as _fo
from ..observers import ifo as _ifo
from ..params import group, leaf, pytree_dataclass
from ..robot import error_dynamics
from . import Command, Scheme, register
from .cascade import cascade
from .common import KANAYAMA, compensated_command, error_meas

# --- kanayama_smc_eso: IFO-compensated Kanayama outer loop, PI-surface SMC + ESO inner ----


@pytree_dataclass
class SMCESOGains:
    kinematic: KanayamaGains = group(KanayamaGains, "outer loop: Kanayama law (3.71)")
    observer: _ifo.IFOParams = group(_ifo.IFOParams, "improved fault observer IFO (2.37)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.71)", ge=0, le=1
    )
    smc: PISMCGains = group(PISMCGains, "inner loop: PI-surface SMC (3.48), (3.54)")
    eso: _eso.ESOParams = group(_eso.ESOParams, "extended state observer (2.50)")


# v_c' along the error dynamics (2.8) with the measured drive velocities and F_hat; the
# PI-surface SMC reads the ESO's D_hat
register(
    cascade(
        KANAYAMA,
        PI_SMC,
        {"observer": _ifo.IFO, "eso": _eso.ESO},
        name="kanayama_smc_eso",
        gains=SMCESOGains,
        inner_key="smc",
        doc="IFO-compensated Kanayama (3.71), PI-surface SMC (3.54) with the fal-ESO (2.50) on "
        "(2.30)",
    )
)


# --- fuzzy_ifo_smc_eso: kanayama_smc_eso with fuzzy-scheduled gains (hand-written) ---------
# Not a cascade: its outer law has a state of its own (the gains' lag dynamics), and its
# errors and rates feed three inferences, the jvp and the IFO update, so they pass through a
# barrier that the observers must read after; the parts are the cascade's objects.


@pytree_dataclass
class FuzzySMCESOGains:
    kinematic: KanayamaGains = group(KanayamaGains, "outer loop: nominal gains k0 of (3.71)")
    fuzzy: _fuzzy.FuzzyParams = group(_fuzzy.FuzzyParams, "Mamdani scheduling (Tables 3.7-3.9)")
    observer: _ifo.IFOParams = group(_ifo.IFOParams, "improved fault observer IFO (2.37)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.71)", ge=0, le=1
    )
    smc: PISMCGains = group(PISMCGains, "inner loop: PI-surface SMC (3.48), (3.54)")
    eso: _eso.ESOParams = group(_eso.ESOParams, "extended state observer (2.50)")


class FuzzySMCESOState(NamedTuple):
    smc: PISMCState
    obs: _ifo.IFOState
    eso: _eso.ESOState
    fuzzy: _fuzzy.FuzzyState


def _init(gains, ctx: Context):
    meas = ctx.meas
    zero = 0.0 * meas.v
    return FuzzySMCESOState(
        pi_smc_init(zero),
        _ifo.init(gains.observer, error_meas(meas, ctx.ref)),
        _eso.init(gains.eso, _eso.VelocityMeas(meas.v, meas.w)),
        _fuzzy.init(gains.kinematic, zero),
    )


def _step(gains, cstate, ctx: Context):
    meas, ref, limits, t, dt = ctx.meas, ctx.ref, ctx.limits, ctx.t, ctx.dt
    em = error_meas(meas, ref)
    fault = _ifo.IFO.estimate(gains.observer, cstate.obs, ctx._replace(err=em))
    f_v, f_w = fault["dv"], fault["dw"]
    rates = error_dynamics(em.x_e, em.y_e, em.theta_e, meas.v, meas.w, ref.v, ref.w, f_v, f_w)
    # the errors and rates feed the three inferences, the jvp and the observers: compute once
    em, rates = materialize((em, rates), t)
    ctx = ctx._replace(model=NominalModel(ctx.model), err=em)
    target = _fuzzy.targets(gains.fuzzy, gains.kinematic, (em.x_e, em.y_e, em.theta_e), rates)
    target = materialize(target, t)
    k_rates = _fuzzy.rates(gains.fuzzy, cstate.fuzzy, target)

    def command(x_e, y_e, th_e, v_d, w_d, k_x, k_y, k_theta):
        e = _fo.ErrorMeas(x_e, y_e, th_e, v_d, w_d)
        k = KanayamaGains(k_x=k_x, k_y=k_y, k_theta=k_theta)
        return compensated_command(k, limits, e, gains.compensate, f_v, f_w)

    (v_c, w_c), (dv_c, dw_c) = jax.jvp(
        command, (*em, *cstate.fuzzy), (*rates, ref.dv, ref.dw, *k_rates)
    )
    cmd = VelocityCommand(*materialize((v_c, w_c, dv_c, dw_c), t))
    est = _eso.ESO.estimate(gains.eso, cstate.eso, ctx)
    smc, (u1, u2), _ = PI_SMC.step(gains.smc, cstate.smc, ctx, cmd, est)
    out = Command(u1, u2, cmd.v_c, cmd.w_c)
    eso = _eso.ESO.update(gains.eso, cstate.eso, ctx, out)  # the ESO first, as the cascade does
    obs = _ifo.IFO.update(gains.observer, cstate.obs, ctx, out)
    new = FuzzySMCESOState(smc, obs, eso, _fuzzy.lag(gains.fuzzy, cstate.fuzzy, target, dt))
    return new, out, {**fault, **est}


register(
    Scheme(
        "fuzzy_ifo_smc_eso",
        "velocity",
        FuzzySMCESOGains,
        _init,
        _step,
        "Section 3.3's FB-IFO-SMC-ESO: Mamdani-scheduled (Tables 3.7-3.9), IFO-compensated "
        "Kanayama (3.71), PI-surface SMC (3.54) with the fal-ESO (2.50) on (2.30)",
    )
)
