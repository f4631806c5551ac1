"""`nwmr reproduce ch4`: section 4.3.2, GISMC against ASMC and SMC-IDO (Table 4.3).

Runs `configs/ch4.toml` (45 s, Stage I model error, Stage II slip and slip force from 15 s,
Stage III velocity faults from 25 s) for `gismc`, `asmc` and `smc_ido` at their default gains
(but the IDO alarm's threshold and arming time, `IDO_ALARM`) and writes

- `table4_3.csv`: per scheme and scored point, MSE, MAE, RMSE, IAE, ISE of the Euclidean
  tracking error beside the values printed in Table 4.3
  (`nwmr_jax/data/dissertation_tables.csv`), which does not say which point it scores: the
  `point` column says which this row compares, "axle centre" (the `pos_*` metrics: the pose
  against the reference, docs/equations.md §14) or "centre of mass" (the `com_*` metrics: the CoM
  against the reference's point d ahead, the point the schemes control, docs/equations.md §12), with
  each scheme's rank among the three at that point (`<I>_rank`, printed: `<I>_rank_printed`); and
  the CoM error's largest excess over the funnel (negative: inside it all along) for the
  prescribed-performance scheme;
- `fig4_3_errors.png`: x_e, y_e, theta_e of the three;
- `fig4_4_ido_gain.png`: the IDO's adaptive gain beta_hat (gismc, smc_ido);
- `fig4_5_ido_estimate.png`: the IDO's z3_hat in both CoM channels and its fault alarm F_D
  (the table's `alarm_delay_s`: from the Stage III fault to the first F_D = 1);
- `fig4_8_paths.png`: the paths against the reference.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .. import style
from ..results import save_figure as _save
from ..results import write_csv
from .ch3_2 import printed_tables
from .common import errors_figure, paths_figure, run_config

STEMS = ("ch4",)
# the fault alarm (4.22) tied to the scenario (docs/equations.md §10): 1.5 x the largest
# ||LPF(z3_hat)|| of Stage II (0.120 for gismc, measured), armed after the start-up transient
IDO_ALARM = {"ido": {"alarm_threshold": 0.18, "alarm_after": 2.0}}
SCHEMES = (("GISMC", "gismc"), ("ASMC", "asmc"), ("SMC-IDO", "smc_ido"))
INDICES = ("MSE", "MAE", "RMSE", "IAE", "ISE")
# the points Table 4.3 may score (it does not say): metric prefix of each
POINTS = (("axle centre", "pos"), ("centre of mass", "com"))


def ranks(table: pd.DataFrame) -> pd.DataFrame:
    """Add each scheme's rank (1 = smallest) per point and index, ours and printed."""
    out = table.copy()
    for i in INDICES:
        out[f"{i}_rank"] = out.groupby("point")[i].rank(method="min")
        out[f"{i}_rank_printed"] = out.groupby("point")[f"{i}_printed"].rank(method="min")
    return out


def funnel_excess(cfg, traj: pd.DataFrame) -> float:
    """max over t and both CoM channels of |e_c| - rho(t) (< 0: inside the funnel)."""
    # deferred: jax (the reproduce targets import no jax at the top)
    from ..controllers.ppc import funnel

    d = float(cfg.scenario.model.d)
    ex = traj.x + d * np.cos(traj.theta) - traj.x_ref - d * np.cos(traj.theta_ref)
    ey = traj.y + d * np.sin(traj.theta) - traj.y_ref - d * np.sin(traj.theta_ref)
    rho = np.asarray(funnel(cfg.scenario.gains.ppc, np.asarray(traj.t)))[0]
    return float(np.max(np.maximum(np.abs(ex), np.abs(ey)) - rho))


