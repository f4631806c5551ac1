"""The named closed-loop architectures: each is an (init, step) pair built from its parts.

A scheme's controller sees only its gains, the *nominal* model, the command limits, the
measurement and the reference; never the true plant, the faults or the disturbances.

    init(gains, model, limits, meas, ref, dt) -> cstate
    step(gains, model, limits, cstate, meas, ref, t, dt) -> (cstate, Command, estimates)

`estimates` maps names such as "dv" to the controller's estimate of that quantity; the
simulator records each as `<name>_hat` beside its truth `<name>_true`. Adding a controller is
adding a module and one `register(Scheme(...))` here; `sim.py` does not change.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from jax import Array

from .controllers.kinematic import KanayamaGains, kanayama
from .controllers.pid import PIGains, PIState, pi_init, pi_step
from .params import group, pytree_dataclass
from .robot import tracking_error


class Command(NamedTuple):
    """The controller's output: inputs (u1, u2) and the velocity commands behind them."""

    u1: Array
    u2: Array
    v_c: Array
    w_c: Array


class Scheme(NamedTuple):
    name: str
    plant: str
    gains: type
    init: Callable
    step: Callable
    doc: str


SCHEMES: dict[str, Scheme] = {}


def register(scheme: Scheme) -> Scheme:
    if scheme.name in SCHEMES:
        raise ValueError(f"scheme {scheme.name!r} is already registered")
    SCHEMES[scheme.name] = scheme
    return scheme


def _kinematic_command(g: KanayamaGains, limits, meas, ref):
    x_e, y_e, th_e = tracking_error(meas.x, meas.y, meas.theta, ref.x, ref.y, ref.theta)
    return limits.clip(*kanayama(g, x_e, y_e, th_e, ref.v, ref.w))


# --- kanayama: Kanayama (2.6) on the kinematic plant -------------------------------------


def _kanayama_init(gains, model, limits, meas, ref, dt):
    return ()


def _kanayama_step(gains, model, limits, cstate, meas, ref, t, dt):
    v_c, w_c = _kinematic_command(gains, limits, meas, ref)
    return cstate, Command(v_c, w_c, v_c, w_c), {}


register(
    Scheme(
        "kanayama",
        "kinematic",
        KanayamaGains,
        _kanayama_init,
        _kanayama_step,
        "Kanayama law (2.6) on the kinematic plant (velocities applied directly)",
    )
)


# --- kanayama_pi: Kanayama (2.6) outer loop, PI velocity inner loop ----------------------


@pytree_dataclass
class KanayamaPIGains:
    kinematic: KanayamaGains = group(KanayamaGains, "outer loop: Kanayama law (2.6)")
    inner: PIGains = group(PIGains, "inner loop: PI on the velocity errors")


def _kanayama_pi_init(gains, model, limits, meas, ref, dt) -> PIState:
    return pi_init(0.0 * meas.v)


def _kanayama_pi_step(gains, model, limits, cstate, meas, ref, t, dt):
    v_c, w_c = _kinematic_command(gains.kinematic, limits, meas, ref)
    cstate, (u1, u2) = pi_step(gains.inner, cstate, v_c, w_c, meas.v, meas.w, dt)
    return cstate, Command(u1, u2, v_c, w_c), {}


register(
    Scheme(
        "kanayama_pi",
        "velocity",
        KanayamaPIGains,
        _kanayama_pi_init,
        _kanayama_pi_step,
        "Kanayama law (2.6) outer loop, PI velocity inner loop, on the velocity dynamics (2.30)",
    )
)
