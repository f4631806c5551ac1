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

import math
from pathlib import Path

import pandas as pd

from .. import style
from ..results import save_figure, write_csv
from ..stats import wilson
from .common import errors_figure, estimate_figure, paths_figure, run_config

STEMS = ("ch3_3_case1", "ch3_3_case2")
SCHEMES = ("fuzzy_ifo_smc_eso", "kanayama_smc_eso", "kanayama_pi")
CASES = (("case 1", "ch3_3_case1"), ("case 2", "ch3_3_case2"))
METRICS = ("mse", "mae", "rmse", "iae", "ise", "max")


def run(out: Path, horizon: float | None = None, plot: bool = True) -> list[Path]:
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
    if not plot:
        return written
    for case, fig_e, fig_p in (
        ("case 1", "fig3_19_case1_errors.png", "fig3_22_case1_paths.png"),
        ("case 2", "fig3_24_case2_errors.png", "fig3_26_case2_paths.png"),
    ):
        runs = {s: traj[case, s] for s in SCHEMES}
        title = f"Section 3.3.3 {case}: tracking errors"
        written.append(save_figure(errors_figure(runs, title, onset[case]), out / fig_e))
        fig = paths_figure(runs, f"Section 3.3.3 {case}: paths")
        written.append(save_figure(fig, out / fig_p))
    for case, names, name, title in (
        ("case 1", ("Dv", "Dw"), "fig3_21_eso_disturbance.png",
         "Fig. 3.21: disturbance (3.78) and its ESO estimate (FB-IFO-SMC-ESO)"),
        ("case 2", ("dv", "dw"), "fig3_23_ifo_faults.png",
         "Fig. 3.23: fault (3.79) and its IFO estimate (FB-IFO-SMC-ESO)"),
    ):  # fmt: skip
        fig = estimate_figure(traj[case, SCHEMES[0]], names, title)
        written.append(save_figure(fig, out / name))
    return written


# --- the initial-offset sweep (sweeps/ch3_3_initial_offset.toml) ---------------------------

OFFSET_PAIR = ("fuzzy_ifo_smc_eso", "kanayama_smc_eso")


def offset_angle_table(
    draws: pd.DataFrame, metric: str = "pos_iae", pair=OFFSET_PAIR, level: float = 0.95
) -> pd.DataFrame:
    """Per direction of the initial offset (`initial.offset_angle`, from the reference's
    heading) and over all sizes, the paired difference of `metric` (the first scheme of
    `pair` minus the second, same draw) and the first scheme's win rate (share of draws
    where its `metric` is smaller), with a Wilson interval; one row per angle, then one row
    "all" (angle NaN). Diverged draws count as losses of the scheme that diverged and are
    left out of the mean difference."""
    a, b = (draws[draws.scheme == s].set_index("draw").sort_index() for s in pair)
    if not a.index.equals(b.index):
        raise ValueError(f"{pair}: the two schemes do not share the same draws")
    angle = a["initial.offset_angle"]
    ok = ~(a.diverged | b.diverged)
    diff = (a[metric] - b[metric]).where(ok)
    wins = (a[metric] < b[metric]) & ~a.diverged | (b.diverged & ~a.diverged)
    rows = []
    groups = [(float(v), angle == v) for v in sorted(angle.unique())] + [
        (float("nan"), angle == angle)
    ]
    for value, sel in groups:
        k, n = int(wins[sel].sum()), int(sel.sum())
        lo, hi = wilson(k, n, level)
        d = diff[sel].dropna()
        rows.append(
            {
                "offset_angle_rad": value,
                "offset_angle_deg": float("nan")
                if value != value
                else round(math.degrees(value), 2),
                "n": n,
                "n_diverged": int((~ok[sel]).sum()),
                f"mean_{metric}_{pair[1]}": float(b[metric][sel].mean()),
                f"mean_diff_{metric}": float(d.mean()),
                f"median_diff_{metric}": float(d.median()),
                f"rel_diff_{metric}": float(d.mean() / b[metric][sel][ok[sel]].mean()),
                "win_rate": k / n if n else float("nan"),
                "win_rate_lo": lo,
                "win_rate_hi": hi,
            }
        )
    return pd.DataFrame(rows)


def offset_angle_figure(table: pd.DataFrame, metric: str = "pos_iae", pair=OFFSET_PAIR):
    """Two panels against the offset direction: the mean paired difference of `metric`
    (first minus second scheme of `pair`, < 0: the first is better) and the first scheme's
    win rate with its Wilson interval. Returns the matplotlib Figure (not saved)."""
    # deferred: jax (the reproduce targets import no jax at the top)
    from .. import metrics as met
    from ..study import with_unit

    t = table[table.offset_angle_rad.notna()]
    deg = t.offset_angle_deg.to_numpy()
    c = style.color(SCHEMES.index(pair[0]))  # the scheme's colour in every ch3_3 figure
    with style.context():
        fig, ax = style.figure(2, 1, width=7, height=6)
        a, b = ax[0, 0], ax[1, 0]
        b.sharex(a)
        a.axhline(0.0, color="k", lw=0.8)
        a.plot(deg, t[f"mean_diff_{metric}"], "o-", color=c, lw=1.2, label="mean")
        a.plot(deg, t[f"median_diff_{metric}"], "s--", color=style.REFERENCE, lw=1.0,
               label="median")  # fmt: skip
        unit = met.unit(metric)
        a.set(ylabel=with_unit(f"{metric}: {pair[0]}\nminus {pair[1]}", unit))
        a.legend(loc="best")
        b.axhline(0.5, color="k", lw=0.8)
        err = [t.win_rate - t.win_rate_lo, t.win_rate_hi - t.win_rate]
        b.errorbar(deg, t.win_rate, yerr=err, fmt="o-", color=c, lw=1.2, capsize=3)
        b.set(
            ylabel=f"win rate of {pair[0]}",
            xlabel="direction of the initial offset from the reference heading [deg]",
            ylim=(-0.02, 1.02),
            xticks=deg,
        )
        fig.suptitle("Section 3.3: fuzzy scheduling vs fixed gains by initial offset direction")
    return fig
