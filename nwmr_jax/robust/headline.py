"""Headline sentences: the result of a sweep in words, with units and intervals.

Generated from a sweep's tables (margins, paired, curves, summary: the pooled rows) in this
order, each sentence saying only what its intervals support:

1. per requirement and severity axis, how far each scheme keeps the requirement: "pos_max <=
   0.15 m with 95 % probability: mfc_ipid keeps it up to w_a = 0.775 [0.774, 0.780]; ...",
   over the whole drawn range, or misses it from the smallest drawn severity; the scheme
   whose margin interval lies above every other's is named as tolerating the most; without a
   severity axis, the pass rate of each scheme;
2. per pair of schemes, on the first plot metric: "A beats B on pos_rmse in 93.0 % [91.7,
   94.2] of draws, by 0.62 mm [0.59, 0.65] on average" where the mean difference's interval
   excludes 0 (the winner is the scheme with the lower mean; a win rate whose interval
   contains 50 % is said to be unresolved), "unresolved" where it contains 0, and "no
   interval" without bootstrap;
3. per severity axis, the first plot metric's mean in the lowest and the highest bin per
   scheme: "rises" / "falls" where the two intervals do not overlap, else "no resolved
   change";
4. each scheme that diverged in some draws, with the Wilson interval of its rate.

Values in m, rad or s below 0.1 are given in mm, mrad or ms; an interval is written with as
many decimals as its width needs for one or two significant digits.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from .. import stats
from ..study import study_from_manifest

PAIR_LIMIT = 6  # pair sentences at most (the rest: paired.csv)
SCALED = {"m": ("mm", 1e3), "rad": ("mrad", 1e3), "s": ("ms", 1e3)}


def _finite(*xs) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


def decimals(width: float, value: float | None = None) -> int:
    """Decimals that show an interval of `width` to one or two significant digits (without
    an interval, three significant digits of `value`)."""
    if _finite(width) and width > 0:
        return int(min(6, max(0, -math.floor(math.log10(width)))))
    if value is not None and _finite(value) and value != 0:
        return int(min(6, max(0, 2 - math.floor(math.log10(abs(value))))))
    return 2


def interval_decimals(v: float, lo: float, hi: float) -> int:
    """`decimals(hi - lo)`, plus up to two where the value would print as an end of its
    interval that it is not (0.719 [0.7186, 0.731] is not "0.72 [0.72, 0.73]")."""
    d = decimals(hi - lo, v)
    for _ in range(2):
        same = any(f"{v:.{d}f}" == f"{x:.{d}f}" and v != x for x in (lo, hi))
        if not same:
            break
        d += 1
    return d


def quantity(v: float, lo: float, hi: float, unit: str | None) -> str:
    """`v [lo, hi] unit`, in mm / mrad / ms where the values are below 0.1 of m / rad / s."""
    unit = unit or ""
    scale = 1.0
    big = max(abs(x) for x in (v, lo, hi) if _finite(x)) if _finite(v) else 0.0
    if unit in SCALED and big < 0.1:
        unit, scale = SCALED[unit]
    v, lo, hi = v * scale, lo * scale, hi * scale
    tail = f" {unit}" if unit else ""
    if not _finite(lo, hi):
        return f"{v:.{decimals(math.nan, v)}f}{tail} (no interval)"
    d = interval_decimals(v, lo, hi)
    return f"{v:.{d}f}{tail} [{lo:.{d}f}, {hi:.{d}f}]"


def percent(v: float, lo: float, hi: float) -> str:
    if not _finite(lo, hi):
        return f"{100 * v:.1f} % (no interval)"
    return f"{100 * v:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _short(key: str) -> str:
    return key.split(".")[-1]


def _bound(r, study) -> str:
    unit = study.unit(r["metric"], study.schemes[0]) or ""
    rel = "<=" if _truthy(r["upper"]) else ">="
    text = f"{r['metric']} {rel} {r['bound']:g}{f' {unit}' if unit else ''}"
    label = str(r["requirement"])
    default = f"{r['metric']} {rel} {r['bound']:g}"
    return text if label in (default, "", "nan") else f"{label} ({text})"


def _truthy(x) -> bool:
    return str(x).lower() in ("true", "1", "1.0")


def margin_sentences(margins: pd.DataFrame, manifest: dict) -> list[str]:
    """Part 1 of the module docstring."""
    study = study_from_manifest(manifest)
    units = manifest.get("drawn_units", {})
    out = []
    if margins is None or margins.empty:
        return out
    for (_req, axis), g in margins.groupby(["requirement", "axis"], sort=False):
        first = g.iloc[0]
        pct = f"{100 * first['p']:g} %"
        if not isinstance(axis, str) or axis == "" or first["status"] == "no severity axis":
            parts = [
                f"{r['scheme']} in "
                + percent(r["pass_rate"], r["pass_rate_ci_low"], r["pass_rate_ci_high"])
                for r in g.to_dict("records")
            ]
            out.append(f"{_bound(first, study)} holds in " + ", ".join(parts) + " of draws.")
            continue
        name, unit = _short(axis), units.get(axis, "")
        tail = f" {unit}" if unit else ""
        discrete = _discrete(manifest, axis)
        d = decimals((first["severity_max"] - first["severity_min"]) / 100.0)
        sev = (lambda x: f"{x:g}") if discrete else (lambda x, d=d: f"{x:.{d}f}")
        smin, smax = sev(first["severity_min"]), sev(first["severity_max"])
        clauses = []
        for r in g.to_dict("records"):
            lo, hi = r["margin_ci_low"], r["margin_ci_high"]
            dd = interval_decimals(r["margin"], lo, hi) if _finite(lo, hi) and hi > lo else d
            num = (lambda x: f"{x:g}") if discrete else (lambda x, dd=dd: f"{x:.{dd}f}")
            ci = f"[{num(lo)}, {num(hi)}]" if _finite(lo, hi) else "(no interval)"
            if r["status"] == "holds everywhere":
                what = f"keeps it over the whole drawn range ({name} up to {smax}{tail}"
                if _finite(lo) and lo < r["severity_max"]:
                    what += f"; margin interval {ci}"
                what += ")"
            elif str(r["status"]).startswith("fails"):
                what = f"misses it from the smallest drawn {name} ({smin}{tail}"
                if _finite(hi) and hi > r["severity_min"]:
                    what += f"; margin interval {ci}"
                what += ")"
            else:
                what = f"keeps it up to {name} = {num(r['margin'])}{tail} {ci}"
            clauses.append(f"{r['scheme']} {what}")
        text = f"{_bound(first, study)} with {pct} probability: " + "; ".join(clauses)
        out.append(text + ".")
        best = _best(g)
        if best is not None:
            out.append(
                f"{best} tolerates the largest {name} under {_bound(first, study)}: its "
                "interval lies above every other scheme's."
            )
    return out


def _discrete(manifest: dict, axis: str) -> bool:
    return any(a["key"] == axis and a.get("discrete") for a in manifest.get("severity", []))


def _best(g: pd.DataFrame) -> str | None:
    """The scheme whose margin interval lies above every other scheme's, if one does."""
    if len(g) < 2:
        return None
    rows = g.to_dict("records")
    if not all(_finite(r["margin_ci_low"], r["margin_ci_high"]) for r in rows):
        return None
    top = max(rows, key=lambda r: r["margin"])
    if str(top["status"]).startswith("fails"):
        return None
    others = [r for r in rows if r is not top]
    if all(top["margin_ci_low"] > r["margin_ci_high"] for r in others):
        return str(top["scheme"])
    return None


