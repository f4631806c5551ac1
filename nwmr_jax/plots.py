"""Matplotlib figures of runs and sweeps, returned as Figure objects (never saved or closed
here: `results.save_figure` does that). Imported only by the commands, never by the jitted
core; no backend is chosen here (the CLI chooses Agg).

Honest axes: every metric axis carries its unit (`metrics.unit`), metrics in different units
(effort of different plants) are drawn in separate panels, never on one axis, and a pair of
schemes whose metric is in different units is never differenced (the forest plot says so; no
empty figure is drawn for it). Titles carry the study (spec name, draws, horizon) and are
wrapped to the figure's width; the settled maxima say they are taken after t_settle; a drawn
parameter is labelled by its description and unit. Legends that would cover data sit in a
row of their own below their panel.
"""

from __future__ import annotations

import dataclasses
import textwrap
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, MaxNLocator, NullLocator

from . import metrics as met
from . import style
from .schemes import get_scheme
from .stats import most_influential, paired_differences
from .study import Study, with_unit

SCATTER_MAX = 20000


def _ticks():
    return FuncFormatter(_tick)


def sweep_figures(
    draws: pd.DataFrame,
    paired: pd.DataFrame,
    sens: pd.DataFrame,
    study: Study,
    metrics: list[str],
    bins: int = 40,
) -> Iterator[tuple[str, Any]]:
    """(file name, Figure) of every figure of a sweep, one at a time: per metric
    `dist_<m>.png`, `vs_<m>.png` (when something is drawn) and, with two or more schemes,
    `paired_<m>.png` (unless no pair is comparable on m: the forest plot says so); then the
    forest plot `paired.png`."""
    for m in metrics:
        yield f"dist_{m}.png", dist_figure(draws, study, m, bins)
        p = most_influential(sens, m)
        if p is not None:
            yield f"vs_{m}.png", vs_figure(draws, sens, study, m, p)
        if len(study.schemes) >= 2 and comparable_pairs(paired, study, m):
            yield f"paired_{m}.png", paired_figure(draws, paired, study, m, bins)
    if len(study.schemes) >= 2:
        yield "paired.png", forest_figure(paired, study, metrics)


def _ok(draws: pd.DataFrame) -> pd.DataFrame:
    return draws[~draws["diverged"].astype(bool)]


def dist_figure(draws: pd.DataFrame, study: Study, metric: str, bins: int = 40):
    """Histogram and ECDF of `metric` per scheme; one row of panels per unit. Diverged draws
    are left out and counted in the legend."""
    colors = style.scheme_colors(study.schemes)
    ok = _ok(draws)
    n_fail = draws.groupby("scheme")["diverged"].sum()
    groups = study.groups(metric)
    with style.context():
        fig, ax = style.figure(len(groups), 2)
        for row, (_, schemes) in enumerate(groups):
            h, e = ax[row]
            sel = ok[ok["scheme"].isin(schemes)][metric].to_numpy(float)
            sel = sel[np.isfinite(sel)]
            edges = np.histogram_bin_edges(sel, bins=bins) if len(sel) else bins
            for s in schemes:
                x = ok.loc[ok["scheme"] == s, metric].to_numpy(float)
                x = np.sort(x[np.isfinite(x)])
                lab = f"{s} ({int(n_fail.get(s, 0))} diverged)"
                h.hist(x, bins=edges, histtype="step", lw=1.5, color=colors[s], label=lab)
                if len(x):
                    y = np.arange(1, len(x) + 1) / len(x)
                    e.step(x, y, where="post", color=colors[s], label=s)
            xl = study.label(metric, schemes[0])
            h.set(xlabel=xl, ylabel="draws", title=f"histogram of {metric}")
            h.legend(loc="best")
            e.set(xlabel=xl, ylabel="fraction of draws <= x", title=f"ECDF of {metric}")
            e.set_ylim(0, 1.02)
        style.suptitle(fig, study.title(f"distribution of {metric}"))
    return fig


