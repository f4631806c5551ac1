"""Pieces the built-in schemes share: the tracking-error measurement the fault observers see,
and the Kanayama command with and without fault compensation."""

from __future__ import annotations

from ..controllers.kinematic import KanayamaGains, kanayama
from ..observers import fo as _fo
from ..robot import tracking_error


def kinematic_command(g: KanayamaGains, limits, meas, ref):
    """Kanayama (2.6) on the measured tracking error, clipped to the command limits."""
    x_e, y_e, th_e = tracking_error(meas.x, meas.y, meas.theta, ref.x, ref.y, ref.theta)
    return limits.clip(*kanayama(g, x_e, y_e, th_e, ref.v, ref.w))


def error_meas(meas, ref) -> _fo.ErrorMeas:
    """The tracking error (2.4) and the reference velocities: what the fault observers see."""
    x_e, y_e, th_e = tracking_error(meas.x, meas.y, meas.theta, ref.x, ref.y, ref.theta)
    return _fo.ErrorMeas(x_e, y_e, th_e, ref.v, ref.w)


def compensated_command(g: KanayamaGains, limits, em: _fo.ErrorMeas, c, f_v, f_w):
    """(3.25)/(3.71): v_c = v_d cos(theta_e) + k_x x_e + c Delta_v_hat, likewise omega_c."""
    v0, w0 = kanayama(g, em.x_e, em.y_e, em.theta_e, em.v_d, em.w_d)
    return limits.clip(v0 + c * f_v, w0 + c * f_w)
