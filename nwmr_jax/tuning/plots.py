"""Figures of `nwmr tune`: the objective's history and before/after comparisons, returned as
Figure objects (`output.write_outputs` saves them with `results.save_figure`).

Imported only by `tune.write_outputs` (the CLI's path), never by the jitted core; no backend
is chosen here.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import jax
import numpy as np
import pandas as pd

from .. import style
from ..plots import INPUT_LABELS, run_info
from ..results import signals_frame
from ..sim import make_rollout


def tune_figures(spec, tuned_cfg, hist: pd.DataFrame) -> Iterator[tuple[str, Any]]:
    """(file name, Figure): `history.png` (objective and gains per step) and `compare.png`
    (the base scenario's run with the start and the tuned gains, and each objective term
    before and after)."""
    yield "history.png", history_figure(spec, hist)
    yield "compare.png", compare_figure(spec, tuned_cfg, hist)


START, TUNED = style.color(0), style.color(1)  # the start and the tuned gains, everywhere
# every legend below its axes: none covers a curve, a limit line or a bar
BELOW = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.2), "ncol": 2, "fontsize": 7}


def phase_starts(hist: pd.DataFrame) -> list[tuple[float, str]]:
    """(step, label) where a phase begins after the first: a CMA-ES restart, the polish."""
    out = []
    phase = hist["phase"].astype(str).tolist()
    restart = hist["restart"].fillna(0).astype(int).tolist() if "restart" in hist else None
    for i in range(1, len(hist)):
        if phase[i] != phase[i - 1]:
            out.append((float(hist.step.iloc[i]), phase[i]))
        elif restart is not None and restart[i] != restart[i - 1]:
            out.append((float(hist.step.iloc[i]), f"restart {restart[i]}"))
    return out


def history_figure(spec, hist: pd.DataFrame):
    """The objective (accepted steps, the best marked, rejected steps as thin lines) and the
    gains relative to their start, per step; a dashed line where a phase begins (CMA-ES's
    restarts, the polish). The legends sit below the axes, so they never cover a curve."""
    with style.context():
        fig, ax = style.figure(1, 2, height=4.6)
        a, b = ax[0]
        ok = hist[hist.accepted.astype(bool)]
        bad = hist[~hist.accepted.astype(bool)]
        a.plot(ok.step, ok.objective, ".-", color=START, lw=1, ms=3, label="objective")
        best = ok.loc[ok.objective.idxmin()]
        a.plot([best.step], [best.objective], "*", color=TUNED, ms=10,
               label=f"best (step {int(best.step)})")  # fmt: skip
        for s in bad.step:
            a.axvline(s, color=style.LIMIT, lw=0.8, alpha=0.5)
        if len(bad):
            a.plot([], [], color=style.LIMIT, lw=0.8, label=f"rejected ({len(bad)}: non-finite)")
        starts = phase_starts(hist)
        for i, (step, label) in enumerate(starts):
            for axis in (a, b):
                axis.axvline(step - 0.5, color=style.REFERENCE, ls="--", lw=1)
            a.annotate(label, (step - 0.5, 1.0), xycoords=("data", "axes fraction"),
                       xytext=(2, -2 - 10 * (i % 3)), textcoords="offset points",
                       ha="left", va="top", fontsize=7, color=style.REFERENCE)  # fmt: skip
        if (ok.objective > 0).all():
            a.set_yscale("log")
        title = " + ".join(f"{w:g} {m}" for m, w in spec.objective.items())
        a.set(xlabel="step", ylabel="J", title=f"J = {title}")
        a.legend(**{**BELOW, "ncol": 3})
        for i, k in enumerate(spec.keys):
            x0 = hist[k].iloc[0]
            b.plot(hist.step, hist[k] / x0 if x0 else hist[k], color=style.color(i), label=k)
        many = f" ({len(spec.keys)} gains, one colour each)" if len(spec.keys) > 12 else ""
        b.set(xlabel="step", ylabel="gain / start", title=f"gains relative to their start{many}")
        if (hist[list(spec.keys)] > 0).all().all():
            b.set_yscale("log")
        if len(spec.keys) <= 12:
            b.legend(**{**BELOW, "ncol": 3})
        fig.suptitle(f"{spec.config.spec.scheme}: {spec.source} ({spec.n_total} draw(s))")
    return fig


def compare_figure(spec, tuned_cfg, hist: pd.DataFrame):
    rollout = jax.jit(make_rollout(spec.config.spec, record=True))
    before = signals_frame(rollout(spec.config.scenario)[1])
    after = signals_frame(rollout(tuned_cfg.scenario)[1])
    info = run_info(spec.config)
    l1, unit1, l2, unit2 = INPUT_LABELS[info.inputs]
    runs = ((before, START, "start gains"), (after, TUNED, "tuned gains"))
    with style.context():
        fig, ax = style.figure(2, 3, width=15, height=9)
        a = ax[0, 0]
        a.plot(before.x_ref, before.y_ref, "--", color=style.REFERENCE, lw=1, label="reference")
        for df, c, lab in runs:
            a.plot(df.x, df.y, color=c, lw=1, label=lab)
        a.set(xlabel="x [m]", ylabel="y [m]", title="path (base scenario)")
        a.set_aspect("equal", adjustable="datalim")
        a.legend(**BELOW)
        a = ax[0, 1]
        for df, c, lab in runs:
            a.semilogy(df.t, np.hypot(df.x_e, df.y_e) + 1e-12, color=c, lw=1, label=lab)
        a.set(xlabel="t [s]", ylabel="|(x_e, y_e)| [m]", title="position error")
        a.legend(**BELOW)
        a = ax[0, 2]
        for df, c, lab in runs:
            a.plot(df.t, df.theta_e, color=c, lw=1, label=lab)
        a.set(xlabel="t [s]", ylabel=r"$\theta_e$ [rad]", title="heading error")
        a.legend(**BELOW)
        for a, col, lab, unit, lim in (
            (ax[1, 0], "u1", l1, unit1, info.limits[0]),
            (ax[1, 1], "u2", l2, unit2, info.limits[1]),
        ):
            for df, c, name in runs:
                a.plot(df.t, df[col], color=c, lw=0.8, label=name)
            a.axhline(lim, color=style.LIMIT, ls="--", lw=1.0, label=f"limit +-{lim:g} {unit}")
            a.axhline(-lim, color=style.LIMIT, ls="--", lw=1.0)
            a.set(xlabel="t [s]", ylabel=f"{lab} [{unit}]", title=f"input {col} (after saturation)")
            a.legend(**BELOW)
        a = ax[1, 2]
        ok = hist[hist.accepted.astype(bool)]
        best = ok.loc[ok.objective.idxmin()]
        terms = list(spec.objective)
        pos = np.arange(len(terms))
        w = spec.objective
        first = [w[m] * hist[f"term.{m}"].iloc[0] for m in terms]
        last = [w[m] * best[f"term.{m}"] for m in terms]
        a.bar(pos - 0.2, first, 0.4, color=START, label=f"start: J = {hist.objective.iloc[0]:.4g}")
        a.bar(pos + 0.2, last, 0.4, color=TUNED, label=f"tuned: J = {best.objective:.4g}")
        a.set_xticks(pos, [f"{w[m]:g} {m}" for m in terms])
        a.set(ylabel="contribution to J (weight x metric)",
              title=f"objective terms, mean over {spec.n_total} draw(s)")  # fmt: skip
        a.legend(**BELOW)
        horizon = spec.config.spec.horizon
        fig.suptitle(f"{spec.config.spec.scheme}: {spec.source} (base scenario, {horizon:g} s)")
    return fig
