"""`nwmr report DIR`: one self-contained `report.html` of a sweep, tune or reproduce folder.

Everything is on the page: the figures embedded as base64 PNGs, the tables as HTML tables
(click a column head to sort; a small inline script, nothing loaded from the network), the
study as it was read (spec, base scenario, schemes, draws) and the manifest's facts (versions,
devices, dtype, throughput, wall time). Which sections appear depends on the files present:

- sweep (`manifest.json` with `n_total`, `summary.csv`): summary and paired tables (units from
  `metrics.unit`), `detection.csv` when present, sensitivity;
- tune (`manifest.json` with `gains`): the gains, `history.csv`, `heldout.csv` when present;
- reproduce (no manifest, or one without either): every CSV (the printed-vs-ours tables).

Every other CSV of the folder is shown too, and every PNG. The file is written atomically.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import pandas as pd

NAME = "report.html"
MAX_ROWS = 2000  # a longer CSV shows its first rows and says how many it has


def fmt(x: Any) -> str:
    """A table cell: finite floats to 4 significant digits (whole ones as integers); integers,
    booleans, text, nan and +-inf as Python writes them."""
    if isinstance(x, float) and math.isfinite(x):
        return str(int(x)) if x == int(x) and abs(x) < 1e15 else f"{x:.4g}"
    return str(x)


def kind_of(out: Path, man: dict | None) -> str:
    if man is not None and "gains" in man:
        return "tune"
    if man is not None and "n_total" in man and (out / "summary.csv").is_file():
        return "sweep"
    return "reproduce"


def write_report(out: str | Path) -> Path:
    """Write `out/report.html` from the files in `out`; returns its path.

    Nothing is shown before it is checked: the manifest is read and every file it lists is
    checked against its SHA-256 first (`_read_manifest`), and a file that is missing,
    damaged or cannot be read is a one-line `ConfigError` (see "Reading" below).
    """
    from .results import atomic_write
    from .specs import ConfigError

    out = Path(out)
    found = [out / "manifest.json", *_csvs(out), *_pngs(out)]
    if not any(f.is_file() for f in found):
        raise ConfigError(
            f"{out}: has no manifest.json, CSV or PNG; give the --out folder of a sweep, "
            "tune or reproduce"
        )
    text = build(out)
    _warn_left_out(out)
    data = _safe(text).encode("utf-8")  # a name that is not UTF-8: U+FFFD, not an error
    return atomic_write(out / NAME, lambda tmp: Path(tmp).write_bytes(data))


# --- reading: what the report trusts (issue 20) -------------------------------------------
#
# A folder with a manifest that lists its files (every sweep, tune, tuned comparison and
# reproduction) is shown from those files only, each checked against its SHA-256 before
# anything is read, plus the figures its kind of study draws (`outdir.STUDIES`); another
# file in the folder is not part of the study: it is left out, with a warning naming it.
# A folder without such a manifest (an older reproduction) is shown from every CSV and PNG
# it holds. A file that cannot be read is one line of ConfigError naming it.


def _read_manifest(out: Path) -> dict | None:
    """The manifest of `out` (None without one), every file it lists verified."""
    from .outdir import read_manifest, verify

    man = read_manifest(out)
    if man is not None:
        verify(out, man)
    return man


def _listed(out: Path) -> tuple[dict | None, set[str] | None]:
    """(manifest, the names it lists) of `out`; names None when it lists none."""
    from .outdir import read_manifest

    man = read_manifest(out)
    files = man.get("files") if man is not None else None
    return man, (set(files) | set(man.get("figures") or ()) if isinstance(files, dict) else None)


def _csvs(out: Path) -> list[Path]:
    """The CSV tables of the study in `out` (module docstring of this section)."""
    _, names = _listed(out)
    every = sorted(out.glob("*.csv"))
    return every if names is None else [p for p in every if p.name in names]


def _pngs(out: Path) -> list[Path]:
    """The figures of the study in `out`: those its manifest lists and those its kind of
    study draws after the manifest is written (a sweep's figures)."""
    from fnmatch import fnmatch

    from .outdir import STUDIES, study_kind

    man, names = _listed(out)
    every = sorted(out.glob("*.png"))
    if names is None:
        return every
    fp = STUDIES.get(study_kind(out, man) or "")
    patterns = fp.patterns if fp is not None else ()
    return [p for p in every if p.name in names or any(fnmatch(p.name, q) for q in patterns)]


def _warn_left_out(out: Path) -> None:
    """A warning naming the CSVs and PNGs of `out` that are not part of its study."""
    from .specs import warn

    shown_files = {*_csvs(out), *_pngs(out)}
    stray = [p for p in sorted([*out.glob("*.csv"), *out.glob("*.png")]) if p not in shown_files]
    if stray:
        shown = ", ".join(_safe(p.name) for p in stray[:4])
        more = f" and {len(stray) - 4} more" if len(stray) > 4 else ""
        warn(f"{out}: not in the report: {shown}{more} (manifest.json does not list them)")


def _read_csv(path: Path) -> pd.DataFrame:
    """A CSV of the study; one line of ConfigError when it cannot be read."""
    from .specs import ConfigError

    try:
        return pd.read_csv(path)
    except Exception as exc:  # noqa: BLE001 - pandas raises many kinds for a bad file
        raise ConfigError(
            f"{_safe(str(path))}: cannot be read ({type(exc).__name__}); run the study again"
        ) from None


def _safe(name: str) -> str:
    """A file name as text that can be printed and written (a non-UTF-8 byte as U+FFFD)."""
    return name.encode("utf-8", errors="surrogateescape").decode("utf-8", errors="replace")


def _base_file(man: dict) -> Path | None:
    """The base scenario file a study read: the manifest's absolute `base_path`, else `base`
    relative to the spec (as the spec was given, from the working directory); None if gone."""
    for cand in (man.get("base_path"), man.get("base")):
        if not cand:
            continue
        p = Path(str(cand))
        if not p.is_absolute() and not p.is_file():
            p = Path(str(man.get("spec", ""))).parent / p
        if p.is_file():
            return p
    return None


def build(out: Path) -> str:
    """The report's HTML text."""
    man = _read_manifest(out)
    kind = kind_of(out, man)
    name = Path(str(man.get("spec", out.name))).stem if man else out.name
    body: list[str] = []
    used: set[str] = set()
    if kind == "sweep":
        body += _sweep(out, man, used)
    elif kind == "tune":
        body += _tune(out, man, used)
    else:
        body.append(f"<h2>Reproduce</h2><p>folder <code>{_e(out.name)}</code></p>")
        body += _printed_vs_ours(out)
    rest = sorted(p for p in _csvs(out) if p.name not in used)
    if rest:
        body.append("<h2>Tables</h2>" if kind == "reproduce" else "<h2>Other tables</h2>")
        for p in rest:
            body.append(_csv_section(p, open_=kind == "reproduce"))
    body += _figures(out, kind)
    if man is not None:
        body += _facts(man)
    return _page(f"nwmr {kind}: {name}", body)


# --- sections ---------------------------------------------------------------------------


def _sweep(out: Path, man: dict, used: set[str]) -> list[str]:
    from .study import study_from_manifest
    from .style import scheme_colors

    study = study_from_manifest(man)
    colors = scheme_colors(study.schemes)
    parts = ["<h2>Study</h2>"]
    facts = {
        "spec": man.get("spec"),
        "base scenario": man.get("base"),
        "schemes": ", ".join(study.schemes),
        "draws": f"{man.get('n_total')} (seed {man.get('seed')})",
        "horizon": f"{study.horizon:g} s ({man.get('n_steps')} steps of {man.get('dt')} s)",
        "t_settle (for *_max)": study.t_settle,
        "inputs per scheme": ", ".join(f"{s}: {k}" for s, k in study.inputs.items()),
    }
    parts.append(_kv(facts))
    swatches = " ".join(
        f'<span class="sw" style="background:{c}"></span>{_e(s)}' for s, c in colors.items()
    )
    parts.append(f"<p>colours: {swatches}</p>")
    if man.get("draws"):
        parts.append("<h3>What is drawn</h3>")
        parts.append(_table(_filled(man["draws"]), "draws"))
    parts += _spec_and_base(man)
    parts.append("<h2>Summary</h2>")
    s = _read_csv(out / "summary.csv")
    used.add("summary.csv")
    s.insert(2, "unit", [study.unit(r.metric, r.scheme) or "" for r in s.itertuples()])
    cols = ["scheme", "metric", "unit", "n_draws", "n_diverged", "failure_rate", "mean",
            "mean_ci_low", "mean_ci_high", "std", "p5", "p50", "p95", "p99", "cvar95"]  # fmt: skip
    s = s[[c for c in cols if c in s]]
    plot = list((man.get("plots") or {}).get("metrics") or [])
    parts += _split(s, plot, "summary")
    p_path = out / "paired.csv"
    if p_path.is_file() and len(study.schemes) >= 2:
        used.add("paired.csv")
        p = _read_csv(p_path).astype(object)
        p.insert(3, "unit", [_pair_unit(study, r) for r in p.itertuples()])
        blank = p["unit"] == "not comparable"  # a difference of two units is no number
        p.loc[blank, [c for c in p.columns if c.startswith(("win_rate", "mean_", "median_"))]] = ""
        parts.append("<h2>Paired comparison</h2>")
        parts.append(
            "<p>Per draw, A - B over the draws both schemes survived; win rate = P(A beats B) "
            "(lower is better; a draw only B survived is a loss for A). A metric in different "
            "units for A and B is not comparable.</p>"
        )
        parts += _split(p, plot, "paired")
    found = [f for f in ("detection_summary.csv", "detection.csv") if (out / f).is_file()]
    if found:
        parts.append("<h2>Detection</h2>")
    for f in found:  # the operating points first, then every threshold of the ROC
        used.add(f)
        parts.append(_csv_section(out / f, open_=f == "detection_summary.csv"))
    return parts


def _split(df: pd.DataFrame, plot: list[str], name: str) -> list[str]:
    """The rows of the plot metrics as a table, the other metrics' rows folded below it."""
    if not plot or not df.metric.isin(plot).any():
        return [_table(df, name)]
    rest = df[~df.metric.isin(plot)]
    parts = [_table(df[df.metric.isin(plot)], name)]
    if len(rest):
        parts.append(f"<details><summary>every other metric ({len(rest)} rows)</summary>")
        parts.append(_table(rest, f"{name}_other") + "</details>")
    return parts


def _pair_unit(study, r) -> str:
    if not study.comparable(r.metric, r.scheme_a, r.scheme_b):
        return "not comparable"
    return study.unit(r.metric, r.scheme_a) or ""


def _tune(out: Path, man: dict, used: set[str]) -> list[str]:
    parts = ["<h2>Study</h2>"]
    facts = {
        "spec": man.get("spec"),
        "base scenario": man.get("base"),
        "scheme": man.get("scheme"),
        "objective": " + ".join(f"{w:g} {m}" for m, w in man.get("objective", {}).items()),
        "optimizer": (man.get("optimizer") or {}).get("name"),
        "draws": f"{man.get('n_draws')} (seed {man.get('seed')})",
        "horizon": f"{float(man.get('dt', 0)) * int(man.get('n_steps', 0)):g} s",
        "objective start -> best": (
            f"{fmt(man.get('initial_objective'))} -> {fmt(man.get('final_objective'))} "
            f"(step {man.get('best_step')})"
        ),
    }
    parts.append(_kv(facts))
    if man.get("gains"):
        parts.append("<h3>Gains</h3>")
        parts.append(_table(pd.DataFrame(man["gains"]).astype(object), "gains"))
    if man.get("draws"):
        parts.append("<h3>What is drawn</h3>")
        parts.append(_table(_filled(man["draws"]), "draws"))
    parts += _spec_and_base(man)
    for f, title in (("heldout.csv", "Held-out draws"), ("history.csv", "History")):
        if (out / f).is_file():
            used.add(f)
            parts.append(f"<h2>{title}</h2>")
            parts.append(_csv_section(out / f, open_=True, heading=False))
    return parts


def printed_vs_ours(df: pd.DataFrame) -> pd.DataFrame | None:
    """A table with columns `X` and `X_printed` in long form: the text columns that name a
    row, then quantity, ours, printed and ours / printed; None without printed columns."""
    pairs = [c[: -len("_printed")] for c in df.columns if c.endswith("_printed")]
    pairs = [c for c in pairs if c in df.columns]
    if not pairs:
        return None
    ids = [c for c in df.columns if df[c].dtype == object]
    rows = []
    for _, r in df.iterrows():
        for q in pairs:
            ours, printed = float(r[q]), float(r[f"{q}_printed"])
            ratio = ours / printed if printed else math.nan
            rows.append({**{c: r[c] for c in ids}, "quantity": q, "ours": ours,
                         "printed": printed, "ours / printed": ratio})  # fmt: skip
    return pd.DataFrame(rows)


def _printed_vs_ours(out: Path) -> list[str]:
    parts = []
    for path in _csvs(out):
        t = printed_vs_ours(_read_csv(path))
        if t is not None:
            parts.append(f"<h3>Printed vs ours: {_e(path.name)}</h3>")
            parts.append(_table(t, f"printed_{path.stem}"))
    return parts


def _filled(records: list[dict]) -> pd.DataFrame:
    """Records as a table, a key a record lacks left blank (not nan)."""
    return pd.DataFrame(records).astype(object).where(lambda d: d.notna(), "")


def _spec_and_base(man: dict) -> list[str]:
    parts = []
    if man.get("spec_table") is not None:
        parts.append("<details><summary>spec as read</summary>")
        parts.append(f"<pre>{_e(json.dumps(man['spec_table'], indent=2))}</pre></details>")
    base = _base_file(man)
    if base is not None:
        parts.append(f"<details><summary>base scenario ({_e(base.name)})</summary>")
        parts.append(f"<pre>{_e(base.read_text(errors='replace'))}</pre></details>")
    elif man.get("base"):
        parts.append(f"<p>base scenario {_e(man['base'])}: the file is no longer there</p>")
    return parts


def _figures(out: Path, kind: str) -> list[str]:
    pngs = sorted(_pngs(out), key=lambda p: (_figure_rank(p.name), p.name))
    if not pngs:
        return []
    parts = ["<h2>Figures</h2>"]
    for p in pngs:
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        parts.append(
            f'<figure id="fig-{_e(p.stem)}"><img alt="{_e(p.name)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{_e(p.name)}</figcaption></figure>'
        )
    return parts


def _figure_rank(name: str) -> int:
    for i, prefix in enumerate(("paired.png", "paired_", "dist_", "vs_", "run", "history")):
        if name.startswith(prefix):
            return i
    return 99


def _facts(man: dict) -> list[str]:
    keys = ("versions", "platform", "devices", "process_count", "dtype", "robot_steps_per_s",
            "robot_steps_run", "compile_s", "run_s", "tune_s", "wall_s", "chunk", "n_chunks",
            "resumed", "evaluations", "rejected_steps", "stopped_early")  # fmt: skip
    facts = {}
    for k in keys:
        if k in man:
            v = man[k]
            if isinstance(v, dict):
                v = ", ".join(f"{a} {fmt(b)}" for a, b in v.items())
            elif isinstance(v, list):
                v = ", ".join(str(x) for x in v) if v else "none"
            facts[k] = v
    return ["<h2>Run facts (manifest.json)</h2>", _kv(facts)]


# --- HTML pieces ------------------------------------------------------------------------


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _kv(d: dict) -> str:
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(fmt(v))}</td></tr>" for k, v in d.items())
    return f'<table class="kv">{rows}</table>'


