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
from ..controllers import fuzzy as _fuzzy
from ..controllers.kinematic import KanayamaGains
from ..controllers.pi_smc import PISMCGains, PISMCState, pi_smc_init, pi_smc_step
from ..observers import eso as _eso
from ..observers import fo as _fo
from ..observers import ifo as _ifo
from ..params import group, leaf, pytree_dataclass
from ..robot import error_dynamics
from . import Command, Scheme, register
from .common import compensated_command, error_meas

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


class SMCESOState(NamedTuple):
    smc: PISMCState
    obs: _ifo.IFOState
    eso: _eso.ESOState


def _smc_eso_init(gains, model, limits, meas, ref, dt):
    vm = _eso.VelocityMeas(meas.v, meas.w)
    return SMCESOState(
        pi_smc_init(0.0 * meas.v),
        _ifo.init(gains.observer, error_meas(meas, ref)),
        _eso.init(gains.eso, vm),
    )


def _smc_eso_step(gains, model, limits, cstate, meas, ref, t, dt):
    em = error_meas(meas, ref)
    f_v, f_w = _ifo.estimate(gains.observer, cstate.obs, em, dt)

    def command(x_e, y_e, th_e, v_d, w_d):
        e = _fo.ErrorMeas(x_e, y_e, th_e, v_d, w_d)
        return compensated_command(gains.kinematic, limits, e, gains.compensate, f_v, f_w)

    # v_c' along the error dynamics (2.8) with the measured drive velocities and F_hat
    rates = error_dynamics(em.x_e, em.y_e, em.theta_e, meas.v, meas.w, ref.v, ref.w, f_v, f_w)
    (v_c, w_c), (dv_c, dw_c) = jax.jvp(command, tuple(em), (*rates, ref.dv, ref.dw))
    v_c, w_c, dv_c, dw_c = materialize((v_c, w_c, dv_c, dw_c), t)
    smc, eso, (u1, u2), est = smc_eso_inner(gains, model, cstate, meas, (v_c, w_c, dv_c, dw_c), dt)
    new = SMCESOState(smc, _ifo.step(gains.observer, cstate.obs, em, (v_c, w_c), dt), eso)
    return new, Command(u1, u2, v_c, w_c), {"dv": f_v, "dw": f_w, **est}


def smc_eso_inner(gains, model, cstate, meas, command, dt):
    """The inner loop of section 3.3: the PI-surface SMC (3.54) on the command (v_c, w_c) and
    its rates, fed the ESO's D_hat, then the ESO update with the saturated inputs. `gains`
    has `smc` and `eso`, `cstate` has `smc` and `eso`. Returns (smc, eso, (u1, u2), ESO
    estimates)."""
    est = _eso.estimate(gains.eso, cstate.eso)
    k = model.coefficients()
    smc, (u1, u2) = pi_smc_step(
        gains.smc, cstate.smc, k, command, meas.v, meas.w, (est["Dv"], est["Dw"]), dt
    )
    u1, u2 = model.saturate(u1, u2)
    vm = _eso.VelocityMeas(meas.v, meas.w)
    a = (k[0] * u1 + k[1] * meas.v, k[2] * u2 + k[3] * meas.w)
    return smc, _eso.step(gains.eso, cstate.eso, vm, a, dt), (u1, u2), est


register(
    Scheme(
        "kanayama_smc_eso",
        "velocity",
        SMCESOGains,
        _smc_eso_init,
        _smc_eso_step,
        "IFO-compensated Kanayama (3.71), PI-surface SMC (3.54) with the fal-ESO (2.50) on (2.30)",
    )
)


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


def _init(gains, model, limits, meas, ref, dt):
    zero = 0.0 * meas.v
    return FuzzySMCESOState(
        pi_smc_init(zero),
        _ifo.init(gains.observer, error_meas(meas, ref)),
        _eso.init(gains.eso, _eso.VelocityMeas(meas.v, meas.w)),
        _fuzzy.init(gains.kinematic, zero),
    )


def _step(gains, model, limits, cstate, meas, ref, t, dt):
    em = error_meas(meas, ref)
    f_v, f_w = _ifo.estimate(gains.observer, cstate.obs, em, dt)
    rates = error_dynamics(em.x_e, em.y_e, em.theta_e, meas.v, meas.w, ref.v, ref.w, f_v, f_w)
    # the errors and rates feed the three inferences, the jvp and the observers: compute once
    em, rates = materialize((em, rates), t)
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
    v_c, w_c, dv_c, dw_c = materialize((v_c, w_c, dv_c, dw_c), t)
    smc, eso, (u1, u2), est = smc_eso_inner(gains, model, cstate, meas, (v_c, w_c, dv_c, dw_c), dt)
    new = FuzzySMCESOState(
        smc,
        _ifo.step(gains.observer, cstate.obs, em, (v_c, w_c), dt),
        eso,
        _fuzzy.lag(gains.fuzzy, cstate.fuzzy, target, dt),
    )
    return new, Command(u1, u2, v_c, w_c), {"dv": f_v, "dw": f_w, **est}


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
