"""Figures of the robustness analysis, returned as Figure objects (`results.save_figure`
saves them): `curve_figure` (`curve_<metric>.png`) and `margin_figure` (`margins.png`).

A curve figure has one column per severity axis: on top the metric's mean per bin with its
interval as a band and the p95 dashed, per scheme (one panel per unit of the metric); below
it the failure rate (diverged draws) with its Wilson band, and, where a requirement bounds
the metric, the rate of draws that miss it (dotted); and with two or more schemes, the paired
difference A - B per bin with its interval. The x label says what the severity is, its unit,
how the bins were made and that the other drawn quantities vary within each bin. Scheme
colours are the study's (`style.scheme_colors`); legends stand outside the panels.
"""

from __future__ import annotations

import textwrap

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from .. import style
from ..study import Study, with_unit

LINESTYLES = ("-", "--", ":", "-.")


def _short(key: str) -> str:
    return key.split(".")[-1]


def severity_label(key: str, manifest: dict) -> str:
    """What the severity is (its doc), its key and its unit."""
    doc = (manifest.get("drawn_docs") or {}).get(key, "")
    unit = (manifest.get("drawn_units") or {}).get(key) or None
    name = f"{doc} ({key})" if doc else key
    return with_unit(name, unit)


def bins_note(curves: pd.DataFrame, key: str, manifest: dict) -> str:
    """How the bins of `key` were made, and that the other drawn quantities vary in them."""
    g = curves[curves["axis"] == key]
    n_bins = g["bin"].nunique()
    sizes = g.drop_duplicates("bin")["n_draws"].to_numpy()
    ax = next((a for a in manifest.get("severity", []) if a["key"] == key), None)
    discrete = bool(ax and ax.get("discrete"))
    per = f"{int(sizes.min())}" if sizes.min() == sizes.max() else f"{sizes.min()}-{sizes.max()}"
    how = (
        f"one bin per {'grid cell' if ax and ax.get('grid') else 'value'} ({per} draws each)"
        if discrete
        else f"{n_bins} equal-count bins of {per} draws, drawn at each bin's median"
    )
    others = [_short(k) for k in manifest.get("drawn", []) if k != key]
    vary = f"; {', '.join(others)} vary within each bin" if others else ""
    return how + vary


def _bands(a, x, y, lo, hi, color, label=None, ls="-", marker="o", gid=None):
    a.fill_between(x, lo, hi, color=color, alpha=0.18, lw=0)
    a.plot(x, y, ls=ls, marker=marker, ms=3, color=color, label=label, gid=gid)


