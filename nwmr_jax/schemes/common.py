"""Pieces the built-in schemes share: the tracking-error measurement the fault observers see,
the compensated Kanayama command (3.25)/(3.71), and Kanayama as an outer law of
`cascade` (`kanayama_law`, `KANAYAMA`)."""

from __future__ import annotations

import jax

from ..controllers import OuterLaw, VelocityCommand
from ..controllers.kinematic import KanayamaGains, kanayama
from ..observers import fo as _fo
from ..robot import error_dynamics, tracking_error


def error_meas(meas, ref) -> _fo.ErrorMeas:
    """The tracking error (2.4) and the reference velocities: what the fault observers see."""
    x_e, y_e, th_e = tracking_error(meas.x, meas.y, meas.theta, ref.x, ref.y, ref.theta)
    return _fo.ErrorMeas(x_e, y_e, th_e, ref.v, ref.w)


def compensated_command(g: KanayamaGains, limits, em: _fo.ErrorMeas, c, f_v, f_w):
    """(3.25)/(3.71): v_c = v_d cos(theta_e) + k_x x_e + c Delta_v_hat, likewise omega_c."""
    v0, w0 = kanayama(g, em.x_e, em.y_e, em.theta_e, em.v_d, em.w_d)
    return limits.clip(v0 + c * f_v, w0 + c * f_w)


def kanayama_law(velocities: str = "measured") -> OuterLaw:
    """Kanayama (2.6), with a fault observer's compensation (3.25)/(3.71), as an outer law.

    Without `rates` the command is (2.6) (no fault observer) or (3.25) on the tracking error.
    With `rates`, v_c' and omega_c' are the `jax.jvp` of (3.25) along the error dynamics (2.8)
    and the reference's v_d', omega_d' (Delta_hat held: its derivative is not used), with the
    drive velocities `velocities` names:

    - "measured": the measured (v, omega); the pose moves with v - Delta_v (2.7), so the fault
      estimate, where there is one, enters (2.8) (`kanayama_smc_eso`, `b_smc`);
    - "estimated": the observers' `v`, `w` (the HiGO's, which already estimates the realised
      motion, so no fault term: `doa_smc`, `higo_smc`).
    """
    if velocities not in ("measured", "estimated"):
        raise ValueError(f"velocities = {velocities!r}: allowed 'measured' or 'estimated'")

    def command(g: KanayamaGains, ctx, signals, fault, rates: bool) -> VelocityCommand:
        limits, em, ref = ctx.limits, ctx.err, ctx.ref
        if not rates:
            if fault is None:  # (2.6), on the step's tracking error (computed once)
                v, w = kanayama(g, em.x_e, em.y_e, em.theta_e, em.v_d, em.w_d)
                return VelocityCommand(*limits.clip(v, w))
            return VelocityCommand(*compensated_command(g, limits, em, *fault))
        c, f_v, f_w = (0.0, 0.0, 0.0) if fault is None else fault

        def law(x_e, y_e, th_e, v_d, w_d):
            e = _fo.ErrorMeas(x_e, y_e, th_e, v_d, w_d)
            return compensated_command(g, limits, e, c, f_v, f_w)

        if velocities == "estimated":
            if "v" not in signals:
                raise ValueError(
                    "kanayama_law('estimated') needs an observer that estimates `v`, `w` "
                    f"(the scheme's observers estimate {sorted(signals)})"
                )
            vel, extra = (signals["v"], signals["w"]), ()
        else:
            vel, extra = (ctx.meas.v, ctx.meas.w), (() if fault is None else (f_v, f_w))
        rate = error_dynamics(em.x_e, em.y_e, em.theta_e, *vel, ref.v, ref.w, *extra)
        (v_c, w_c), (dv_c, dw_c) = jax.jvp(law, tuple(em), (*rate, ref.dv, ref.dw))
        return VelocityCommand(v_c, w_c, dv_c, dw_c)

    return OuterLaw(command, KanayamaGains)


KANAYAMA = kanayama_law("measured")
"""Kanayama (2.6) / (3.25) with rates along the measured drive velocities."""
