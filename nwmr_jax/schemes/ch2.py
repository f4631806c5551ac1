"""Chapter 2 (and section 3.1's observer variants): Kanayama's law (2.6), with a PI velocity
loop on (2.30), and with the fault observers FO (2.35) / IFO (2.37) in the outer loop,
optionally compensating (3.25)/(3.71). The observers see the tracking error, the reference and
the *commanded* velocities only."""

from __future__ import annotations

from typing import Any, NamedTuple

from ..barrier import materialize
from ..controllers.kinematic import KanayamaGains
from ..controllers.pid import PIGains, PIState, pi_init, pi_step
from ..observers import fo as _fo
from ..observers import ifo as _ifo
from ..params import group, leaf, pytree_dataclass
from . import Command, Scheme, register
from .common import compensated_command, error_meas, kinematic_command

# --- kanayama: Kanayama (2.6) on the kinematic plant -------------------------------------


def _kanayama_init(gains, model, limits, meas, ref, dt):
    return ()


def _kanayama_step(gains, model, limits, cstate, meas, ref, t, dt):
    v_c, w_c = kinematic_command(gains, limits, meas, ref)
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
    v_c, w_c = materialize(kinematic_command(gains.kinematic, limits, meas, ref), t)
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


class ObserverPIState(NamedTuple):
    pi: PIState
    obs: Any


def _observer_pi_scheme(name: str, obs, gains_cls: type, plant: str, doc: str) -> Scheme:
    """Kanayama (+ compensation) outer loop with fault observer `obs`; a PI inner loop on the
    velocity plant, none on the kinematic plant (there the command is the drive velocity)."""
    inner = plant == "velocity"

    def init(gains, model, limits, meas, ref, dt):
        pi = pi_init(0.0 * meas.v) if inner else ()
        return ObserverPIState(pi, obs.init(gains.observer, error_meas(meas, ref)))

    def step(gains, model, limits, cstate, meas, ref, t, dt):
        em = error_meas(meas, ref)
        f_v, f_w = obs.estimate(gains.observer, cstate.obs, em, dt)
        v_c, w_c = materialize(
            compensated_command(gains.kinematic, limits, em, gains.compensate, f_v, f_w), t
        )
        if inner:
            pi, (u1, u2) = pi_step(gains.inner, cstate.pi, v_c, w_c, meas.v, meas.w, dt)
        else:
            pi, (u1, u2) = (), (v_c, w_c)
        o = obs.step(gains.observer, cstate.obs, em, (v_c, w_c), dt)
        return ObserverPIState(pi, o), Command(u1, u2, v_c, w_c), {"dv": f_v, "dw": f_w}

    return register(Scheme(name, plant, gains_cls, init, step, doc))


@pytree_dataclass
class KanayamaPIFOGains:
    kinematic: KanayamaGains = group(KanayamaGains, "outer loop: Kanayama law (2.6)")
    inner: PIGains = group(PIGains, "inner loop: PI on the velocity errors")
    observer: _fo.FOParams = group(_fo.FOParams, "fault observer FO (2.35)")
    compensate: float = leaf(
        0.0,
        "weight c of the fault compensation v_c + c Delta_hat (3.25); 0: FO only watches",
        ge=0,
        le=1,
    )


@pytree_dataclass
class KanayamaPIIFOGains:
    kinematic: KanayamaGains = group(KanayamaGains, "outer loop: Kanayama law (2.6)")
    inner: PIGains = group(PIGains, "inner loop: PI on the velocity errors")
    observer: _ifo.IFOParams = group(_ifo.IFOParams, "improved fault observer IFO (2.37)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.71)", ge=0, le=1
    )


@pytree_dataclass
class KanayamaFOGains:
    kinematic: KanayamaGains = group(KanayamaGains, "Kanayama law (2.6)")
    observer: _fo.FOParams = group(_fo.FOParams, "fault observer FO (2.35)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.25)", ge=0, le=1
    )


@pytree_dataclass
class KanayamaIFOGains:
    kinematic: KanayamaGains = group(KanayamaGains, "Kanayama law (2.6)")
    observer: _ifo.IFOParams = group(_ifo.IFOParams, "improved fault observer IFO (2.37)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.71)", ge=0, le=1
    )


_observer_pi_scheme(
    "kanayama_fo",
    _fo,
    KanayamaFOGains,
    "kinematic",
    "Kanayama (3.25) compensated by the FO (2.35) estimate, on the kinematic plant",
)
_observer_pi_scheme(
    "kanayama_ifo",
    _ifo,
    KanayamaIFOGains,
    "kinematic",
    "Kanayama (3.71) compensated by the IFO (2.37)-(2.39) estimate, on the kinematic plant",
)
_observer_pi_scheme(
    "kanayama_pi_fo",
    _fo,
    KanayamaPIFOGains,
    "velocity",
    "Kanayama (2.6) + PI on (2.30), with the fault observer FO (2.35) on the commanded velocities",
)
_observer_pi_scheme(
    "kanayama_pi_ifo",
    _ifo,
    KanayamaPIIFOGains,
    "velocity",
    "Kanayama (3.71) compensated by the IFO (2.37)-(2.39) estimate, PI inner loop on (2.30)",
)
