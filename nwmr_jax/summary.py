"""The printed summaries of runs, sweeps and tunes, as text (what `nwmr` prints at the end).

Read from a study's files (summary.csv, paired.csv, detection_summary.csv and manifest.json),
so the command line, a notebook and the report print the same numbers with the same units.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pandas as pd

from . import metrics as met
from .study import NOT_COMPARABLE, study_from_manifest, with_units
from .tables import text_table


def run_table(metrics: dict, t_settle: float | None = None, inputs: str | None = None) -> str:
    """`nwmr run`'s table: each error signal's statistics in the units of the signal (u: m or
    rad, the `u` column) and the window of `max` (t >= t_settle), then effort with its unit
    (`inputs`: what the plant's inputs are, `metrics.input_kind`) and the diverged flag."""
    signals = met.signals("com_iae" in metrics)
    units = {k: met.unit(f"pos_{k}").replace("m", "u") for k in met.STATS}  # in u, not m
    head = [f"{k} [{units[k]}]" + ("*" if k == "max" else "") for k in met.STATS]
    rows = [
        [s, met.SIGNAL_UNITS.get(s, ""), *(f"{metrics[f'{s}_{k}']:.5g}" for k in met.STATS)]
        for s in signals
    ]
    align = "ll" + "r" * len(met.STATS)
    table = text_table(["signal", "u", *head], rows, align, sep="   ")
    window = f" = {t_settle:g} s" if t_settle is not None else ""
    effort = f"{metrics['effort']:.5g}"
    unit = met.unit("effort", inputs)
    return (
        f"{table}\n* max over t >= t_settle{window} (metrics.t_settle)\n"
        f"effort = {effort}{f' {unit}' if unit else ''}   diverged = {bool(metrics['diverged'])}"
    )


def interval(lo: float, hi: float, fmt: str = ".4g") -> str:
    """An interval as "[lo, hi]", or "(no interval)" where it was not computed (bootstrap =
    0 leaves both ends NaN)."""
    if lo != lo or hi != hi:
        return "(no interval)"
    return f"[{lo:{fmt}}, {hi:{fmt}}]"


def _study(out: Path):
    return study_from_manifest(json.loads((out / "manifest.json").read_text()))


def detection_lines(out: Path, det: dict) -> str:
    """Per scheme (and grid cell) and estimate: the operating point at the target p_fa, the
    threshold in the unit of the estimate it watches."""
    ops = pd.read_csv(out / "detection_summary.csv")
    rows = [f"\ndetection at p_fa <= {det['target_pfa']:g} (detection_summary.csv):"]
    for r in ops.to_dict("records"):
        cell = ", ".join(f"{k}={r[k]:g}" for k in det["by"])
        head = f"  {r['scheme']}{f' [{cell}]' if cell else ''} {r['estimate']}:"
        if r["threshold"] != r["threshold"]:
            rows.append(f"{head} no grid threshold reaches the target (AUC {r['auc']:.3f})")
            continue
        unit = met.ESTIMATE_UNITS.get(r["estimate"], "")
        rows.append(
            f"{head} threshold {r['threshold']:.4g}{f' {unit}' if unit else ''}, p_fa "
            f"{r['p_fa']:.3f}, p_d {r['p_d']:.3f} "
            f"{interval(r['p_d_ci_low'], r['p_d_ci_high'], '.3f')}, delay median "
            f"{r['delay_median']:.3g} s, p95 {r['delay_p95']:.3g} s, AUC {r['auc']:.3f}"
        )
    return "\n".join(rows)


def sweep_table(out: Path, metrics) -> str:
    """The summary of the plot metrics, one row per scheme and metric, with its unit."""
    s = with_units(pd.read_csv(out / "summary.csv"), _study(out))
    s = s[s.metric.isin(list(metrics))]
    ws = max([6, *(len(x) for x in s.scheme)]) + 2
    wm = max([6, *(len(x) for x in s.metric)]) + 2
    wu = max([4, *(len(u) for u in s.unit)]) + 2
    head = (
        f"{'scheme':<{ws}}{'metric':<{wm}}{'unit':<{wu}}{'mean':>11}{'p50':>11}{'p95':>11}"
        f"{'cvar95':>11}{'fail':>8}"
    )
    rows = [head, "-" * len(head)]
    for r in s.itertuples():
        rows.append(
            f"{r.scheme:<{ws}}{r.metric:<{wm}}{r.unit:<{wu}}{r.mean:>11.4g}{r.p50:>11.4g}"
            f"{r.p95:>11.4g}{r.cvar95:>11.4g}{r.failure_rate:>8.2%}"
        )
    return "\n".join(rows)


def paired_table(out: Path, metrics) -> str:
    """Per pair and plot metric: the win rate of A and the mean difference A - B with their
    CIs (stats.paired's numbers; "(no interval)" with bootstrap = 0); pairs in different
    units are marked, not differenced; a note when the schemes drive different plants."""
    study = _study(out)
    p = with_units(pd.read_csv(out / "paired.csv"), study)
    p = p[p.metric.isin(list(metrics))]
    pairs = [f"{r.scheme_a} - {r.scheme_b}" for r in p.itertuples()]
    cells = []
    for r in p.itertuples():
        if r.unit.startswith(NOT_COMPARABLE):
            cells.append(None)
            continue
        win = f"{r.win_rate_a:.3f} {interval(r.win_rate_ci_low, r.win_rate_ci_high, '.3f')}"
        diff = f"{r.mean_diff:.4g} {interval(r.mean_diff_ci_low, r.mean_diff_ci_high)}"
        cells.append((win, diff))
    wp = max([4, *(len(x) for x in pairs)]) + 2
    wm = max([6, *(len(x) for x in p.metric)]) + 2
    ww = max([15, *(len(c[0]) for c in cells if c)]) + 2
    wd = max([15, *(len(c[1]) for c in cells if c)]) + 2
    head = f"{'A - B':<{wp}}{'metric':<{wm}}{'win rate A [CI]':<{ww}}{'mean A - B [CI]':<{wd}}unit"
    rows = ["paired comparison (< 0 and win rate > 0.5: A better)", head, "-" * len(head)]
    for r, pair, c in zip(p.itertuples(), pairs, cells, strict=True):
        if c is None:
            rows.append(f"{pair:<{wp}}{r.metric:<{wm}}{r.unit}")
            continue
        rows.append(f"{pair:<{wp}}{r.metric:<{wm}}{c[0]:<{ww}}{c[1]:<{wd}}{r.unit}".rstrip())
    note = study.plants_note()
    if note:
        rows.append(textwrap.fill(f"note: {note}", 100, subsequent_indent="  "))
    return "\n".join(rows)


def gain_table(gains: list[dict]) -> str:
    """The tuned gains (`manifest.json`'s "gains"): key, start, tuned value, unit."""
    rows = [[g["key"], f"{g['initial']:.6g}", f"{g['final']:.6g}", g["unit"]] for g in gains]
    return text_table(["gain", "start", "tuned", "unit"], rows, "lrrl", indent="  ")


def study_summary(out: Path, metrics) -> str:
    """What `nwmr sweep` prints at the end: the summary table, the detection operating points
    (with [detection]) and, with two or more schemes, the paired comparison."""
    man = json.loads((out / "manifest.json").read_text())
    parts = [sweep_table(out, metrics)]
    if man.get("detection"):
        parts.append(detection_lines(out, man["detection"]))
    if len(man["schemes"]) >= 2:
        parts.append("\n" + paired_table(out, metrics))
    return "\n".join(parts)
