"""The printed summaries of runs, sweeps and tunes, as text (what `nwmr` prints at the end).

Read from a study's files (summary.csv, paired.csv, detection_summary.csv, margins.csv,
curves.csv and manifest.json), so the command line, a notebook and the report print the same
numbers with the same units. A sweep's summary opens with the headline sentences
(`robust.headline`) and ends with the tolerance margins; with grid axes, the pooled tables
are followed by the same tables per grid cell.
"""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import pandas as pd

from . import metrics as met
from .robust import report as robust_report
from .stats import cell_rows, pooled_rows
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
        [s, met.unit(f"{s}_max") or "", *(f"{metrics[f'{s}_{k}']:.5g}" for k in met.STATS)]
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
    s = with_units(pooled_rows(pd.read_csv(out / "summary.csv")), _study(out))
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
    p = with_units(pooled_rows(pd.read_csv(out / "paired.csv")), study)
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


def _cell(r, keys) -> str:
    return ", ".join(f"{k.split('.')[-1]}={r[k]:g}" for k in keys)


def cell_tables(out: Path, metrics) -> str:
    """Per grid cell (the grid values first): the summary of the plot metrics and, with two
    or more schemes, the paired mean differences; '' without grid axes."""
    man = json.loads((out / "manifest.json").read_text())
    keys = list(man.get("grid_keys") or [])
    if not keys:
        return ""
    study = _study(out)
    s = cell_rows(pd.read_csv(out / "summary.csv"))
    s = s[s.metric.isin(list(metrics))]
    rows = []
    for r in s.to_dict("records"):
        rows.append(
            [
                _cell(r, keys),
                r["scheme"],
                r["metric"],
                study.unit(r["metric"], r["scheme"]) or "",
                f"{r['mean']:.4g}",
                f"{r['p50']:.4g}",
                f"{r['p95']:.4g}",
                f"{r['cvar95']:.4g}",
                f"{r['failure_rate']:.2%}",
            ]
        )
    head = ["cell", "scheme", "metric", "unit", "mean", "p50", "p95", "cvar95", "fail"]
    parts = [
        "per grid cell (summary.csv, pooled = False):",
        text_table(head, rows, "llllrrrrr", sep="  "),
    ]
    if len(man["schemes"]) >= 2:
        p = cell_rows(pd.read_csv(out / "paired.csv"))
        p = p[p.metric.isin(list(metrics))]
        rows = []
        for r in p.to_dict("records"):
            if not study.comparable(r["metric"], r["scheme_a"], r["scheme_b"]):
                continue
            rows.append(
                [
                    _cell(r, keys),
                    f"{r['scheme_a']} - {r['scheme_b']}",
                    r["metric"],
                    f"{r['win_rate_a']:.3f} [{r['win_rate_ci_low']:.3f}, "
                    f"{r['win_rate_ci_high']:.3f}]",
                    f"{r['mean_diff']:.4g} [{r['mean_diff_ci_low']:.4g}, "
                    f"{r['mean_diff_ci_high']:.4g}]",
                    study.unit(r["metric"], r["scheme_a"]) or "",
                ]
            )
        head = ["cell", "A - B", "metric", "win rate A [CI]", "mean A - B [CI]", "unit"]
        parts += [
            "\npaired comparison per grid cell (paired.csv, pooled = False):",
            text_table(head, rows, "llllll", sep="  "),
        ]
    return "\n".join(parts)


def headline_text(out: Path) -> str:
    """The headline sentences as a bulleted paragraph ('' when there are none)."""
    lines = robust_report.headline(out)
    if not lines:
        return ""
    items = [textwrap.fill(x, 100, initial_indent="- ", subsequent_indent="  ") for x in lines]
    return "headline (from margins.csv, paired.csv, curves.csv, summary.csv):\n" + "\n".join(items)


