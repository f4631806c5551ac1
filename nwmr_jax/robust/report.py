"""What the printed summary and `report.html` show of the robustness analysis, read from a
sweep folder's files: the headline sentences, the margins as rows (an interval in one cell,
"value [low, high]"), and the figures with a caption each."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from ..tables import text_table
from .headline import _short, from_folder, percent


def headline(out: str | Path) -> list[str]:
    """The headline sentences of sweep folder `out` (`headline.sentences`)."""
    return from_folder(out)


def _interval(v: float, lo: float, hi: float, d: int) -> str:
    if not math.isfinite(v):
        return ""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{v:.{d}f} (no interval)"
    return f"{v:.{d}f} [{lo:.{d}f}, {hi:.{d}f}]"


def margin_rows(out: str | Path) -> pd.DataFrame | None:
    """`margins.csv` as the report and the summary show it (None without requirements):
    requirement, severity, scheme, pass rate [CI], overall verdict, margin [CI] or status and
    the drawn range."""
    path = Path(out) / "margins.csv"
    if not path.is_file():
        return None
    m = pd.read_csv(path, keep_default_na=True)
    rows = []
    for r in m.to_dict("records"):
        axis = r["axis"] if isinstance(r["axis"], str) else ""
        span = (r["severity_max"] - r["severity_min"]) if axis else math.nan
        d = max(2, -math.floor(math.log10(span / 100.0))) if span and span > 0 else 3
        if r["status"] == "margin":
            margin = _interval(r["margin"], r["margin_ci_low"], r["margin_ci_high"], d)
        else:
            margin = str(r["status"])
        rng = f"{r['severity_min']:.{d}f} .. {r['severity_max']:.{d}f}" if axis else ""
        rows.append(
            {
                "requirement": r["requirement"],
                "p": r["p"],
                "severity": _short(axis) if axis else "",
                "scheme": r["scheme"],
                "pass rate [CI]": percent(
                    r["pass_rate"], r["pass_rate_ci_low"], r["pass_rate_ci_high"]
                ),
                "overall": r["overall"],
                "margin [CI]": margin,
                "drawn range": rng,
            }
        )
    return pd.DataFrame(rows)


MARGINS_CAPTION = (
    "Tolerance margins. Per requirement and severity, each scheme's pass rate per bin (points, "
    "{level} Wilson intervals), the isotonic (non-increasing) fit of the per-draw pass/fail "
    "(steps, its mean per bin), the probability the requirement asks for (dashed) and the "
    "margin: the largest severity up to which the fit stays at or above it ({level} bootstrap "
    "band). The other drawn quantities vary as drawn."
)
CURVE_CAPTION = (
    "Degradation of {metric} with the severity. Top: per scheme the mean per bin (line) with "
    "its {level} bootstrap interval (band) and the p95 (dashed). Middle: the rate of diverged "
    "draws, and where a requirement bounds the metric the rate of draws that miss it (dotted). "
    "Bottom, with two or more schemes: the paired difference A - B per bin with its {level} "
    "interval (< 0: A better). The x label says how the bins were made; the other drawn "
    "quantities vary within each bin."
)


def figures(out: str | Path) -> list[tuple[str, str]]:
    """(file name, caption) of the robustness figures in `out`, margins first."""
    out = Path(out)
    man = json.loads((out / "manifest.json").read_text())
    level = f"{100 * man.get('confidence', 0.95):g} %"
    found = []
    if (out / "margins.png").is_file():
        found.append(("margins.png", MARGINS_CAPTION.format(level=level)))
    curves = out / "curves.csv"
    metrics = list(dict.fromkeys(pd.read_csv(curves)["metric"])) if curves.is_file() else []
    for m in metrics:
        if (out / f"curve_{m}.png").is_file():
            found.append((f"curve_{m}.png", CURVE_CAPTION.format(metric=m, level=level)))
    return found


def text_margins(out: str | Path) -> str | None:
    """The margins table as plain text (what `nwmr sweep` prints at the end)."""
    rows = margin_rows(out)
    if rows is None:
        return None
    head = list(rows.columns)
    body = [[str(v) for v in r] for r in rows.itertuples(index=False)]
    table = text_table(head, body, "l" * len(head), sep="  ")
    return "tolerance margins (margins.csv):\n" + table