def pair_sentences(paired: pd.DataFrame, manifest: dict) -> list[str]:
    """Part 2 of the module docstring."""
    study = study_from_manifest(manifest)
    metrics = list((manifest.get("plots") or {}).get("metrics") or [])
    if paired is None or paired.empty or not metrics:
        return []
    p = stats.pooled_rows(paired)
    m = metrics[0]
    out = []
    for r in p[p["metric"] == m].to_dict("records")[:PAIR_LIMIT]:
        a, b = r["scheme_a"], r["scheme_b"]
        if not study.comparable(m, a, b):
            continue
        unit = study.unit(m, a)
        d, lo, hi = r["mean_diff"], r["mean_diff_ci_low"], r["mean_diff_ci_high"]
        w, wlo, whi = r["win_rate_a"], r["win_rate_ci_low"], r["win_rate_ci_high"]
        if not _finite(d):
            continue
        if not _finite(lo, hi):
            out.append(
                f"{a} vs {b} on {m}: mean difference {quantity(d, lo, hi, unit)}, "
                "not resolved (no interval: bootstrap = 0)."
            )
            continue
        if lo <= 0.0 <= hi:
            out.append(
                f"{a} vs {b} on {m}: unresolved (mean difference {a} - {b} = "
                f"{quantity(d, lo, hi, unit)} contains 0; {a} beats {b} in "
                f"{percent(w, wlo, whi)} of draws)."
            )
            continue
        if d > 0:  # B is lower on average: say it from B's side
            a, b, w, wlo, whi = b, a, 1.0 - w, 1.0 - whi, 1.0 - wlo
        by = quantity(abs(d), min(abs(lo), abs(hi)), max(abs(lo), abs(hi)), unit)
        win = percent(w, wlo, whi)
        if wlo > 0.5:
            out.append(f"{a} beats {b} on {m} in {win} of draws, by {by} on average.")
        elif whi < 0.5:
            out.append(
                f"{a} is lower on {m} by {by} on average, but beats {b} in only {win} of "
                "draws (a few large differences carry the mean)."
            )
        else:
            out.append(
                f"{a} is lower on {m} by {by} on average; who wins more draws is "
                f"unresolved ({a} beats {b} in {win})."
            )
    return out