def vs_figure(draws: pd.DataFrame, sens: pd.DataFrame, study: Study, metric: str, param: str):
    """`metric` against its most influential drawn parameter (at most SCATTER_MAX points per
    scheme, a fixed random subset); one panel per unit."""
    colors = style.scheme_colors(study.schemes)
    ok = _ok(draws)
    groups = study.groups(metric)
    with style.context():
        fig, ax = style.figure(1, len(groups), width=6.0 * len(groups), height=4.5)
        for a, (_, schemes) in zip(ax[0], groups, strict=True):
            for s in schemes:
                d = ok[ok["scheme"] == s]
                if len(d) > SCATTER_MAX:
                    d = d.sample(SCATTER_MAX, random_state=0)
                r = sens[(sens.scheme == s) & (sens.parameter == param) & (sens.metric == metric)]
                rho = f", rho = {r.spearman.iloc[0]:.2f}" if len(r) else ""
                a.scatter(d[param], d[metric], s=4, alpha=0.4, color=colors[s], label=f"{s}{rho}")
            xl = style.wrap(study.drawn_label(param), 6.0, style.RC["axes.labelsize"])
            a.set(xlabel=xl, ylabel=study.label(metric, schemes[0]))
            a.legend(loc="best", markerscale=3)
        style.suptitle(fig, study.title(f"{metric} vs its most influential draw"))
    return fig


def _tick(x: float, _pos=None) -> str:
    return "0" if x == 0 else f"{x:.3g}"


def _fmt(x: float) -> str:
    return "nan" if not np.isfinite(x) else f"{x:.3g}"


def _ci(lo: float, hi: float) -> str:
    """A CI for a legend: "[lo, hi]", or "(no interval)" where none was computed."""
    return f"[{_fmt(lo)}, {_fmt(hi)}]" if np.isfinite(lo) and np.isfinite(hi) else "(no interval)"


def pair_rows(paired: pd.DataFrame, metric: str) -> pd.DataFrame:
    return paired[paired["metric"] == metric]


def comparable_pairs(paired: pd.DataFrame, study: Study, metric: str) -> list[tuple[str, str]]:
    """The pairs (A, B) of `paired` whose `metric` is in one unit for A and B."""
    rows = pair_rows(paired, metric)
    return [
        (a, b)
        for a, b in zip(rows.scheme_a, rows.scheme_b, strict=True)
        if study.comparable(metric, a, b)
    ]