def _alarm_delay(cfg, traj: pd.DataFrame) -> float:
    """First F_D = 1 at or after the fault onset, minus the onset (inf: never raised), at the
    recording's resolution (`sim.record_every` steps); an alarm before the onset counts as a
    false alarm and gives -inf."""
    onset = min(float(f.t_on) for f in cfg.scenario.faults)
    up = np.asarray(traj.t[traj.ido_alarm_hat > 0.5])
    if up.size and up[0] < onset:
        return float("-inf")
    return float(up[0] - onset) if up.size else float("inf")


def run(out: Path, horizon: float | None = None, plot: bool = True) -> list[Path]:
    out = Path(out)
    printed = printed_tables()
    printed = printed[printed.table == "4.3"]
    rows, traj = [], {}
    for label, scheme in SCHEMES:
        cfg, spec, m, tr = run_config(
            STEMS[0], horizon, scheme, None if scheme == "asmc" else IDO_ALARM
        )
        traj[scheme] = tr
        ref = printed[printed.scheme == label]
        excess = funnel_excess(cfg, tr) if scheme == "gismc" else float("nan")
        delay = _alarm_delay(cfg, tr) if "ido_alarm_hat" in tr else float("nan")
        for point, prefix in POINTS:
            row = {"scheme": label, "key": scheme, "signal": "euclidean", "point": point}
            row.update(metric_prefix=prefix, horizon_s=spec.horizon)
            for i in INDICES:
                row[i] = m[f"{prefix}_{i.lower()}"]
                row[f"{i}_printed"] = float(ref[i].iloc[0]) if len(ref) else float("nan")
            row["max_after_settle"] = m[f"{prefix}_max"]
            row["funnel_excess_m"] = excess
            row["alarm_delay_s"] = delay
            row["diverged"] = bool(m["diverged"])
            rows.append(row)
    runs = {s: traj[s] for _, s in SCHEMES}
    onset = min((float(f.t_on) for f in cfg.scenario.faults), default=None)
    written = [write_csv(ranks(pd.DataFrame(rows)), out / "table4_3.csv")]
    if not plot:
        return written
    return written + [
        _save(errors_figure(runs, "Fig. 4.3: tracking errors", onset), out / "fig4_3_errors.png"),
        _save(_ido_gain_figure(traj), out / "fig4_4_ido_gain.png"),
        _save(_ido_estimate_figure(traj["gismc"]), out / "fig4_5_ido_estimate.png"),
        _save(paths_figure(runs, "Fig. 4.8: paths"), out / "fig4_8_paths.png"),
    ]


def _ido_gain_figure(traj):
    order = [s for _, s in SCHEMES]  # each scheme's colour in every figure of the target
    with style.context():
        fig, ax = style.figure(1, 1, width=8, height=3.5)
        a = ax[0, 0]
        for s in ("gismc", "smc_ido"):
            a.plot(traj[s].t, traj[s].ido_beta_hat, color=style.color(order.index(s)), label=s)
        a.set(
            xlabel="t [s]", ylabel=r"$\hat\beta_{IDO}$", title="Fig. 4.4: adaptive gain of the IDO"
        )
        a.legend(loc="best")
    return fig


def _ido_estimate_figure(tr: pd.DataFrame):
    c = style.color([s for _, s in SCHEMES].index("gismc"))
    with style.context():
        fig, ax = style.figure(3, 1, width=8, height=7)
        ax[0, 0].plot(tr.t, tr.z3a_hat, color=c, lw=1.1)
        ax[0, 0].set(ylabel=r"$\hat z_{3,x}$ [m/s$^2$]")
        ax[1, 0].plot(tr.t, tr.z3b_hat, color=c, lw=1.1)
        ax[1, 0].set(ylabel=r"$\hat z_{3,y}$ [m/s$^2$]")
        ax[2, 0].step(tr.t, tr.ido_alarm_hat, color="k", lw=1.2, where="post")
        ax[2, 0].set(ylabel="alarm $F_D$ (4.22)", xlabel="t [s]")
        for a in ax[1:, 0]:
            a.sharex(ax[0, 0])
        fig.suptitle("Fig. 4.5: lumped disturbance (faults, slip, model error) from the IDO, gismc")
    return fig
