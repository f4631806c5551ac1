"""`nwmr reproduce ch3_1`: section 3.1.3, MFC-iPID with a fault observer against its baselines.

Runs `configs/ch3_1_case1.toml` (figure-eight, no fault, nominal plant) and
`configs/ch3_1_case2.toml` (chapter 3.1's fault from t = 8 s, Delta_v = 0.25 v sin t,
Delta_omega = 0.3 omega, 10 % mass and inertia error) for

- `mfc_ipid`: the proposed (offset-point law, IFO compensation (3.71), iPID (3.10));
- `offset_ipid`: the same without the fault observer;
- `offset_pid`: the same outer law, no observer, conventional PID inner loop;

each at its default gains (one compilation per scheme: case 1 carries a zero fault window so
that both cases have the same structure), and writes

- `ch3_1_metrics.csv`: per case and scheme, MSE, MAE, RMSE, IAE, ISE and the max after
  `metrics.t_settle` of the Euclidean position error and of theta_e, the control effort, and
  for the schemes with a fault observer the detection delays of Delta_v and Delta_omega
  (first |estimate| > `metrics.detect_threshold` after the onset; empty where the case has no
  fault or the scheme no observer, inf where never detected);
- `fig3_4_case1_errors.png`, `fig3_6_case2_errors.png`: x_e, y_e, theta_e of the three;
- `fig3_5_case1_paths.png`, `fig3_9_case2_paths.png`: the paths against the reference;
- `fig3_8_fault_estimates.png`: Delta_v, Delta_omega and the IFO's estimates (case 2).

Every file is written atomically.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pandas as pd

from ..results import save_figure, write_csv
from .common import errors_figure, estimate_figure, paths_figure, run_config

STEMS = ("ch3_1_case1", "ch3_1_case2")
SCHEMES = ("mfc_ipid", "offset_ipid", "offset_pid")
CASES = (("case 1", "ch3_1_case1"), ("case 2", "ch3_1_case2"))
METRICS = ("mse", "mae", "rmse", "iae", "ise", "max")


def has_fault(scenario) -> bool:
    """Whether any fault window of `scenario` changes anything (not only its timing)."""
    # deferred: jax (the reproduce targets import no jax at the top)
    from ..faults import FaultWindow

    timing = dict(t_on=0.0, t_off=math.inf, v_freq=0.0, v_phase=0.0, w_freq=0.0, w_phase=0.0)
    return any(dataclasses.replace(f, **timing) != FaultWindow() for f in scenario.faults)


def metrics_row(case: str, stem: str, scheme: str, cfg, m: dict) -> dict:
    """One row of `ch3_1_metrics.csv` from a run's metrics."""
    row = {"case": case, "config": f"configs/{stem}.toml", "scheme": scheme}
    for sig in ("pos", "theta_e"):
        row.update({f"{sig}_{k}": m[f"{sig}_{k}"] for k in METRICS})
    row["effort"] = m["effort"]
    row["diverged"] = bool(m["diverged"])
    fault = has_fault(cfg.scenario)
    for n in ("dv", "dw"):
        key = f"{n}_delay"
        row[f"{key}_s"] = m[key] if fault and key in m else math.nan
    row["detect_threshold"] = cfg.scenario.metrics.detect_threshold
    return row


def run(out: Path, horizon: float | None = None, plot: bool = True) -> list[Path]:
    rows, traj, onset = [], {}, {}
    for case, stem in CASES:
        for scheme in SCHEMES:
            cfg, spec, m, tr = run_config(stem, horizon, scheme)
            traj[case, scheme] = tr
            rows.append(metrics_row(case, stem, scheme, cfg, m))
            faults = cfg.scenario.faults if has_fault(cfg.scenario) else ()
            onset[case] = min((f.t_on for f in faults), default=None)
    written = [write_csv(pd.DataFrame(rows), out / "ch3_1_metrics.csv")]
    if not plot:
        return written
    for case, fig_e, fig_p, n_e, n_p in (
        ("case 1", "fig3_4_case1_errors.png", "fig3_5_case1_paths.png", "3.4", "3.5"),
        ("case 2", "fig3_6_case2_errors.png", "fig3_9_case2_paths.png", "3.6", "3.9"),
    ):
        runs = {s: traj[case, s] for s in SCHEMES}
        title = f"Fig. {n_e}: section 3.1.3 {case}, tracking errors"
        written.append(save_figure(errors_figure(runs, title, onset[case]), out / fig_e))
        title = f"Fig. {n_p}: section 3.1.3 {case}, paths"
        written.append(save_figure(paths_figure(runs, title), out / fig_p))
    fig = estimate_figure(
        traj["case 2", SCHEMES[0]],
        ("dv", "dw"),
        "Fig. 3.8: faults of case 2 and their IFO estimates (MFC-iPID)",
    )
    written.append(save_figure(fig, out / "fig3_8_fault_estimates.png"))
    return written
