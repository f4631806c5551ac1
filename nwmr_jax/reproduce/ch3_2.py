"""`nwmr reproduce ch3_2`: section 3.2.3, DOA-SMC against B-SMC and HiGO-SMC.

Runs two readings of the scenario, `configs/ch3_2.toml` ("base", 1.12 m and 1 rad off) and
`configs/ch3_2_far.toml` ("far", the offset scaled 3x, which the peak errors the printed
numbers imply need), once per scheme (`doa_smc`, `b_smc`, `higo_smc`: the config's scheme key
is replaced, everything else is shared; one compilation per scheme) and writes

- `table3_5_3_6.csv`: per reading, scheme and signal ("direction" = theta_e, "euclidean" =
  ||(x_e, y_e)||, the metrics `theta_e_*` and `pos_*`) MSE, MAE, RMSE, IAE, ISE of this run,
  beside the values printed in Tables 3.5-3.6 (`nwmr_jax/data/dissertation_tables.csv`, the
  HiGO-SMC Euclidean row there repeats B-SMC's, probably a copy error of the original), with
  each scheme's rank and ratio to DOA-SMC, ours and printed (`orderings`);
- `fig3_11_tracking_errors.png` (base reading, as are the other figures): x_e, y_e, theta_e;
- `fig3_12_torques.png`: the wheel torques tau_R, tau_L;
- `fig3_13_velocities.png`: v_d - v, omega_d - omega (reference minus the drive's
  velocities), x, y and theta against the reference;
- `fig3_14_trajectories.png`: the paths against the figure-eight.

Fault and disturbance windows are shaded. Every file is written atomically; the horizon is
checked before anything runs. MSE = ISE / T and MAE = IAE / T with T the run's horizon, so a
shortened run's numbers are not comparable with the printed ones (T = 45 s, docs/equations.md §14).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from .. import style
from ..results import save_figure, write_csv
from . import check
from .common import run_config

# reading -> config: "base" starts 1.12 m / 1 rad off; "far" scales that 3x so that the start
# satisfies the peak error the printed numbers imply (ISE / IAE, `reproduce_printed`)
READINGS = (("base", "ch3_2"), ("far", "ch3_2_far"))
STEMS = tuple(stem for _, stem in READINGS)
SCHEMES = (("DOA-SMC", "doa_smc"), ("B-SMC", "b_smc"), ("HiGO-SMC", "higo_smc"))
SIGNALS = (("direction", "theta_e"), ("euclidean", "pos"))
STATS = ("MSE", "MAE", "RMSE", "IAE", "ISE")
TABLE = "3.5-3.6"
COLORS = style.scheme_colors(s for _, s in SCHEMES)


def printed_tables() -> pd.DataFrame:
    """The dissertation's Tables 3.5-3.6 and 4.3 as printed (package data)."""
    with resources.files("nwmr_jax").joinpath("data/dissertation_tables.csv").open() as fh:
        return pd.read_csv(fh)


def table_rows(
    label: str, scheme: str, metrics: dict, horizon: float, printed, reading: str = "base"
) -> list[dict]:
    """The rows of `table3_5_3_6.csv` for one scheme and reading."""
    rows = []
    for signal, name in SIGNALS:
        row = {"reading": reading, "config": f"configs/{dict(READINGS)[reading]}.toml"}
        row.update({"scheme": label, "scheme_id": scheme, "signal": signal, "metric": name})
        row["horizon_s"] = horizon
        for s in STATS:
            row[s] = metrics[f"{name}_{s.lower()}"]
        ref = printed[(printed.scheme == label) & (printed.signal == signal)]
        for s in STATS:
            row[f"{s}_printed"] = float(ref[s].iloc[0]) if len(ref) else float("nan")
        rows.append(row)
    return rows


def run(out: Path, horizon: float | None = None, plot: bool = True) -> list[Path]:
    """Run the three schemes on `configs/ch3_2.toml`; write the table and Figs 3.11-3.14."""
    check("ch3_2", horizon)
    out = Path(out)
    printed = printed_tables()
    printed = printed[printed.table == TABLE]
    rows, runs, cfg = [], {}, None
    for reading, stem in READINGS:
        for label, scheme in SCHEMES:
            c, spec, metrics, traj = run_config(stem, horizon, scheme)
            if reading == "base":  # the figures show the base reading
                cfg, runs[scheme] = c, (label, traj)
            rows += table_rows(label, scheme, metrics, spec.horizon, printed, reading)
    windows = _windows(cfg.scenario)
    written = [write_csv(orderings(pd.DataFrame(rows)), out / "table3_5_3_6.csv")]
    if not plot:
        return written
    return written + [
        save_figure(_errors_figure(runs, windows), out / "fig3_11_tracking_errors.png"),
        save_figure(_torque_figure(runs, windows), out / "fig3_12_torques.png"),
        save_figure(_velocity_figure(runs, windows), out / "fig3_13_velocities.png"),
        save_figure(_trajectory_figure(runs), out / "fig3_14_trajectories.png"),
    ]


