"""Figures of `nwmr tune`: the objective's history and before/after comparisons.

Imported only by `tune.write_outputs` (the CLI's path), never by the jitted core.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..results import save_figure  # noqa: E402


def tune_figures(spec, tuned_cfg, hist: pd.DataFrame, out: str | Path) -> list[Path]:
    """`history.png` (objective and gains per step) and `compare.png` (the base scenario's
    run with the start and the tuned gains, and each objective term before and after)."""
    out = Path(out)
    return [
        history_figure(spec, hist, out / "history.png"),
        compare_figure(spec, tuned_cfg, hist, out / "compare.png"),
    ]


def history_figure(spec, hist: pd.DataFrame, path: Path) -> Path:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ok = hist[hist.accepted.astype(bool)]
    bad = hist[~hist.accepted.astype(bool)]
    a.plot(ok.step, ok.objective, "C0.-", lw=1, ms=3, label="objective")
    best = ok.loc[ok.objective.idxmin()]
    a.plot([best.step], [best.objective], "C3*", ms=10, label=f"best (step {int(best.step)})")
    for s in bad.step:
        a.axvline(s, color="C3", lw=0.8, alpha=0.5)
    if len(bad):
        a.plot([], [], color="C3", lw=0.8, label=f"rejected ({len(bad)}: non-finite)")
    if (ok.objective > 0).all():
        a.set_yscale("log")
    a.set(
        xlabel="step", ylabel="J", title=" + ".join(f"{w:g} {m}" for m, w in spec.objective.items())
    )
    a.legend(loc="best", fontsize=8)
    a.grid(alpha=0.3)
    for i, k in enumerate(spec.keys):
        x0 = hist[k].iloc[0]
        b.plot(hist.step, hist[k] / x0 if x0 else hist[k], f"C{i}", label=k)
    b.set(xlabel="step", ylabel="gain / start", title="gains relative to their start")
    if (hist[list(spec.keys)] > 0).all().all():
        b.set_yscale("log")
    b.legend(loc="best", fontsize=8)
    b.grid(alpha=0.3)
    return save_figure(fig, path)


def compare_figure(spec, tuned_cfg, hist: pd.DataFrame, path: Path) -> Path:
    import jax

    from ..results import signals_frame
    from ..sim import make_rollout

    rollout = jax.jit(make_rollout(spec.config.spec, record=True))
    before = signals_frame(rollout(spec.config.scenario)[1])
    after = signals_frame(rollout(tuned_cfg.scenario)[1])
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    a = ax[0, 0]
    a.plot(before.x_ref, before.y_ref, "k--", lw=1, label="reference")
    a.plot(before.x, before.y, "C0", lw=1, label="start gains")
    a.plot(after.x, after.y, "C3", lw=1, label="tuned gains")
    a.set(xlabel="x [m]", ylabel="y [m]", title="path (base scenario)")
    a.axis("equal")
    a.legend(loc="best", fontsize=8)
    a = ax[0, 1]
    for df, c, lab in ((before, "C0", "start"), (after, "C3", "tuned")):
        a.semilogy(df.t, np.hypot(df.x_e, df.y_e) + 1e-12, c, lw=1, label=lab)
    a.set(xlabel="t [s]", ylabel="|(x_e, y_e)| [m]", title="position error")
    a.legend(loc="best", fontsize=8)
    a.grid(alpha=0.3)
    a = ax[1, 0]
    for df, c, lab in ((before, "C0", "start"), (after, "C3", "tuned")):
        a.plot(df.t, df.u1, c, lw=0.8, label=f"$u_1$ {lab}")
        a.plot(df.t, df.u2, c, lw=0.8, ls="--", label=f"$u_2$ {lab}")
    a.set(xlabel="t [s]", title="inputs (after saturation)")
    a.legend(loc="best", fontsize=8, ncol=2)
    a.grid(alpha=0.3)
    a = ax[1, 1]
    ok = hist[hist.accepted.astype(bool)]
    best = ok.loc[ok.objective.idxmin()]
    terms = list(spec.objective)
    pos = np.arange(len(terms))
    w = spec.objective
    first = [w[m] * hist[f"term.{m}"].iloc[0] for m in terms]
    last = [w[m] * best[f"term.{m}"] for m in terms]
    a.bar(pos - 0.2, first, 0.4, color="C0", label=f"start: J = {hist.objective.iloc[0]:.4g}")
    a.bar(pos + 0.2, last, 0.4, color="C3", label=f"tuned: J = {best.objective:.4g}")
    a.set_xticks(pos, [f"{w[m]:g} {m}" for m in terms])
    a.set(title=f"weighted objective terms, mean over {spec.n_total} draw(s)")
    a.legend(loc="best", fontsize=8)
    a.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{spec.config.spec.scheme}: {spec.source}")
    return save_figure(fig, path)