def study_summary(out: Path, metrics) -> str:
    """What `nwmr sweep` prints at the end: the headline sentences, the summary table (and
    per grid cell), the detection operating points (with [detection]), with two or more
    schemes the paired comparison, and the tolerance margins (with requirements)."""
    man = json.loads((out / "manifest.json").read_text())
    parts = []
    head = headline_text(out)
    if head:
        parts.append(head + "\n")
    parts.append(sweep_table(out, metrics))
    if man.get("detection"):
        parts.append(detection_lines(out, man["detection"]))
    if len(man["schemes"]) >= 2:
        parts.append("\n" + paired_table(out, metrics))
    cells = cell_tables(out, metrics)
    if cells:
        parts.append("\n" + cells)
    margins = robust_report.text_margins(out)
    if margins:
        parts.append("\n" + margins)
    return "\n".join(parts)


# --- worst-case search and Sobol indices (robust/) -------------------------------------------


def _value(x: float, unit: str) -> str:
    if x != x:
        return "nan"
    if x in (math.inf, -math.inf):
        return "diverged"
    return f"{x:.4g} {unit}".rstrip()


def worst_lines(out: Path) -> str:
    """What `nwmr worst` prints: a line per scheme with the worst objective found, what random
    sampling of the box found with as many simulations, and where (worst.csv)."""
    man = json.loads((out / "manifest.json").read_text())
    t = pd.read_csv(out / "worst.csv")
    study = study_from_manifest({**man, "n_total": 0})
    o, s = man["objective"], man["settings"]
    what = f"margin of {o['label']}" if o["requirement"] else o["metric"]
    worse = "lower" if o["requirement"] else "higher"
    rows = [
        f"worst case of {what} ({worse} is worse) in the box of {len(man['drawn'])} drawn "
        f"keys, {s['budget']} simulations per scheme for the search and for random sampling "
        "(worst.csv):"
    ]
    width = max(len(x) for x in t.scheme) + 2
    for r in t.to_dict("records"):
        unit = study.unit(o["metric"], r["scheme"]) or ""
        found = "diverged" if r["diverged"] else _value(r["worst"], unit)
        rand = "diverged" if r["random_diverged"] else _value(r["random_worst"], unit)
        if r["diverged"] and r["random_diverged"]:
            verdict = "a tie: both found a diverged draw"
        elif r["search_wins"]:
            verdict = f"search worse by {_value(r['worse_than_random_by'], unit)}"
        else:
            verdict = "random sampling found a case as bad or worse"
        point = ", ".join(f"{k}={r[k]:.4g}" for k in man["drawn"])
        rows.append(
            f"  {r['scheme']:<{width}}{found} (random {rand}: {verdict}; {r['found_by']}, "
            f"{int(r['evaluations'])} runs) at {point}: worst_{r['scheme']}.toml"
        )
    return "\n".join(rows)


def sobol_lines(out: Path) -> str:
    """What a Sobol sweep prints: per scheme and metric the drawn keys by total index, each
    with its total and first-order index and their intervals, then the keys whose total
    index's interval holds 0, as "no effect resolved" (sobol.csv)."""
    man = json.loads((out / "manifest.json").read_text())
    t = pd.read_csv(out / "sobol.csv")
    s = man["sobol"]
    rows = [
        f"Sobol indices (sobol.csv): base sample {s['n_base']}, {s['runs_per_scheme']} runs per "
        f"scheme, {100 * s['confidence']:g} % intervals; keys by total index ST (S1: alone)"
    ]
    for (scheme, metric), d in t.groupby(["scheme", "metric"], sort=False):
        if d["ST"].isna().all():
            why = (
                f"{int(d.n_diverged.iloc[0])} rows diverged"
                if d.n_diverged.iloc[0]
                else ("no spread")
            )
            rows.append(f"  {scheme} {metric}: undefined ({why})")
            continue
        d = d.sort_values("ST", ascending=False)
        parts = [
            f"{r.key} ST {r.ST:.3g} [{r.ST_low:.3g}, {r.ST_high:.3g}] S1 {r.S1:.3g} "
            f"[{r.S1_low:.3g}, {r.S1_high:.3g}]"
            for r in d.itertuples()
            if r.ST_low > 0
        ]
        none = [r.key for r in d.itertuples() if not r.ST_low > 0]
        if none:  # a total index whose interval holds 0: no effect is resolved
            parts.append(f"no effect resolved: {', '.join(none)}")
        rows.append(f"  {scheme} {metric}: " + "; ".join(parts))
    return "\n".join(rows)