def curve_figure(
    curves: pd.DataFrame,
    pairs: pd.DataFrame | None,
    study: Study,
    metric: str,
    manifest: dict,
    axes: list[str] | None = None,
    pass_rates: pd.DataFrame | None = None,
):
    """The degradation curve of `metric` (module docstring), one column per severity axis
    (`axes`, default every axis in `curves`); each scheme's mean is the line with gid
    "mean:<axis>:<scheme>"."""
    c = curves[curves["metric"] == metric]
    keys = list(axes or dict.fromkeys(c["axis"]))
    colors = style.scheme_colors(study.schemes)
    groups = study.groups(metric)
    p = pairs[(pairs["metric"] == metric) & pairs["baseline"].isna()] if pairs is not None else None
    comparable = []
    if p is not None and len(p):
        comparable = [
            (a, b)
            for a, b in dict.fromkeys(zip(p.scheme_a, p.scheme_b, strict=True))
            if study.comparable(metric, a, b)
        ]
    pair_groups: dict = {}
    for a, b in comparable:
        pair_groups.setdefault(study.unit(metric, a), []).append((a, b))
    reqs = [r for r in manifest.get("requirements", []) if r["metric"] == metric]
    level = f"{100 * manifest.get('confidence', 0.95):g} %"
    n_rows = len(groups) + 1 + len(pair_groups)
    ratios = [1.6] * len(groups) + [0.9] + [1.1] * len(pair_groups)
    with style.context():
        fig = Figure(
            figsize=(max(7.5, 5.6 * len(keys)) + 2.2, 2.5 * n_rows + 1.4), layout="constrained"
        )
        ax = fig.subplots(
            n_rows, len(keys), squeeze=False, sharex="col", gridspec_kw={"height_ratios": ratios}
        )
        for j, key in enumerate(keys):
            ck = c[c["axis"] == key]
            for row, (unit, schemes) in enumerate(groups):
                a = ax[row, j]
                for s in schemes:
                    d = ck[ck["scheme"] == s].sort_values("bin")
                    if d.empty:
                        continue
                    x = d["x"].to_numpy(float)
                    _bands(
                        a,
                        x,
                        d["mean"],
                        d["mean_ci_low"],
                        d["mean_ci_high"],
                        colors[s],
                        label=s if j == 0 and row == 0 else None,
                        gid=f"mean:{key}:{s}",
                    )
                    a.plot(x, d["p95"], ls="--", lw=1.0, color=colors[s])
                for r in reqs:
                    if study.unit(metric, schemes[0]) == unit:
                        a.axhline(r["bound"], color="0.3", lw=0.9, ls=":")
                a.set_ylabel(study.label(metric, schemes[0]))
                if row == 0:
                    a.set_title(
                        f"{metric} vs {_short(key)}: mean, {level} interval (band), p95 (dashed)"
                    )
            a = ax[len(groups), j]
            for s in study.schemes:
                d = ck[ck["scheme"] == s].drop_duplicates("bin").sort_values("bin")
                if d.empty:
                    continue
                x = d["x"].to_numpy(float)
                _bands(
                    a,
                    x,
                    d["failure_rate"],
                    d["failure_rate_ci_low"],
                    d["failure_rate_ci_high"],
                    colors[s],
                )
                for r in reqs:
                    if pass_rates is None:
                        continue
                    pr = pass_rates[
                        (pass_rates["axis"] == key)
                        & (pass_rates["scheme"] == s)
                        & (pass_rates["requirement"] == r["label"])
                    ]
                    if len(pr):
                        pr = pr.sort_values("bin")
                        a.plot(pr["x"], 1.0 - pr["pass_rate"], ls=":", lw=1.4, color=colors[s])
            miss = f"; dotted: misses {reqs[0]['label']}" if reqs else ""
            a.set_ylabel("failure rate")
            a.set_ylim(-0.03, 1.03)
            a.set_title(f"diverged draws with {level} Wilson band{miss}", fontsize=8.5)
            for k, (unit, ps) in enumerate(pair_groups.items()):
                a = ax[len(groups) + 1 + k, j]
                pk = p[p["axis"] == key]
                for A, B in ps:
                    d = pk[(pk["scheme_a"] == A) & (pk["scheme_b"] == B)].sort_values("bin")
                    if d.empty:
                        continue
                    ls = LINESTYLES[study.schemes.index(B) % len(LINESTYLES)]
                    _bands(
                        a,
                        d["x"].to_numpy(float),
                        d["mean_diff"],
                        d["mean_diff_ci_low"],
                        d["mean_diff_ci_high"],
                        colors[A],
                        label=f"{A} - {B}",
                        ls=ls,
                        marker="s",
                    )
                a.axhline(0.0, color="k", lw=0.9)
                a.set_ylabel(with_unit(f"{metric} A - B", unit))
                a.set_title(
                    f"paired difference per bin, mean with {level} interval "
                    "(< 0: A better; colour of A, line of B)",
                    fontsize=8.5,
                )
                a.legend(loc="best", fontsize=7)
            note = bins_note(ck, key, manifest)
            xl = severity_label(key, manifest)
            ax[-1, j].set_xlabel(textwrap.fill(xl, 70) + "\n" + textwrap.fill(note, 80))
        handles, labels = ax[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside right upper", title="scheme")
        fig.suptitle(study.title(f"degradation of {metric} with the severity"))
    return fig


def margin_figure(margins: pd.DataFrame, pass_rates: pd.DataFrame, study: Study, manifest: dict):
    """Per requirement and severity axis: each scheme's pass rate per bin with its Wilson
    interval (points), the isotonic fit's mean per bin (steps), the probability p (dashed)
    and the margin with its interval (vertical line with gid "margin:<axis>:<scheme>", and a
    band)."""
    m = margins[margins["status"] != "no severity axis"] if margins is not None else margins
    panels = [] if m is None else list(dict.fromkeys(zip(m["requirement"], m["axis"], strict=True)))
    colors = style.scheme_colors(study.schemes)
    level = f"{100 * manifest.get('confidence', 0.95):g} %"
    cols = min(2, max(1, len(panels)))
    rows = -(-max(1, len(panels)) // cols)
    with style.context():
        fig = Figure(figsize=(max(10.5, 6.4 * cols + 2.6), 4.4 * rows), layout="constrained")
        ax = fig.subplots(rows, cols, squeeze=False)
        flat = list(ax.flat)
        for a, (req, key) in zip(flat, panels, strict=False):
            g = m[(m["requirement"] == req) & (m["axis"] == key)]
            p_req = float(g["p"].iloc[0])
            for r in g.to_dict("records"):
                s, col = r["scheme"], colors[r["scheme"]]
                pr = pass_rates[
                    (pass_rates["requirement"] == req)
                    & (pass_rates["axis"] == key)
                    & (pass_rates["scheme"] == s)
                ].sort_values("bin")
                err = [
                    pr["pass_rate"] - pr["pass_rate_ci_low"],
                    pr["pass_rate_ci_high"] - pr["pass_rate"],
                ]
                a.errorbar(
                    pr["x"],
                    pr["pass_rate"],
                    yerr=err,
                    fmt="o",
                    ms=3.5,
                    color=col,
                    capsize=2,
                    lw=0.9,
                    label=s,
                )
                a.step(pr["x"], pr["fitted"], where="mid", color=col, lw=1.2)
                if r["status"] == "margin":
                    a.axvline(r["margin"], color=col, lw=1.0, ls="-.", gid=f"margin:{key}:{s}")
                    lo, hi = r["margin_ci_low"], r["margin_ci_high"]
                    if np.isfinite(lo) and np.isfinite(hi):
                        a.axvspan(lo, hi, color=col, alpha=0.15, lw=0)
            a.axhline(p_req, color="0.3", ls="--", lw=1.0, label=f"p = {p_req:g}")
            a.set_ylim(-0.03, 1.03)
            a.set(ylabel=f"P({req})", xlabel=textwrap.fill(severity_label(key, manifest), 60))
            a.set_title(
                f"{req} with p = {p_req:g}: pass rate per bin ({level} Wilson), isotonic "
                f"fit (steps), margin ({level} band)",
                fontsize=8.5,
            )
        for a in flat[len(panels) :]:
            a.set_axis_off()
        if not panels:
            flat[0].text(
                0.5,
                0.5,
                "no requirement with a severity axis",
                ha="center",
                va="center",
                transform=flat[0].transAxes,
            )
        else:
            handles, labels = flat[0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="outside right upper")
        fig.suptitle(study.title("tolerance margins: how far each scheme meets its requirement"))
    return fig
