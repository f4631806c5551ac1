"""The named closed-loop architectures: each is an (init, step) pair built from its parts.

A scheme's controller sees only its gains, the *nominal* model, the command limits, the
measurement and the reference; never the true plant, the faults or the disturbances.

    init(gains, model, limits, meas, ref, dt) -> cstate
    step(gains, model, limits, cstate, meas, ref, t, dt) -> (cstate, Command, estimates)

`estimates` maps names such as "dv" to the controller's estimate of that quantity; the
simulator records each as `<name>_hat` beside its truth `<name>_true`. Adding a controller is
adding a module and one `register(Scheme(...))`, here or in a module of this package (every
module here is imported, and so registered, with the package); `sim.py` does not change.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from jax import Array

from ..barrier import materialize
from ..controllers.kinematic import KanayamaGains, kanayama
from ..controllers.pid import PIGains, PIState, pi_init, pi_step
from ..params import group, pytree_dataclass
from ..robot import tracking_error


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
# scheme name -> checks of a scenario's numbers the scheme needs, each returning an error text
# (naming the key and the allowed range) or None; `config` runs them on every config
CHECKS: dict[str, list[Callable[[Any], str | None]]] = {}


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
    v_c, w_c = materialize(_kinematic_command(gains.kinematic, limits, meas, ref), t)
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


# =========================================================================================
# Observer-based schemes (issue 3): the fault observers FO (2.35) / IFO (2.37) in the outer
# loop, optionally compensating (3.25)/(3.71), and the PI-surface SMC + ESO inner loop (3.54).
# The observers see the tracking error, the reference and the *commanded* velocities only.
# =========================================================================================

import jax  # noqa: E402

from ..controllers.pi_smc import PISMCGains, PISMCState, pi_smc_init, pi_smc_step  # noqa: E402
from ..observers import eso as _eso  # noqa: E402
from ..observers import fo as _fo  # noqa: E402
from ..observers import ifo as _ifo  # noqa: E402
from ..params import leaf  # noqa: E402
from ..robot import error_dynamics  # noqa: E402


def _error_meas(meas, ref) -> _fo.ErrorMeas:
    x_e, y_e, th_e = tracking_error(meas.x, meas.y, meas.theta, ref.x, ref.y, ref.theta)
    return _fo.ErrorMeas(x_e, y_e, th_e, ref.v, ref.w)


def _compensated_command(g: KanayamaGains, limits, em: _fo.ErrorMeas, c, f_v, f_w):
    """(3.25)/(3.71): v_c = v_d cos(theta_e) + k_x x_e + c Delta_v_hat, likewise omega_c."""
    v0, w0 = kanayama(g, em.x_e, em.y_e, em.theta_e, em.v_d, em.w_d)
    return limits.clip(v0 + c * f_v, w0 + c * f_w)


class ObserverPIState(NamedTuple):
    pi: PIState
    obs: Any


def _observer_pi_scheme(name: str, obs, gains_cls: type, plant: str, doc: str) -> Scheme:
    """Kanayama (+ compensation) outer loop with fault observer `obs`; a PI inner loop on the
    velocity plant, none on the kinematic plant (there the command is the drive velocity)."""
    inner = plant == "velocity"

    def init(gains, model, limits, meas, ref, dt):
        pi = pi_init(0.0 * meas.v) if inner else ()
        return ObserverPIState(pi, obs.init(gains.observer, _error_meas(meas, ref)))

    def step(gains, model, limits, cstate, meas, ref, t, dt):
        em = _error_meas(meas, ref)
        f_v, f_w = obs.estimate(gains.observer, cstate.obs, em, dt)
        v_c, w_c = materialize(
            _compensated_command(gains.kinematic, limits, em, gains.compensate, f_v, f_w), t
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
        _ifo.init(gains.observer, _error_meas(meas, ref)),
        _eso.init(gains.eso, vm),
    )


def _smc_eso_step(gains, model, limits, cstate, meas, ref, t, dt):
    em = _error_meas(meas, ref)
    f_v, f_w = _ifo.estimate(gains.observer, cstate.obs, em, dt)

    def command(x_e, y_e, th_e, v_d, w_d):
        e = _fo.ErrorMeas(x_e, y_e, th_e, v_d, w_d)
        return _compensated_command(gains.kinematic, limits, e, gains.compensate, f_v, f_w)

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


# --- schemes of later chapters: one module each in this package, registered on import ----
def _register_chapter_modules() -> None:
    import importlib
    import pkgutil

    for m in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if not m.name.startswith("_"):
            importlib.import_module(f"{__name__}.{m.name}")


_register_chapter_modules()
