"""Chapter 3.2: dual-observer-aided sliding mode control (DOA-SMC) and its two baselines.

All three run on the `torque` plant (3.15) (model kind "torque"): the inputs are the wheel
torques, the pose is the wheel-axle centre. What distinguishes them:

- `doa_smc`: the extended HiGO (3.16) (docs/equations.md §5, `observers/higo.py`) estimates (v,
  omega) and D from the measured pose; the fault observer FO (2.35) (`observers/fo.py`) estimates
  (Delta_v, Delta_omega) from the tracking error and the commanded velocities, and its estimate
  compensates the kinematic law (3.25); the adaptive SMC (docs/equations.md §7,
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

from ..controllers.adaptive_smc import (
    ADAPTIVE_SMC,
    FIXED_SMC,
    AdaptiveSMCGains,
    FixedSMCGains,
)
from ..controllers.kinematic import KanayamaGains
from ..observers import fo as _fo
from ..observers import higo as _higo
from ..params import group, leaf, pytree_dataclass
from . import register
from .cascade import cascade
from .common import KANAYAMA, kanayama_law


@pytree_dataclass
class DOASMCGains:
    kinematic: KanayamaGains = group(KanayamaGains, "kinematic law (3.25)")
    higo: _higo.HiGOParams = group(_higo.HiGOParams, "extended high-gain observer (3.16)")
    observer: _fo.FOParams = group(_fo.FOParams, "fault observer FO (2.35)")
    compensate: float = leaf(
        1.0, "weight c of the fault compensation v_c + c Delta_hat (3.25)", ge=0, le=1
    )
    smc: AdaptiveSMCGains = group(AdaptiveSMCGains, "adaptive SMC (docs/equations.md §7)")


@pytree_dataclass
class HiGOSMCGains:
    kinematic: KanayamaGains = group(KanayamaGains, "kinematic law (2.6)")
    higo: _higo.HiGOParams = group(_higo.HiGOParams, "extended high-gain observer (3.16)")
    smc: AdaptiveSMCGains = group(AdaptiveSMCGains, "adaptive SMC (docs/equations.md §7)")


@pytree_dataclass
class BSMCGains:
    kinematic: KanayamaGains = group(KanayamaGains, "kinematic law (2.6)")
    smc: FixedSMCGains = group(FixedSMCGains, "SMC with a fixed switching gain")


_ESTIMATED = kanayama_law("estimated")  # rates along the HiGO's velocity estimate

register(
    cascade(
        _ESTIMATED,
        ADAPTIVE_SMC,
        {"higo": _higo.HIGO, "observer": _fo.FO},
        plant="torque",
        name="doa_smc",
        gains=DOASMCGains,
        inner_key="smc",
        doc="DOA-SMC (3.2): HiGO (3.16) velocities and D, FO (2.35) compensating (3.25), "
        "adaptive SMC",
    )
)
register(
    cascade(
        _ESTIMATED,
        ADAPTIVE_SMC,
        {"higo": _higo.HIGO},
        plant="torque",
        name="higo_smc",
        gains=HiGOSMCGains,
        inner_key="smc",
        doc="HiGO-SMC (3.2): HiGO (3.16) velocities and D, adaptive SMC, no fault observer",
    )
)
register(
    cascade(
        KANAYAMA,
        FIXED_SMC,
        plant="torque",
        name="b_smc",
        gains=BSMCGains,
        inner_key="smc",
        doc="B-SMC (3.2): Kanayama (2.6), SMC on the measured velocities with a fixed switching "
        "gain",
    )
)