def paired_figure(
    draws: pd.DataFrame, paired: pd.DataFrame, study: Study, metric: str, bins: int = 40
):
    """Per pair (A, B) whose `metric` is in one unit: the distribution of the per-draw
    difference A - B (the draws both survived), its mean and median with their CIs and the
    win rate from `paired.csv`, zero marked; the legend in a row of its own under each panel.
    The differences are the data of the line with gid "differences:A|B" (a rug under the
    histogram), the mean / median lines have gids "mean:A|B", "median:A|B" and the CI spans
    "mean_ci:A|B", "median_ci:A|B". Pairs in different units are left out (the forest plot
    names them)."""
    keep = set(comparable_pairs(paired, study, metric))
    rows = pair_rows(paired, metric)
    rows = rows[[(a, b) in keep for a, b in zip(rows.scheme_a, rows.scheme_b, strict=True)]]
    colors = style.scheme_colors(study.schemes)
    n = max(1, len(rows))
    cols = min(n, 3)
    nrows = -(-n // cols)
    width = max(6.0, 4.6 * cols)
    with style.context():
        fig, ax, legs = style.figure_with_legends(nrows, cols, width, 3.4, 1.0)
        flat = [a for r in ax for a in r]
        flat_legs = [a for r in legs for a in r]
        for a, leg, r in zip(flat, flat_legs, rows.itertuples(), strict=False):
            A, B = r.scheme_a, r.scheme_b
            tag = f"{A}|{B}"
            d = paired_differences(draws, A, B, metric)
            c = colors[A]
            if len(d):
                a.hist(d, bins=bins, color=c, alpha=0.35, label=f"{len(d)} draws both survived")
            y0 = a.get_ylim()[1] * -0.02
            a.plot(d, np.full(len(d), y0), "|", color=c, ms=6, alpha=0.5, gid=f"differences:{tag}")
            a.axvline(0.0, color="k", lw=1.0, gid=f"zero:{tag}", label="0 (no difference)")
            lo, hi = r.mean_diff_ci_low, r.mean_diff_ci_high
            if np.isfinite(lo) and np.isfinite(hi):
                a.axvspan(lo, hi, color=c, alpha=0.25, gid=f"mean_ci:{tag}")
            a.axvline(r.mean_diff, color=c, lw=1.8, gid=f"mean:{tag}",
                      label=f"mean {_fmt(r.mean_diff)} {_ci(lo, hi)}")  # fmt: skip
            lo, hi = (
                getattr(r, "median_diff_ci_low", np.nan),
                getattr(r, "median_diff_ci_high", np.nan),
            )
            if np.isfinite(lo) and np.isfinite(hi):
                a.axvspan(lo, hi, color="0.5", alpha=0.25, gid=f"median_ci:{tag}")
            a.axvline(r.median_diff, color="0.25", lw=1.4, ls="--", gid=f"median:{tag}",
                      label=f"median {_fmt(r.median_diff)} {_ci(lo, hi)}")  # fmt: skip
            win = (
                f"win rate P({A} < {B}) = {r.win_rate_a:.3f} "
                f"{_ci(r.win_rate_ci_low, r.win_rate_ci_high)}"
            )
            a.plot([], [], " ", label=win)
            a.set_title(f"{A} - {B}\n(< 0: {A} better)")
            a.set(xlabel=f"difference of {study.label(metric, A)}", ylabel="draws")
            a.xaxis.set_major_locator(MaxNLocator(6))
            a.xaxis.set_major_formatter(_ticks())  # no offset text to collide with the label
            handles, labels = a.get_legend_handles_labels()
            leg.legend(handles, labels, loc="upper center", fontsize=7, frameon=False)
        for a in flat[len(rows) :] + flat_legs[len(rows) :]:
            a.remove()
        style.suptitle(fig, study.title(f"paired differences of {metric}"))
    return fig


def forest_figure(paired: pd.DataFrame, study: Study, metrics: list[str]):
    """All pairs x `metrics`: the mean paired difference with its CI, one panel per metric
    and unit (pairs of schemes whose metric is in another unit get their own panel), zero
    marked, the win rate beside each row. A pair whose metric is in different units for A
    and B is not drawn; the panel names it. The markers have gids "forest:<metric>:A|B"."""
    pairs = list(dict.fromkeys(zip(paired.scheme_a, paired.scheme_b, strict=True)))
    colors = style.scheme_colors(study.schemes)
    panels = []  # (metric, unit, comparable pairs, pairs not comparable)
    for m in metrics:
        have = set(zip(pair_rows(paired, m).scheme_a, pair_rows(paired, m).scheme_b, strict=True))
        by_unit: dict[str | None, list] = {}
        skipped = [
            f"{A} - {B}" for A, B in pairs if (A, B) in have and not study.comparable(m, A, B)
        ]
        for A, B in pairs:
            if (A, B) in have and study.comparable(m, A, B):
                by_unit.setdefault(study.unit(m, A), []).append((A, B))
        if not by_unit:
            panels.append((m, None, [], skipped))
        for j, (u, ps) in enumerate(by_unit.items()):
            panels.append((m, u, ps, skipped if j == 0 else []))
    k = len(panels)
    cols = min(k, 2)
    nrows = -(-k // cols)
    most = max([1, *(len(ps) for _, _, ps, _ in panels)])
    with style.context():
        fig, ax = style.figure(nrows, cols, width=6.5 * cols, height=(0.45 * most + 1.9) * nrows)
        flat = list(ax.flat)
        for a, (m, _u, ps, skipped) in zip(flat, panels, strict=False):
            rows = pair_rows(paired, m).set_index(["scheme_a", "scheme_b"])
            for i, (A, B) in enumerate(ps):
                r = rows.loc[(A, B)]
                lo, hi = r.mean_diff_ci_low, r.mean_diff_ci_high
                err = [[r.mean_diff - lo], [hi - r.mean_diff]] if np.isfinite(lo) else None
                a.errorbar([r.mean_diff], [i], xerr=err, fmt="o", color=colors[A], capsize=3,
                           gid=f"forest:{m}:{A}|{B}")  # fmt: skip
                a.annotate(
                    f"win {r.win_rate_a:.2f}",
                    (1.0, i),
                    xycoords=("axes fraction", "data"),
                    xytext=(4, 0),
                    textcoords="offset points",
                    va="center",
                    fontsize=7,
                )
            note = ""
            if skipped:
                units = "; ".join(
                    f"{x}: {study.unit(m, x)}"
                    for x in dict.fromkeys(y for p in skipped for y in p.split(" - "))
                )
                note = f"not comparable, the units differ ({units}): " + ", ".join(skipped)
            note = textwrap.fill(note, 70)
            if not ps:
                a.text(0.5, 0.5, note, ha="center", va="center",
                       transform=a.transAxes)  # fmt: skip
                a.set_axis_off()
                a.set_title(m)
                continue
            a.axvline(0.0, color="k", lw=1.0)
            a.set_yticks(range(len(ps)), [f"{A} - {B}" for A, B in ps])
            a.set_ylim(len(ps) - 0.5, -0.5)
            a.xaxis.set_major_locator(MaxNLocator(5))
            a.xaxis.set_major_formatter(_ticks())  # no offset text to collide with the label
            xl = f"mean difference of {study.label(m, ps[0][0])}"
            a.set(xlabel=xl + (f"\n{note}" if note else ""), title=m)
        for a in flat[k:]:
            a.remove()
        style.suptitle(fig, study.title("mean paired difference A - B with CI (< 0: A better)"))
    return fig


# --- one run --------------------------------------------------------------------------

INPUT_LABELS = {  # what u1, u2 are, per metrics.input_kind
    "kinematic": (r"$u_1 = v_c$", "m/s", r"$u_2 = \omega_c$", "rad/s"),
    "dc_servo": ("$u_1 = u_R + u_L$", "V", "$u_2 = u_R - u_L$", "V"),
    "pioneer": (
        "$u_1$ (velocity reference)",
        "m/s",
        r"$u_2$ (angular velocity reference)",
        "rad/s",
    ),
    "torque": (r"$u_1 = \tau_R$", "N m", r"$u_2 = \tau_L$", "N m"),
}
ESTIMATE_LABELS = {
    "dv": r"$\Delta v$",
    "dw": r"$\Delta \omega$",
    "v": "$v$",
    "w": r"$\omega$",
    "Dv": "$D_v$",
    "Dw": r"$D_\omega$",
    "Dv_ext": r"$D_v$ external",
    "Dw_ext": r"$D_\omega$ external",
}


class RunInfo(NamedTuple):
    """What `run_figure` needs besides the trajectory."""

    title: str
    inputs: str  # metrics.input_kind
    limits: tuple[float, float]  # per-input limit of u1, u2 (see input_limits)
    windows: tuple[
        tuple[float, float, str, str], ...
    ]  # (t_on, t_off, label, "fault"|"disturbance")


def input_limits(kind: str, scenario) -> tuple[float, float]:
    """The largest |u1|, |u2| the plant accepts: the command limits on the kinematic plant,
    u1_max / u2_max (Pioneer), tau_max (torque); on the DC servo each motor voltage
    u_R = (u1 + u2)/2, u_L = (u1 - u2)/2 is clipped to u_max, so |u1| + |u2| <= 2 u_max and
    each input alone reaches 2 u_max."""
    m = scenario.model
    if kind == "kinematic":
        return float(scenario.limits.v_max), float(scenario.limits.w_max)
    if kind == "dc_servo":
        return 2.0 * float(m.u_max), 2.0 * float(m.u_max)
    if kind == "pioneer":
        return float(m.u1_max), float(m.u2_max)
    if kind == "torque":
        return float(m.tau_max), float(m.tau_max)
    raise ValueError(f"unknown input kind {kind!r}")


def _window_label(w, what: str, i: int, skip: tuple[str, ...]) -> str:
    parts = []
    for f in dataclasses.fields(w):
        if f.name in ("t_on", "t_off"):
            continue
        v = float(np.asarray(getattr(w, f.name)))
        if v != f.default and f.name not in skip:
            parts.append(f"{f.name}={v:g}")
    return f"{what} {i}" + (f": {', '.join(parts[:4])}" if parts else "")


def run_info(cfg, title: str = "") -> RunInfo:
    """RunInfo of a loaded config (config.RunConfig)."""
    sc = cfg.scenario
    kind = met.input_kind(get_scheme(cfg.spec.scheme).plant, sc.model)
    windows = []
    for i, w in enumerate(sc.faults):
        lab = _window_label(w, "fault", i, ("v_freq", "w_freq", "v_phase", "w_phase"))
        windows.append((float(w.t_on), float(w.t_off), lab, "fault"))
    for i, w in enumerate(sc.disturbances):
        windows.append((float(w.t_on), float(w.t_off), f"disturbance {i}", "disturbance"))
    return RunInfo(title, kind, input_limits(kind, sc), tuple(windows))


def _shade(a, windows, t_end: float) -> None:
    """Fault windows as a filled band, disturbance windows hatched, each named at its top."""
    for t_on, t_off, lab, what in windows:
        end = min(t_off, t_end)
        if t_on >= end:
            continue
        if what == "fault":
            kw = {"facecolor": to_rgba(style.FAULT, 0.12), "edgecolor": "none"}
        else:
            kw = {"facecolor": to_rgba(style.DISTURBANCE, 0.04), "hatch": "//",
                  "edgecolor": to_rgba(style.DISTURBANCE, 0.22)}  # fmt: skip
        a.axvspan(t_on, end, lw=0, gid=f"window:{lab}", **kw)
        y = 0.98 if what == "fault" else 0.90
        c = style.FAULT if what == "fault" else style.DISTURBANCE
        a.text(t_on, y, f" {lab.split(':')[0]}", transform=a.get_xaxis_transform(), color=c,
               fontsize=6.5, va="top", ha="left", clip_on=True)  # fmt: skip


def _windows_panel(a, info: RunInfo) -> None:
    """A text panel: what each shaded window is."""
    a.set_axis_off()
    lines = [f"inputs: {info.inputs}", "", "shaded windows (every time axis):"]
    for t_on, t_off, lab, what in info.windows:
        mark = "filled" if what == "fault" else "hatched"
        lines.append(f"  {lab}\n    on [{t_on:g}, {t_off:g}) s ({mark})")
    if not info.windows:
        lines.append("  none (no faults, no disturbances)")
    a.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", transform=a.transAxes, fontsize=8)


def run_figure(traj: pd.DataFrame, info: RunInfo):
    """One run: path vs reference, position and heading errors, v and omega with their
    commands, both inputs with their units and limits, and, for schemes with observers, each
    estimate against its truth in its own panel; fault and disturbance windows shaded and
    labelled on every time axis."""
    t = traj.t.to_numpy()
    t_end = float(t[-1]) if len(t) else 0.0
    est = [c[:-4] for c in traj.columns if c.endswith("_hat") and f"{c[:-4]}_true" in traj]
    n_est_rows = -(-len(est) // 3)
    l1, u1_unit, l2, u2_unit = INPUT_LABELS[info.inputs]
    lim1, lim2 = info.limits
    with style.context():
        fig, ax = style.figure(3 + n_est_rows, 3, width=14.0, height=3.1 * (3 + n_est_rows))
        a = ax[0, 0]
        a.plot(traj.x_ref, traj.y_ref, "--", color=style.REFERENCE, lw=1, label="reference")
        a.plot(traj.x, traj.y, color=style.color(0), lw=1.2, label="robot")
        a.plot(traj.x.iloc[0], traj.y.iloc[0], "o", color=style.color(0), ms=4, label="start")
        a.set(xlabel="x [m]", ylabel="y [m]", title="path")
        a.set_aspect("equal", adjustable="datalim")
        a.legend(loc="best")
        timed = []
        a = ax[0, 1]
        a.plot(t, traj.x_e, color=style.color(0), label="$x_e$")
        a.plot(t, traj.y_e, color=style.color(1), label="$y_e$")
        a.set(ylabel="[m]", title="position errors (2.4)")
        timed.append(a)
        a = ax[0, 2]
        a.plot(t, traj.theta_e, color=style.color(2), label=r"$\theta_e$")
        a.set(ylabel=r"$\theta_e$ [rad]", title="heading error (2.4)")
        timed.append(a)
        for a, col, cmd, name, unit in (
            (ax[1, 0], "v", "v_c", "v", "m/s"),
            (ax[1, 1], "omega", "omega_c", r"\omega", "rad/s"),
        ):
            a.plot(t, traj[cmd], color=style.color(4), lw=3.0, alpha=0.45,
                   label=f"${name}_c$ (command)")  # fmt: skip
            a.plot(t, traj[col], color=style.color(0), lw=1.0, label=f"${name}$ (drive)")
            if f"{col}_real" in traj:  # what the pose moves with: less the faults and slip
                a.plot(t, traj[f"{col}_real"], ":", color=style.color(1), lw=1.0,
                       label=rf"${name}_{{real}}$ (pose: less faults, slip)")  # fmt: skip
            a.set(ylabel=f"${name}$ [{unit}]", title=f"${name}$: command vs realised")
            timed.append(a)
        _windows_panel(ax[1, 2], info)
        for a, col, lab, unit, lim, other in (
            (ax[2, 0], "u1", l1, u1_unit, lim1, "u2"),
            (ax[2, 1], "u2", l2, u2_unit, lim2, "u1"),
        ):
            a.plot(t, traj[col], color=style.color(0), lw=1.0, label=lab)
            a.axhline(lim, color=style.LIMIT, ls="--", lw=1.0, label=f"limit +-{lim:g} {unit}")
            a.axhline(-lim, color=style.LIMIT, ls="--", lw=1.0)
            if info.inputs == "dc_servo":  # |u1| + |u2| <= 2 u_max: the reachable band now
                env = lim - np.abs(traj[other].to_numpy())
                a.plot(t, env, color=style.LIMIT, ls=":", lw=0.8,
                       label=f"+-(2 u_max - |{other}|): reachable")  # fmt: skip
                a.plot(t, -env, color=style.LIMIT, ls=":", lw=0.8)
            a.set(ylabel=f"{lab} [{unit}]", title=f"input {col} (after saturation)")
            timed.append(a)
        if info.inputs == "dc_servo":  # what saturates: each motor's voltage
            a = ax[2, 2]
            u_r = 0.5 * (traj.u1 + traj.u2)
            u_l = 0.5 * (traj.u1 - traj.u2)
            a.plot(t, u_r, color=style.color(0), lw=1.0, label="$u_R = (u_1 + u_2)/2$")
            a.plot(t, u_l, color=style.color(1), lw=1.0, label="$u_L = (u_1 - u_2)/2$")
            half = 0.5 * lim1
            a.axhline(half, color=style.LIMIT, ls="--", lw=1.0, label=f"u_max = +-{half:g} V")
            a.axhline(-half, color=style.LIMIT, ls="--", lw=1.0)
            a.set(ylabel="motor voltage [V]", title="motor voltages (each clipped to u_max)")
            timed.append(a)
        else:
            ax[2, 2].remove()
        for j, n in enumerate(est):
            a = ax[3 + j // 3, j % 3]
            unit = met.ESTIMATE_UNITS.get(n)
            lab = ESTIMATE_LABELS.get(n, n)
            a.plot(t, traj[f"{n}_true"], color=style.REFERENCE, lw=1.6, label=f"{lab} true")
            a.plot(t, traj[f"{n}_hat"], color=style.color(1), ls="--", lw=1.1,
                   label=f"{lab} estimate")  # fmt: skip
            a.set(ylabel=with_unit(lab, unit), title=f"estimate vs truth: {lab}")
            timed.append(a)
        for j in range(len(est), 3 * n_est_rows):
            ax[3 + j // 3, j % 3].remove()
        for a in timed:
            _shade(a, info.windows, t_end)
            a.set_xlabel("t [s]")
            a.set_xlim(t[0] if len(t) else 0.0, t_end)
            a.legend(loc="best", fontsize=7)
        if info.title:
            fig.suptitle(info.title)
    return fig


# --- fault detection (issue 10) --------------------------------------------------------


def _cells(t: pd.DataFrame, by) -> list:
    """(label, rows) per scheme and cell of the `by` columns, in table order."""
    keys = ["scheme", *by]
    out = []
    for cell, g in t.groupby(keys, sort=False):
        cell = cell if isinstance(cell, tuple) else (cell,)
        extra = ", ".join(f"{k.split('.')[-1]}={v:g}" for k, v in zip(by, cell[1:], strict=True))
        out.append((cell, f"{cell[0]}" + (f" ({extra})" if extra else ""), g))
    return out


def _op(ops: pd.DataFrame, by, cell, estimate: str):
    sel = ops["estimate"] == estimate
    for k, v in zip(["scheme", *by], cell, strict=True):
        sel &= ops[k] == v
    return ops[sel].iloc[0]


def _alarm(estimate: str) -> tuple[str, str | None]:
    """What the alarm on `estimate` is, in words, and the unit of its threshold c."""
    return f"|{estimate}_hat| > c", met.ESTIMATE_UNITS.get(estimate)


def _detection_title(study: Study | None, what: str) -> str:
    return study.title(what) if study is not None else what


def roc_figure(
    table: pd.DataFrame, ops: pd.DataFrame, estimate: str, by=(), study: Study | None = None
):
    """ROC of the alarm on `estimate` over the threshold grid, one curve per scheme (and cell
    of the `by` grid axes): p_d against p_fa on linear axes, the same on a log p_fa axis
    (where p_fa = 0, no false alarm in n draws, is drawn as a hollow marker at the tick "0",
    a quarter of a draw left of the smallest p_fa a cell can measure, 1/n), and p_d and p_fa
    against the threshold c in the unit of the estimate. The operating point (the smallest
    grid c with p_fa <= the target) is a star; the legend, under the panels, gives each
    curve's AUC and operating point."""
    t = table[table["estimate"] == estimate]
    target = float(ops["target_pfa"].iloc[0])
    alarm, unit = _alarm(estimate)
    n_max = max(int(t["n_draws"].max()) if len(t) else 1, 1)
    zero = 0.25 / n_max  # where p_fa = 0 is drawn on the log axis
    with style.context():
        fig, ax, legs = style.figure_with_legends(1, 3, 15.0, 4.6, 1.5, shared=True)
        lin, log, thr = ax[0]
        for i, (cell, label, g) in enumerate(_cells(t, by)):
            op = _op(ops, by, cell, estimate)
            col = style.color(i)
            x, y, c = (g[k].to_numpy(float) for k in ("p_fa", "p_d", "threshold"))
            have = op.threshold == op.threshold  # not NaN: the grid reaches the target
            at = (
                f"at the target: c = {op.threshold:.3g}{f' {unit}' if unit else ''}, "
                f"p_fa {op.p_fa:.3f}, p_d {op.p_d:.2f}"
                if have
                else "no grid threshold reaches the target"
            )
            lin.plot(x, y, "o-", ms=3, color=col, label=f"{label}: AUC {op.auc:.3f}; {at}")
            pos = x > 0
            log.plot(np.where(pos, x, zero), y, "-", color=col)
            log.plot(x[pos], y[pos], "o", ms=3, color=col)
            log.plot(np.full((~pos).sum(), zero), y[~pos], "o", ms=4, mfc="none", color=col)
            thr.plot(c, y, "-", color=col)
            thr.plot(c, x, "--", color=col)
            if have:
                lin.plot(op.p_fa, op.p_d, "*", ms=14, color=col, mec="k")
                log.plot(max(op.p_fa, zero), op.p_d, "*", ms=14, color=col, mec="k")
                thr.plot(op.threshold, op.p_d, "*", ms=14, color=col, mec="k")
        for a in (lin, log):
            a.axvline(target, color="0.4", ls=":", lw=1)
            a.set(xlabel="false-alarm probability p_fa", ylabel="detection probability p_d")
            a.set(ylim=(-0.02, 1.02))
        lin.set(xlim=(-0.02, 1.02), title="ROC")
        log.set(xscale="log", xlim=(zero / 1.6, 1.3), title="ROC, log p_fa")
        ticks = {float(d) for d in 10.0 ** np.arange(np.ceil(np.log10(1.0 / n_max)), 1)}
        if 1.0 / n_max <= target < 1.0:
            ticks.add(target)  # the target, labelled where it is not a decade
        ticks = sorted(ticks)
        log.set_xticks([zero, *ticks], ["0", *(f"{d:g}" for d in ticks)])
        log.xaxis.set_minor_locator(_no_ticks())
        thr.axhline(target, color="0.4", ls=":", lw=1)
        thr.set(xscale="log", ylim=(-0.02, 1.02), title="p_d and p_fa against the threshold")
        thr.set(xlabel=with_unit("threshold c", unit), ylabel="probability")
        keys = [
            Line2D([], [], color="0.4", ls=":", label=f"target p_fa = {target:g}"),
            Line2D([], [], ls="none", marker="*", ms=10, color="0.6", mec="k",
                   label="operating point: the smallest c with p_fa <= target"),  # fmt: skip
            Line2D([], [], ls="none", marker="o", mfc="none", color="0.3",
                   label=f"p_fa = 0 (no false alarm in n <= {n_max} draws), log axis"),
            Line2D([], [], color="0.3", ls="-", label="p_d (right panel)"),
            Line2D([], [], color="0.3", ls="--", label="p_fa (right panel)"),
        ]  # fmt: skip
        handles, labels = lin.get_legend_handles_labels()
        leg = legs[0][0]
        leg.add_artist(leg.legend(handles, labels, loc="upper left", fontsize=7, frameon=False))
        leg.legend(handles=keys, loc="upper right", fontsize=7, frameon=False)
        style.suptitle(fig, _detection_title(study, f"ROC of the alarm {alarm}"))
    return fig


def _no_ticks():
    return NullLocator()


def delay_figure(
    draws: pd.DataFrame,
    table: pd.DataFrame,
    ops: pd.DataFrame,
    estimate: str,
    by=(),
    study: Study | None = None,
):
    """ECDF of the detection delay at each operating point over the draws with a fault (so a
    curve ends at its p_d); the threshold index is the operating point's row in `table`. The
    legend, under the panel, gives each curve's threshold (in the estimate's unit) and p_d."""
    alarm, _ = _alarm(estimate)
    with style.context():
        fig, ax, legs = style.figure_with_legends(1, 1, 7.5, 4.2, 1.3)
        _delay_panel(ax[0][0], draws, table, ops, estimate, by)
        handles, labels = ax[0][0].get_legend_handles_labels()
        legs[0][0].legend(handles, labels, loc="upper center", fontsize=7, frameon=False)
        style.suptitle(
            fig, _detection_title(study, f"delay of the alarm {alarm} at p_fa <= target")
        )
    return fig


def _delay_panel(a, draws, table, ops, estimate, by) -> None:
    ok = draws[~draws["diverged"].astype(bool)]
    t = table[table["estimate"] == estimate]
    _, unit = _alarm(estimate)
    for i, (cell, label, g) in enumerate(_cells(t, by)):
        op = _op(ops, by, cell, estimate)
        if op.threshold != op.threshold:
            continue
        j = int(np.flatnonzero(g["threshold"].to_numpy() == op.threshold)[0])
        sel = (ok["scheme"] == cell[0]) & np.isfinite(ok["det_onset"])
        for k, v in zip(by, cell[1:], strict=True):
            sel &= ok[k] == v
        d = ok[sel]
        delay = d[f"roc_{estimate}_ta_{j:02d}"].to_numpy(float) - d["det_onset"].to_numpy(float)
        window = d[f"det_{estimate}_window"].to_numpy(float)
        # a draw that alarmed before the onset is a false alarm, not a detection (as p_d)
        clean = np.isinf(d[f"roc_{estimate}_tb_{j:02d}"].to_numpy(float))
        delay = np.sort(delay[np.isfinite(delay) & (delay <= window) & clean])
        if len(d) and len(delay):
            y = np.arange(1, len(delay) + 1) / len(d)
            c = f"{op.threshold:.3g}{f' {unit}' if unit else ''}"
            lab = f"{label}: threshold c = {c}, p_d {op.p_d:.2f}"
            a.step(delay, y, where="post", color=style.color(i), label=lab)
    a.set(xlabel="detection delay [s]", ylabel="fraction of faulty draws detected <= x")
    a.set(ylim=(0, 1.02), title=f"ECDF of the delay, at each operating point ({estimate})")
