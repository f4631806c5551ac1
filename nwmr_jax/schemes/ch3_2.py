"""Chapter 3.2: dual-observer-aided sliding mode control (DOA-SMC) and its two baselines.

All three run on the `torque` plant (3.15) (model kind "torque"): the inputs are the wheel
torques, the pose is the wheel-axle centre. What distinguishes them:

- `doa_smc`: the extended HiGO (3.16) (notes 5, `observers/higo.py`) estimates (v, omega)
  and D from the measured pose; the fault observer FO (2.35) (`observers/fo.py`) estimates
  (Delta_v, Delta_omega) from the tracking error and the commanded velocities, and its
  estimate compensates the kinematic law (3.25); the adaptive SMC (notes 7,
  `controllers/adaptive_smc.py`) makes the HiGO's velocity estimate track the command.
- `higo_smc`: the same without the fault observer: the kinematic law is (2.6), nothing
  estimates or compensates the faults (with `compensate = 0`, `doa_smc` is the same closed
  loop, its FO only watching).
- `b_smc`: the basic SMC: measured drive velocities, no observers, no D_hat, a fixed
  switching gain (`FixedSMCGains`), the kinematic law (2.6).

One control step (the command is held over the period):

    e = tracking error (2.4);  z2_hat, D_hat = HiGO estimate (saturated against peaking)
    theta_c = (3.25) with Delta_hat (FO estimate; doa_smc only), clipped to the limits
    theta_c' = jax.jvp of that law along the error dynamics (2.8) with z2_hat and the
               reference's v_d', omega_d' (Delta_hat held: its derivative is not used)
    delta = z2_hat - theta_c;  tau = the SMC law, clipped to the nominal torque limit
    HiGO update with B_hat tau (the applied torques), FO update with theta_c.

The HiGO only sees the pose, which the robot moves with its *realised* velocities
(v - Delta_v, omega - Delta_omega (2.7)); so z2_hat estimates those, and its D_hat the
realised acceleration minus B_hat tau. While a velocity fault acts, both differ from the
simulator's truths (the drive velocities and D relative to the drive's v'), and the rates
along (2.8) use z2_hat with no further fault term. The FO sees the difference between the
command and the realised motion, i.e. what the inner loop leaves of the fault.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

from ..barrier import materialize
from ..controllers.adaptive_smc import (
    AdaptiveSMCGains,
    AdaptiveSMCState,
    FixedSMCGains,
    adaptive_smc_init,
    adaptive_smc_step,
    fixed_smc,
)
from ..controllers.kinematic import KanayamaGains
from ..observers import fo as _fo
from ..observers import higo as _higo
from ..params import group, leaf, pytree_dataclass
from ..robot import error_dynamics
from . import Command, Scheme, register
from .common import compensated_command, error_meas


@pytree_dataclass
class DOASMCGains:
    kinematic: KanayamaGains = group(KanayamaGains, "kinematic law (3.25)")
    higo: _higo.HiGOParams = group(_higo.HiGOParams, "extended high-gain observer (3.16)")
    observer: _fo.FOParams = group(_fo.FOParams, "fault observer FO (2.35)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.25)", ge=0, le=1
    )
    smc: AdaptiveSMCGains = group(AdaptiveSMCGains, "adaptive SMC (notes 7)")


@pytree_dataclass
class HiGOSMCGains:
    kinematic: KanayamaGains = group(KanayamaGains, "kinematic law (2.6)")
    higo: _higo.HiGOParams = group(_higo.HiGOParams, "extended high-gain observer (3.16)")
    smc: AdaptiveSMCGains = group(AdaptiveSMCGains, "adaptive SMC (notes 7)")


@pytree_dataclass
class BSMCGains:
    kinematic: KanayamaGains = group(KanayamaGains, "kinematic law (2.6)")
    smc: FixedSMCGains = group(FixedSMCGains, "SMC with a fixed switching gain")


class DOASMCState(NamedTuple):
    higo: _higo.HiGOState
    fo: Any  # FOState, or () without the fault observer
    smc: AdaptiveSMCState


def _pose(meas) -> _higo.PoseMeas:
    return _higo.PoseMeas(meas.x, meas.y, meas.theta)


def _command_and_rate(g: KanayamaGains, limits, em, c, f_v, f_w, v, w, ref, t):
    """(3.25) and its time derivative along (2.8) with velocities (v, w), by `jax.jvp`."""

    def command(x_e, y_e, th_e, v_d, w_d):
        e = _fo.ErrorMeas(x_e, y_e, th_e, v_d, w_d)
        return compensated_command(g, limits, e, c, f_v, f_w)

    rates = error_dynamics(em.x_e, em.y_e, em.theta_e, v, w, ref.v, ref.w)
    (v_c, w_c), (dv_c, dw_c) = jax.jvp(command, tuple(em), (*rates, ref.dv, ref.dw))
    return materialize((v_c, w_c, dv_c, dw_c), t)


def _observer_smc_scheme(name: str, gains_cls: type, with_fo: bool, doc: str) -> Scheme:
    def init(gains, model, limits, meas, ref, dt):
        zero = 0.0 * meas.x
        fo = _fo.init(gains.observer, error_meas(meas, ref)) if with_fo else ()
        return DOASMCState(
            _higo.init(gains.higo, _pose(meas)), fo, adaptive_smc_init(gains.smc, zero)
        )

    def step(gains, model, limits, cstate, meas, ref, t, dt):
        em = error_meas(meas, ref)
        est = _higo.estimate(gains.higo, cstate.higo)
        if with_fo:
            f_v, f_w = _fo.estimate(gains.observer, cstate.fo, em, dt)
            c = gains.compensate
        else:
            f_v = f_w = c = 0.0
        v_c, w_c, dv_c, dw_c = _command_and_rate(
            gains.kinematic, limits, em, c, f_v, f_w, est["v"], est["w"], ref, t
        )
        delta = (est["v"] - v_c, est["w"] - w_c)
        smc, (tau_r, tau_l) = adaptive_smc_step(
            gains.smc, cstate.smc, model, (dv_c, dw_c), (est["Dv"], est["Dw"]), delta, dt
        )
        tau_r, tau_l = model.saturate(tau_r, tau_l)
        higo = _higo.step(gains.higo, cstate.higo, _pose(meas), model.input_accel(tau_r, tau_l), dt)
        if with_fo:
            fo = _fo.step(gains.observer, cstate.fo, em, (v_c, w_c), dt)
            est = {**est, "dv": f_v, "dw": f_w}
        else:
            fo = ()
        return DOASMCState(higo, fo, smc), Command(tau_r, tau_l, v_c, w_c), est

    return register(Scheme(name, "torque", gains_cls, init, step, doc))


_observer_smc_scheme(
    "doa_smc",
    DOASMCGains,
    True,
    "DOA-SMC (3.2): HiGO (3.16) velocities and D, FO (2.35) compensating (3.25), adaptive SMC",
)
_observer_smc_scheme(
    "higo_smc",
    HiGOSMCGains,
    False,
    "HiGO-SMC (3.2): HiGO (3.16) velocities and D, adaptive SMC, no fault observer",
)


def _b_smc_init(gains, model, limits, meas, ref, dt):
    return ()


def _b_smc_step(gains, model, limits, cstate, meas, ref, t, dt):
    em = error_meas(meas, ref)
    v_c, w_c, dv_c, dw_c = _command_and_rate(
        gains.kinematic, limits, em, 0.0, 0.0, 0.0, meas.v, meas.w, ref, t
    )
    delta = (meas.v - v_c, meas.w - w_c)
    tau_r, tau_l = model.saturate(*fixed_smc(gains.smc, model, (dv_c, dw_c), delta))
    return cstate, Command(tau_r, tau_l, v_c, w_c), {}


register(
    Scheme(
        "b_smc",
        "torque",
        BSMCGains,
        _b_smc_init,
        _b_smc_step,
        "B-SMC (3.2): Kanayama (2.6), SMC on the measured velocities with a fixed switching gain",
    )
)