def curve_sentences(curves: pd.DataFrame, manifest: dict) -> list[str]:
    """Part 3 of the module docstring."""
    study = study_from_manifest(manifest)
    metrics = list((manifest.get("plots") or {}).get("metrics") or [])
    if curves is None or curves.empty or not metrics:
        return []
    m = metrics[0]
    units = manifest.get("drawn_units", {})
    out = []
    for axis, g in curves[curves["metric"] == m].groupby("axis", sort=False):
        bins = sorted(set(g["bin"]))
        if len(bins) < 2:
            continue
        first, last = g[g["bin"] == bins[0]], g[g["bin"] == bins[-1]]
        name, unit = _short(axis), units.get(axis, "")
        span = float(g["hi"].max() - g["lo"].min())
        d = decimals(span / 100.0)

        def where(rows, d=d) -> str:
            r = rows.iloc[0]
            lo, hi = r["lo"], r["hi"]
            return f"{lo:g}" if lo == hi else f"{lo:.{d}f}-{hi:.{d}f}"

        parts = []
        for s in manifest["schemes"]:
            a, z = first[first["scheme"] == s], last[last["scheme"] == s]
            if a.empty or z.empty:
                continue
            a, z = a.iloc[0], z.iloc[0]
            u = study.unit(m, s)
            qa = quantity(a["mean"], a["mean_ci_low"], a["mean_ci_high"], u)
            qz = quantity(z["mean"], z["mean_ci_low"], z["mean_ci_high"], u)
            if not _finite(a["mean_ci_low"], z["mean_ci_low"]):
                parts.append(f"{s} {qa} -> {qz} (no interval)")
            elif z["mean_ci_low"] > a["mean_ci_high"]:
                parts.append(f"{s} rises from {qa} to {qz}")
            elif z["mean_ci_high"] < a["mean_ci_low"]:
                parts.append(f"{s} falls from {qa} to {qz}")
            else:
                parts.append(f"{s} shows no resolved change ({qa}, {qz})")
        tail = f" {unit}" if unit else ""
        if parts:
            out.append(
                f"From the lowest to the highest bin of {name} ({where(first)} to "
                f"{where(last)}{tail}), mean {m}: " + "; ".join(parts) + "."
            )
    return out


def divergence_sentences(summary: pd.DataFrame, manifest: dict) -> list[str]:
    """Part 4 of the module docstring."""
    if summary is None or summary.empty:
        return []
    s = stats.pooled_rows(summary).drop_duplicates("scheme")
    out = []
    for r in s.to_dict("records"):
        if r["n_diverged"] > 0:
            rate = percent(r["failure_rate"], r["failure_rate_ci_low"], r["failure_rate_ci_high"])
            out.append(
                f"{r['scheme']} diverged in {int(r['n_diverged'])} of {int(r['n_draws'])}"
                f" draws ({rate})."
            )
    return out


def sentences(manifest: dict, summary=None, paired=None, curves=None, margins=None) -> list[str]:
    """Every headline sentence of a sweep, in the order of the module docstring."""
    return [
        *margin_sentences(margins, manifest),
        *pair_sentences(paired, manifest),
        *curve_sentences(curves, manifest),
        *divergence_sentences(summary, manifest),
    ]


def from_folder(out) -> list[str]:
    """The headline of the sweep folder `out`, from its files."""
    out = Path(out)
    man = json.loads((out / "manifest.json").read_text())

    def read(name):
        return pd.read_csv(out / name) if (out / name).is_file() else None

    return sentences(
        man, read("summary.csv"), read("paired.csv"), read("curves.csv"), read("margins.csv")
    )
