"""Matplotlib figures; imported only by the CLI, never by the jitted core."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from .results import save_figure  # noqa: E402


def run_figure(traj: pd.DataFrame, path: str | Path, title: str = "") -> Path:
    """Path vs reference, tracking errors and inputs of one run."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    a = ax[0, 0]
    a.plot(traj.x_ref, traj.y_ref, "k--", lw=1, label="reference")
    a.plot(traj.x, traj.y, "C3", lw=1.2, label="robot")
    a.plot(traj.x.iloc[0], traj.y.iloc[0], "C3o", ms=4)
    a.set(xlabel="x [m]", ylabel="y [m]", title="path")
    a.axis("equal")
    a.legend(loc="best")
    a = ax[0, 1]
    a.plot(traj.t, traj.x_e, label="$x_e$ [m]")
    a.plot(traj.t, traj.y_e, label="$y_e$ [m]")
    a.plot(traj.t, traj.theta_e, label=r"$\theta_e$ [rad]")
    a.set(xlabel="t [s]", title="tracking errors (2.4)")
    a.legend(loc="best")
    a.grid(alpha=0.3)
    a = ax[1, 0]
    a.plot(traj.t, traj.v_c, "C0--", lw=1, label="$v_c$")
    a.plot(traj.t, traj.v, "C0", label="$v$ [m/s]")
    a.plot(traj.t, traj.omega_c, "C1--", lw=1, label=r"$\omega_c$")
    a.plot(traj.t, traj.omega, "C1", label=r"$\omega$ [rad/s]")
    a.set(xlabel="t [s]", title="velocities")
    a.legend(loc="best")
    a.grid(alpha=0.3)
    a = ax[1, 1]
    a.plot(traj.t, traj.u1, label="$u_1$")
    a.plot(traj.t, traj.u2, label="$u_2$")
    a.set(xlabel="t [s]", title="inputs (after saturation)")
    a.legend(loc="best")
    a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


SCATTER_MAX = 20000


def sweep_figures(
    draws: pd.DataFrame,
    schemes: list[str],
    metrics: list[str],
    sens: pd.DataFrame,
    out: str | Path,
    bins: int = 40,
) -> list[Path]:
    """Per metric: histogram + ECDF with the schemes overlaid (`dist_<metric>.png`) and the
    metric against its most influential drawn parameter (`vs_<metric>.png`, at most
    SCATTER_MAX points per scheme). Diverged draws are left out of both and counted in the
    legend."""
    import numpy as np

    from .stats import most_influential

    out = Path(out)
    written = []
    ok = draws[~draws["diverged"].astype(bool)]
    n_fail = draws.groupby("scheme")["diverged"].sum()
    for m in metrics:
        fig, (h, e) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
        values = ok[m].to_numpy(float)
        edges = np.histogram_bin_edges(values, bins=bins) if len(values) else bins
        for i, s in enumerate(schemes):
            x = np.sort(ok.loc[ok["scheme"] == s, m].to_numpy(float))
            label = f"{s} ({int(n_fail.get(s, 0))} diverged)"
            h.hist(x, bins=edges, histtype="step", lw=1.5, color=f"C{i}", label=label)
            if len(x):
                e.step(x, np.arange(1, len(x) + 1) / len(x), where="post", color=f"C{i}")
        h.set(xlabel=m, ylabel="draws", title=f"histogram of {m}")
        h.legend(loc="best", fontsize=8)
        e.set(xlabel=m, ylabel="fraction of draws <= x", title=f"ECDF of {m}", ylim=(0, 1.02))
        for a in (h, e):
            a.grid(alpha=0.3)
        written.append(save_figure(fig, out / f"dist_{m}.png"))
        p = most_influential(sens, m)
        if p is None:
            continue
        fig, a = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
        for i, s in enumerate(schemes):
            d = ok[ok["scheme"] == s]
            if len(d) > SCATTER_MAX:  # a fixed random subset keeps big sweeps plottable
                d = d.sample(SCATTER_MAX, random_state=0)
            rho = sens[(sens.scheme == s) & (sens.parameter == p) & (sens.metric == m)].spearman
            r = f", rho = {rho.iloc[0]:.2f}" if len(rho) else ""
            a.scatter(d[p], d[m], s=4, alpha=0.4, color=f"C{i}", label=f"{s}{r}")
        a.set(xlabel=p, ylabel=m, title=f"{m} vs its most influential draw")
        a.legend(loc="best", fontsize=8, markerscale=3)
        a.grid(alpha=0.3)
        written.append(save_figure(fig, out / f"vs_{m}.png"))
    return written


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


def roc_figure(table: pd.DataFrame, ops: pd.DataFrame, estimate: str, by=()):
    """ROC of the alarm on `estimate`: p_d against p_fa over the threshold grid, one curve per
    scheme (and cell of the `by` grid axes), AUC in the legend, the operating point at the
    target p_fa marked with a star; linear axes left, log p_fa right (p_fa = 0 drawn at half
    a draw, 0.5 / n_draws)."""
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5), constrained_layout=True)
    t = table[table["estimate"] == estimate]
    target = float(ops["target_pfa"].iloc[0])
    for i, (cell, label, g) in enumerate(_cells(t, by)):
        op = _op(ops, by, cell, estimate)
        floor = 0.5 / max(int(g["n_draws"].max()), 1)
        for a, lo in zip(axes, (None, floor), strict=True):
            x = g["p_fa"].to_numpy(float)
            x = x if lo is None else np.maximum(x, lo)
            lab = f"{label}, AUC {op.auc:.3f}" if lo is None else None
            a.plot(x, g["p_d"], "o-", ms=3, color=f"C{i}", label=lab)
            if op.threshold == op.threshold:  # not NaN
                xo = op.p_fa if lo is None else max(op.p_fa, lo)
                a.plot(xo, op.p_d, "*", ms=14, color=f"C{i}", mec="k")
    for a in axes:
        a.axvline(target, color="0.4", ls="--", lw=1, label=f"target p_fa = {target:g}")
        a.set(xlabel="false-alarm probability p_fa", ylabel="detection probability p_d")
        a.set(ylim=(-0.02, 1.02))
        a.grid(alpha=0.3)
    axes[0].set(xlim=(-0.02, 1.02), title=f"ROC of the alarm on |{estimate}|")
    axes[1].set(xscale="log", xlim=(None, 1.05), title="the same, log p_fa")
    axes[0].legend(loc="lower right", fontsize=7)
    return fig


def delay_figure(draws: pd.DataFrame, table: pd.DataFrame, ops: pd.DataFrame, estimate: str, by=()):
    """ECDF of the detection delay at each operating point over the draws with a fault (so a
    curve ends at its p_d); the threshold index is the operating point's row in `table`."""
    import numpy as np

    fig, a = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    ok = draws[~draws["diverged"].astype(bool)]
    t = table[table["estimate"] == estimate]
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
        delay = np.sort(delay[np.isfinite(delay) & (delay <= window)])
        if len(d) and len(delay):
            y = np.arange(1, len(delay) + 1) / len(d)
            lab = f"{label}: threshold {op.threshold:.3g}, p_d {op.p_d:.2f}"
            a.step(delay, y, where="post", color=f"C{i}", label=lab)
    a.set(xlabel="detection delay [s]", ylabel="fraction of faulty draws detected <= x")
    a.set(ylim=(0, 1.02), title=f"delay of the alarm on |{estimate}| at p_fa <= target")
    a.legend(loc="lower right", fontsize=7)
    a.grid(alpha=0.3)
    return fig
