"""`nwmr reproduce ch3_3`: section 3.3.3, FB-IFO-SMC-ESO against its two baselines.

Runs `configs/ch3_3_case1.toml` (circle, disturbance (3.78), no fault) and
`configs/ch3_3_case2.toml` (figure-eight, (3.79): the disturbance and the fault
Delta_v = 0.3 v sin t, Delta_omega = 0.2 omega) for

- `fuzzy_ifo_smc_eso`: the proposed (Mamdani-scheduled gains, IFO compensation, SMC-ESO);
- `kanayama_smc_eso`: the same loop with fixed gains (no fuzzy scheduling);
- `kanayama_pi`: fixed gains, no observer, PI inner loop;

each at its default gains, and writes
- `ch3_3_metrics.csv`: per case and scheme, MSE, MAE, RMSE, IAE, ISE and the max after
  `metrics.t_settle` of the Euclidean position error and of theta_e, and the control effort;
- `fig3_19_case1_errors.png`, `fig3_24_case2_errors.png`: x_e, y_e, theta_e of the three;
- `fig3_22_case1_paths.png`, `fig3_26_case2_paths.png`: the paths against the reference;
- `fig3_21_eso_disturbance.png` (case 1, the proposed), `fig3_23_ifo_faults.png` (case 2).

The summary prints no table for section 3.3, so there are no printed values to put beside these.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .common import errors_figure, estimate_figure, paths_figure, run_config

STEMS = ("ch3_3_case1", "ch3_3_case2")
SCHEMES = ("fuzzy_ifo_smc_eso", "kanayama_smc_eso", "kanayama_pi")
CASES = (("case 1", "ch3_3_case1"), ("case 2", "ch3_3_case2"))
METRICS = ("mse", "mae", "rmse", "iae", "ise", "max")


def run(out: Path, horizon: float | None = None) -> list[Path]:
    from ..results import write_csv

    rows, traj, onset = [], {}, {}
    for case, stem in CASES:
        for scheme in SCHEMES:
            cfg, spec, m, tr = run_config(stem, horizon, scheme)
            traj[case, scheme] = tr
            onset[case] = min((float(f.t_on) for f in cfg.scenario.faults), default=None)
            row = {"case": case, "config": f"configs/{stem}.toml", "scheme": scheme}
            for sig in ("pos", "theta_e"):
                row.update({f"{sig}_{k}": m[f"{sig}_{k}"] for k in METRICS})
            row["effort"] = m["effort"]
            row["diverged"] = bool(m["diverged"])
            rows.append(row)
    written = [write_csv(pd.DataFrame(rows), out / "ch3_3_metrics.csv")]
    for case, fig_e, fig_p in (
        ("case 1", "fig3_19_case1_errors.png", "fig3_22_case1_paths.png"),
        ("case 2", "fig3_24_case2_errors.png", "fig3_26_case2_paths.png"),
    ):
        runs = {s: traj[case, s] for s in SCHEMES}
        title = f"Section 3.3.3 {case}: tracking errors"
        written.append(errors_figure(runs, out / fig_e, title, onset[case]))
        written.append(paths_figure(runs, out / fig_p, f"Section 3.3.3 {case}: paths"))
    written.append(
        estimate_figure(
            traj["case 1", SCHEMES[0]],
            ("Dv", "Dw"),
            out / "fig3_21_eso_disturbance.png",
            "Fig. 3.21: disturbance (3.78) and its ESO estimate (FB-IFO-SMC-ESO)",
        )
    )
    written.append(
        estimate_figure(
            traj["case 2", SCHEMES[0]],
            ("dv", "dw"),
            out / "fig3_23_ifo_faults.png",
            "Fig. 3.23: fault (3.79) and its IFO estimate (FB-IFO-SMC-ESO)",
        )
    )
    return written
