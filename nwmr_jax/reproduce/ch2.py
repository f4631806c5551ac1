"""`nwmr reproduce ch2`: section 2.3, the fault observers FO / IFO and the ESO.

Runs `configs/ch2_fo.toml` (FO, zeta(0) = -p(z(0))), `ch2_fo_naive.toml` (FO, zeta(0) = 0),
`ch2_ifo.toml` (IFO compensating (3.71)) on chapter 3.1's fault, and `ch2_eso.toml` (ESO in
the SMC inner loop under (3.78)), then writes

- `fig2_3_fo.png`, `fig2_4_ifo.png`: Delta_v, Delta_omega and their FO / IFO estimates;
- `fig2_5_eso_disturbance.png`, `fig2_6_eso_velocity.png`: D and v, omega with the ESO's;
- `ch2_observers.csv`: per observer and estimated signal, the peak error in the first second,
  the RMS error after `metrics.est_settle` and, for faults, the detection delay. The errors
  are against `truth` (for dv, dw the fault alone, what the metrics use); for dv, dw also
  against what a fault observer fed the commands estimates, the fault plus the inner loop's
  error v_c - v_real (`*_vs_lumped`, from the recording at its resolution).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..results import save_figure, write_csv
from . import check
from .common import estimate_figure, run_config

CH2_RUNS = (  # label, config, the estimates of that observer
    ("FO", "ch2_fo", ("dv", "dw")),
    ("FO naive init", "ch2_fo_naive", ("dv", "dw")),
    ("IFO", "ch2_ifo", ("dv", "dw")),
    ("ESO", "ch2_eso", ("v", "w", "Dv", "Dw")),
)


def run(out: Path, horizon: float | None = None, plot: bool = True) -> list[Path]:
    """Run the four chapter-2 configs and write the figures and `ch2_observers.csv`."""
    # deferred: jax (the reproduce targets import no jax at the top)
    from .. import metrics as met

    check("ch2", horizon)
    rows, runs = [], {}
    for label, stem, names in CH2_RUNS:
        cfg, spec, metrics, traj = run_config(stem, horizon)
        runs[label] = traj
        for n in names:
            row = {
                "observer": label,
                "config": f"configs/{stem}.toml",
                "scheme": spec.scheme,
                "signal": n,
                "peak_error_first_s": metrics[f"{n}_est_peak"],
                "rms_error_after_settle": metrics[f"{n}_est_rms"],
                "t_settle_s": cfg.scenario.metrics.est_settle,
            }
            row["truth"] = "fault alone" if n in met.FAULT_ESTIMATES else "simulator truth"
            if n in met.FAULT_ESTIMATES:
                row["detection_delay_s"] = metrics[f"{n}_delay"]
                row["detect_threshold"] = cfg.scenario.metrics.detect_threshold
                row.update(_vs_lumped(traj, n, cfg.scenario.metrics))
            rows.append(row)
    figures = (
        ("FO", ("dv", "dw"), "fig2_3_fo.png", "Fig. 2.3: fault estimation, FO"),
        ("IFO", ("dv", "dw"), "fig2_4_ifo.png", "Fig. 2.4: fault estimation, IFO"),
        (
            "ESO",
            ("Dv", "Dw"),
            "fig2_5_eso_disturbance.png",
            "Fig. 2.5: disturbances from the ESO, (3.78)",
        ),
        ("ESO", ("v", "w"), "fig2_6_eso_velocity.png", "Fig. 2.6: ESO velocities"),
    )
    written = [
        save_figure(estimate_figure(runs[label], names, title), out / name)
        for label, names, name, title in (figures if plot else ())
    ]
    written.append(write_csv(pd.DataFrame(rows), out / "ch2_observers.csv"))
    return written


def _vs_lumped(traj: pd.DataFrame, n: str, mp) -> dict[str, float]:
    """Peak error for t < est_peak_window and RMS error for t >= est_settle of the estimate
    `n` against the lumped truth `<n>_lumped_true` (the command minus the realised velocity)."""
    e = (traj[f"{n}_hat"] - traj[f"{n}_lumped_true"]).abs().to_numpy()
    t = traj.t.to_numpy()
    early, late = t < float(mp.est_peak_window), t >= float(mp.est_settle)
    return {
        "peak_error_first_s_vs_lumped": float(e[early].max()) if early.any() else float("nan"),
        "rms_error_after_settle_vs_lumped": (
            float(np.sqrt(np.mean(e[late] ** 2))) if late.any() else float("nan")
        ),
    }
