"""Chapter 2 (and section 3.1's observer variants): Kanayama's law (2.6), with a PI velocity
loop on (2.30), and with the fault observers FO (2.35) / IFO (2.37) in the outer loop,
optionally compensating (3.25)/(3.71). The observers see the tracking error, the reference and
the *commanded* velocities only."""

from __future__ import annotations

from ..controllers.kinematic import KanayamaGains
from ..controllers.pid import PI, PIGains
from ..observers import fo as _fo
from ..observers import ifo as _ifo
from ..params import group, leaf, pytree_dataclass
from . import register
from .cascade import cascade
from .common import KANAYAMA

# --- kanayama: Kanayama (2.6) on the kinematic plant -------------------------------------

register(
    cascade(
        KANAYAMA,
        plant="kinematic",
        name="kanayama",
        gains=KanayamaGains,
        outer_key=None,
        doc="Kanayama law (2.6) on the kinematic plant (velocities applied directly)",
    )
)


# --- kanayama_pi: Kanayama (2.6) outer loop, PI velocity inner loop ----------------------


@pytree_dataclass
class KanayamaPIGains:
    kinematic: KanayamaGains = group(KanayamaGains, "outer loop: Kanayama law (2.6)")
    inner: PIGains = group(PIGains, "inner loop: PI on the velocity errors")


register(
    cascade(
        KANAYAMA,
        PI,
        name="kanayama_pi",
        gains=KanayamaPIGains,
        doc="Kanayama law (2.6) outer loop, PI velocity inner loop, on the velocity dynamics "
        "(2.30)",
    )
)


# --- the fault observers FO / IFO in the outer loop, with or without the PI inner loop ------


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


for _name, _obs, _gains, _plant, _doc in (
    (
        "kanayama_fo",
        _fo.FO,
        KanayamaFOGains,
        "kinematic",
        "Kanayama (3.25) compensated by the FO (2.35) estimate, on the kinematic plant",
    ),
    (
        "kanayama_ifo",
        _ifo.IFO,
        KanayamaIFOGains,
        "kinematic",
        "Kanayama (3.71) compensated by the IFO (2.37)-(2.39) estimate, on the kinematic plant",
    ),
    (
        "kanayama_pi_fo",
        _fo.FO,
        KanayamaPIFOGains,
        "velocity",
        "Kanayama (2.6) + PI on (2.30), with the fault observer FO (2.35) on the commanded "
        "velocities",
    ),
    (
        "kanayama_pi_ifo",
        _ifo.IFO,
        KanayamaPIIFOGains,
        "velocity",
        "Kanayama (3.71) compensated by the IFO (2.37)-(2.39) estimate, PI inner loop on (2.30)",
    ),
):
    # a PI inner loop on the velocity plant, none on the kinematic plant (there the command
    # is the drive velocity)
    register(
        cascade(
            KANAYAMA,
            PI if _plant == "velocity" else None,
            {"observer": _obs},
            plant=_plant,
            name=_name,
            gains=_gains,
            doc=_doc,
        )
    )