def orderings(table: pd.DataFrame) -> pd.DataFrame:
    """Add, per reading, signal and index (MSE ... ISE), each scheme's rank (1 = smallest)
    and its ratio to DOA-SMC's value, for this run (`<S>_rank`, `<S>_vs_doa`) and for the
    printed table (`<S>_rank_printed`, `<S>_vs_doa_printed`)."""
    out = table.copy()
    keys = ["reading", "signal"]
    for s in STATS:
        for suffix in ("", "_printed"):
            col = f"{s}{suffix}"
            out[f"{s}_rank{suffix}"] = out.groupby(keys)[col].rank(method="min")
            doa = out[out.scheme == "DOA-SMC"].set_index(keys)[col]
            ref = out.set_index(keys).index.map(doa)
            out[f"{s}_vs_doa{suffix}"] = out[col].to_numpy() / np.asarray(ref, dtype=float)
    return out


def _windows(p) -> list[tuple[float, float, str]]:
    spans = [(float(f.t_on), float(f.t_off), style.FAULT) for f in p.faults]
    return spans + [(float(d.t_on), float(d.t_off), "#7f7f7f") for d in p.disturbances]


def _shade(a, windows, t_end: float) -> None:
    for t_on, t_off, color in windows:
        if t_on < t_end:
            a.axvspan(t_on, min(t_off, t_end), color=color, alpha=0.08, lw=0)


def _time_panels(runs, windows, title, panels):
    with style.context():
        fig, ax = style.figure(len(panels), 1, width=10, height=2.6 * len(panels))
        for a, (ylabel, value) in zip(ax[:, 0], panels, strict=True):
            t_end = 0.0
            for scheme, (label, traj) in runs.items():
                a.plot(traj.t, value(traj), color=COLORS[scheme], lw=1, label=label)
                t_end = max(t_end, float(traj.t.iloc[-1]))
            _shade(a, windows, t_end)
            a.set(xlabel="t [s]", ylabel=ylabel)
            a.legend(loc="best")
        fig.suptitle(title)
    return fig


def _errors_figure(runs, windows):
    return _time_panels(
        runs,
        windows,
        "Fig. 3.11: tracking errors (faults shaded orange, disturbance grey)",
        [
            ("$x_e$ [m]", lambda d: d.x_e),
            ("$y_e$ [m]", lambda d: d.y_e),
            (r"$\theta_e$ [rad]", lambda d: d.theta_e),
        ],
    )


def _torque_figure(runs, windows):
    return _time_panels(
        runs,
        windows,
        "Fig. 3.12: wheel torques",
        [(r"$\tau_R$ [N m]", lambda d: d.u1), (r"$\tau_L$ [N m]", lambda d: d.u2)],
    )


def _velocity_figure(runs, windows):
    with style.context():
        fig, ax = style.figure(2, 2, width=12, height=7)
        panels = [
            (ax[0, 0], "$v_d - v$ [m/s]", lambda d: d.v_ref - d.v),
            (ax[0, 1], r"$\omega_d - \omega$ [rad/s]", lambda d: d.omega_ref - d.omega),
            (ax[1, 1], r"$\theta$ [rad]", lambda d: d.theta),
        ]
        for a, ylabel, value in panels:
            for scheme, (label, traj) in runs.items():
                a.plot(traj.t, value(traj), color=COLORS[scheme], lw=1, label=label)
            a.set(xlabel="t [s]", ylabel=ylabel)
        traj = next(iter(runs.values()))[1]
        ax[1, 1].plot(traj.t, np.unwrap(traj.theta_ref), "k--", lw=1, label="reference")
        a = ax[1, 0]
        a.plot(traj.t, traj.x_ref, "k--", lw=1, label="$x_d$, $y_d$")
        a.plot(traj.t, traj.y_ref, "k--", lw=1)
        for scheme, (label, tr) in runs.items():
            a.plot(tr.t, tr.x, color=COLORS[scheme], lw=1, label=label)
            a.plot(tr.t, tr.y, color=COLORS[scheme], lw=1, ls=":")
        a.set(xlabel="t [s]", ylabel="x (solid), y (dotted) [m]")
        t_end = float(traj.t.iloc[-1])
        for a in ax.flat:
            _shade(a, windows, t_end)
            a.legend(loc="best")
        fig.suptitle("Fig. 3.13: velocity errors, position and heading")
    return fig


def _trajectory_figure(runs):
    with style.context():
        fig, ax = style.figure(1, 1, width=8, height=6)
        a = ax[0, 0]
        traj = next(iter(runs.values()))[1]
        a.plot(traj.x_ref, traj.y_ref, "k--", lw=1, label="reference")
        for scheme, (label, tr) in runs.items():
            a.plot(tr.x, tr.y, color=COLORS[scheme], lw=1.1, label=label)
            a.plot(tr.x.iloc[0], tr.y.iloc[0], "o", color=COLORS[scheme], ms=4)
        a.set(xlabel="x [m]", ylabel="y [m]")
        a.set_aspect("equal", adjustable="datalim")
        a.legend(loc="best")
        fig.suptitle("Fig. 3.14: trajectory tracking with faults")
    return fig
