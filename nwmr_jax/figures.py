"""The figures of a finished sweep, as (file name, Figure) pairs and as PNG files in its folder.

Built from a sweep result's verified tables (`sweep.SweepResult`, read with its checksums
checked), so that `nwmr sweep`, `nwmr plot` and a notebook draw the same figures.
"""

from __future__ import annotations

from pathlib import Path

from . import plots
from .results import save_figure
from .stats import pooled_rows
from .study import study_from_manifest


def sweep_figure_set(res, metrics=None, bins: int | None = None) -> list[tuple[str, object]]:
    """Every figure of sweep result `res` (a `SweepResult`): per metric (default: the spec's
    plot metrics) its distribution, drawn-value, paired and forest figures (of the pooled
    rows), then with [detection] the ROC and delay figures of each watched estimate, then with
    a severity axis the degradation curve of each curve metric and with requirements the
    tolerance margins (`robust.plots`)."""
    man = res.manifest
    metrics = list(metrics or man["plots"]["metrics"])
    bins = bins or man["plots"]["bins"]
    study = study_from_manifest(man)
    paired = pooled_rows(res.paired)
    figs = list(plots.sweep_figures(res.draws, paired, res.sensitivity, study, metrics, bins))
    det = man.get("detection")
    if det and res.detection is not None:
        by = det["by"]
        for est in dict.fromkeys(e for es in det["estimates"].values() for e in es):
            fig = plots.roc_figure(res.detection, res.detection_summary, est, by, study)
            figs.append((f"roc_{est}.png", fig))
            fig = plots.delay_figure(
                res.draws, res.detection, res.detection_summary, est, by, study
            )
            figs.append((f"delay_{est}.png", fig))
    if res.curves_table is not None and len(res.curves_table):
        for m in dict.fromkeys(res.curves_table["metric"]):
            figs.append((f"curve_{m}.png", res.curve_figure(m)))
    if res.margins_table is not None and res.pass_rates is not None and len(res.pass_rates):
        figs.append(("margins.png", res.margin_figure()))
    return figs


def write_sweep_figures(res, out: str | Path, metrics=None, bins: int | None = None) -> list:
    """Write `sweep_figure_set(res, ...)` into folder `out` (each PNG atomically); the paths."""
    out = Path(out)
    return [save_figure(fig, out / name) for name, fig in sweep_figure_set(res, metrics, bins)]