def _table(df: pd.DataFrame, name: str) -> str:
    head = "".join(f"<th>{_e(c)}</th>" for c in df.columns)
    body = []
    for row in df.itertuples(index=False):
        cells = []
        for v in row:
            v = v.item() if hasattr(v, "item") else v
            num = isinstance(v, (int, float)) and not isinstance(v, bool)
            cls = ' class="n"' if num else ""
            cells.append(f"<td{cls}>{_e(fmt(v))}</td>")
        body.append(f"<tr>{''.join(cells)}</tr>")
    return (
        f'<div class="scroll"><table class="data sortable" data-name="{_e(name)}"><thead><tr>'
        f"{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div>"
    )


def _csv_section(path: Path, open_: bool, heading: bool = True) -> str:
    df = _read_csv(path)
    note = ""
    if len(df) > MAX_ROWS:
        note = f"<p>first {MAX_ROWS} of {len(df)} rows</p>"
        df = df.head(MAX_ROWS)
    table = note + _table(df, path.stem)
    if not heading:
        return table
    attr = " open" if open_ else ""
    return f"<details{attr}><summary>{_e(path.name)} ({len(df)} rows)</summary>{table}</details>"


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.5em auto;
max-width:1200px;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0;font-size:.85em}
td,th{border:1px solid #ddd;padding:.2em .5em}th{background:#f3f3f3;text-align:left}
table.data th{cursor:pointer}td.n{text-align:right;font-variant-numeric:tabular-nums}
table.kv th{width:14em}figure{margin:1em 0}img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}pre{background:#f7f7f7;padding:.6em;overflow:auto}
.sw{display:inline-block;width:.9em;height:.9em;margin:0 .3em 0 .8em;vertical-align:middle}
details{margin:.4em 0}summary{cursor:pointer}.scroll{overflow-x:auto}
"""

SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (t) {
  t.querySelectorAll("th").forEach(function (th, i) {
    th.addEventListener("click", function () {
      var body = t.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      var up = th.getAttribute("data-up") !== "1";
      th.setAttribute("data-up", up ? "1" : "0");
      rows.sort(function (a, b) {
        var x = a.cells[i].textContent, y = b.cells[i].textContent;
        var fx = parseFloat(x), fy = parseFloat(y);
        var c = (!isNaN(fx) && !isNaN(fy)) ? fx - fy : x.localeCompare(y);
        return up ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def _page(title: str, body: list[str]) -> str:
    from . import __version__

    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{_e(title)}</title><style>{CSS}</style></head><body>"
        f"<h1>{_e(title)}</h1><p>written by nwmr_jax {_e(__version__)} "
        "(<code>nwmr report</code>); self-contained: figures embedded, no network.</p>"
        + "\n".join(body)
        + f"<script>{SCRIPT}</script></body></html>\n"
    )
