"""`nwmr report DIR`: one self-contained `report.html` of a sweep, tune or reproduce folder.

Everything is on the page: the figures embedded as base64 PNGs, each with a caption that says
what it shows and how to read it, beside the table it belongs to; the tables as HTML tables
that fit a 1400 px window (an interval is one cell, "mean [low, high]"; click a column head
to sort: a small inline script, nothing loaded from the network); a table of contents; the
study as it was read (spec, base scenario, schemes, draws, sensor noise, detection) and the
manifest's facts (versions, devices, dtype, throughput, compile share, wall time).

The page is a list of sections. A section is a function of the folder (`Folder`: its path,
manifest, `Study`, and which CSV and PNG files are shown already) that returns a `Section`
(its title, its HTML and its figures with their captions) or None when it has nothing to
show. `SECTIONS` lists them per kind of folder in page order, and `TAIL` the sections every
report ends with (the CSV files and figures no section showed, the run facts): adding a
section is a function and a line in `SECTIONS`.

- sweep (`manifest.json` with `n_total`, `summary.csv`): the study, detection (with
  [detection]: the operating points, ROC and delay figures, before everything else), the
  summary with the distribution figures, the paired comparison with the forest plot and
  the paired figures, the sensitivity;
- tune (`manifest.json` with `gains`): the study, gains and cost, the held-out draws, the history;
- reproduce (no manifest, or one without either): the printed-vs-ours tables, every CSV.

The file is written atomically.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import re
from collections.abc import Callable
from fnmatch import fnmatch
from pathlib import Path
from typing import Any, NamedTuple

import pandas as pd

from . import __version__
from .outdir import STUDIES, read_manifest, study_kind, verify
from .results import atomic_write
from .robust.output import kind as robust_kind
from .robust.output import report_sections as robust_sections
from .specs import ConfigError, warn

NAME = "report.html"
MAX_ROWS = 2000  # a longer CSV shows its first rows and says how many it has


def fmt(x: Any) -> str:
    """A table cell: finite floats to 4 significant digits (whole ones as integers); integers,
    booleans, text, nan and +-inf as Python writes them."""
    if isinstance(x, float) and math.isfinite(x):
        return str(int(x)) if x == int(x) and abs(x) < 1e15 else f"{x:.4g}"
    return str(x)


def interval(mean: Any, lo: Any, hi: Any) -> str:
    """An estimate and its interval in one cell, "mean [low, high]"; "mean (no interval)"
    where none was computed (bootstrap = 0)."""
    if _nan(lo) or _nan(hi):
        return f"{fmt(mean)} (no interval)"
    return f"{fmt(mean)} [{fmt(lo)}, {fmt(hi)}]"


def _nan(x: Any) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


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
    damaged or cannot be read is a one-line `ConfigError` (see "reading" below).
    """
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
# A folder with a manifest that lists its files (every sweep, tune, tuned comparison,
# reproduction, worst-case search and Sobol study) is shown from those files only, each
# checked against its SHA-256 before anything is read, plus the figures its kind of study
# draws (`outdir.STUDIES`); another file in the folder is not part of the study: it is left
# out, with a warning naming it. A folder without such a manifest (an older reproduction) is
# shown from every CSV and PNG it holds. A file that cannot be read is one line of
# ConfigError naming it.


def _read_manifest(out: Path) -> dict | None:
    """The manifest of `out` (None without one), every file it lists verified."""
    man = read_manifest(out)
    if man is not None:
        verify(out, man)
    return man


def _listed(out: Path) -> tuple[dict | None, set[str] | None]:
    """(manifest, the names it lists) of `out`; names None when it lists none."""
    man = read_manifest(out)
    files = man.get("files") if man is not None else None
    return man, (set(files) | set(man.get("figures") or ()) if isinstance(files, dict) else None)


def _csvs(out: Path) -> list[Path]:
    """The CSV tables of the study in `out` (the comment above)."""
    _, names = _listed(out)
    every = sorted(out.glob("*.csv"))
    return every if names is None else [p for p in every if p.name in names]


def _pngs(out: Path) -> list[Path]:
    """The figures of the study in `out`: those its manifest lists and those its kind of
    study draws after the manifest is written (a sweep's figures)."""
    man, names = _listed(out)
    every = sorted(out.glob("*.png"))
    if names is None:
        return every
    fp = STUDIES.get(study_kind(out, man) or "")
    patterns = fp.patterns if fp is not None else ()
    return [p for p in every if p.name in names or any(fnmatch(p.name, q) for q in patterns)]


def _warn_left_out(out: Path) -> None:
    """A warning naming the CSVs and PNGs of `out` that are not part of its study."""
    shown_files = {*_csvs(out), *_pngs(out)}
    stray = [p for p in sorted([*out.glob("*.csv"), *out.glob("*.png")]) if p not in shown_files]
    if stray:
        shown = ", ".join(_safe(p.name) for p in stray[:4])
        more = f" and {len(stray) - 4} more" if len(stray) > 4 else ""
        warn(f"{out}: not in the report: {shown}{more} (manifest.json does not list them)")


def _read_csv(path: Path) -> pd.DataFrame:
    """A CSV of the study; one line of ConfigError when it cannot be read."""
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


# --- the parts of a page ----------------------------------------------------------------


class Shown(NamedTuple):
    """A figure a section shows: its PNG file in the folder and what it shows."""

    file: str
    caption: str


class Section(NamedTuple):
    """One section of the page: its title (in the table of contents), its HTML (tables,
    text) and the figures shown under it."""

    title: str
    html: str
    figures: tuple[Shown, ...] = ()


@dataclasses.dataclass
class Folder:
    """What the sections read: the folder, its manifest and Study (sweeps), and the CSV and
    PNG files a section has shown (so that the tail shows only the rest)."""

    out: Path
    man: dict | None
    kind: str
    study: Any = None  # study.Study of a sweep
    used: set[str] = dataclasses.field(default_factory=set)
    shown: set[str] = dataclasses.field(default_factory=set)

    def csv(self, name: str) -> pd.DataFrame | None:
        """The CSV file `name` of the folder (None if absent), marked as shown."""
        path = self.out / name
        if not path.is_file():
            return None
        self.used.add(name)
        return _read_csv(path)

    def figure(self, name: str, caption: str) -> Shown | None:
        """Figure `name` with its caption if the folder has it (marked as shown)."""
        if not (self.out / name).is_file() or name in self.shown:
            return None
        self.shown.add(name)
        return Shown(name, caption)

    def figures(self, *pairs: tuple[str, str]) -> tuple[Shown, ...]:
        return tuple(f for f in (self.figure(n, c) for n, c in pairs) if f is not None)


SectionFn = Callable[[Folder], Section | None]


def build(out: Path) -> str:
    """The report's HTML text: the sections of `SECTIONS[kind]`, then `TAIL`."""
    man = _read_manifest(out)
    kind = robust_kind(man) or kind_of(out, man)  # a worst-case or Sobol study, or by files
    folder = Folder(out, man, kind)
    name = Path(str(man.get("spec", out.name))).stem if man else out.name
    if kind == "sweep":
        # deferred: jax (study); the report imports no jax at the top
        from .study import study_from_manifest

        folder.study = study_from_manifest(man)
        name = folder.study.name
    sections = [s for s in (f(folder) for f in (*SECTIONS[kind], *TAIL)) if s is not None]
    return _page(f"nwmr {kind}: {name}", sections, out)


# --- sweep sections -----------------------------------------------------------------------


def sweep_study(f: Folder) -> Section:
    """What was studied: spec, base, schemes (with their colours and plants), draws, horizon,
    t_settle, sensor noise and detection settings; the drawn keys, the spec and base."""
    # deferred: matplotlib (style), only when a study's colours are shown
    from .style import scheme_colors

    man, study = f.man, f.study
    colors = scheme_colors(study.schemes)
    swatches = " ".join(
        f'<span class="sw" style="background:{c}"></span>{_e(s)} ({_e(study.plant(s))})'
        for s, c in colors.items()
    )
    facts = {
        "spec": man.get("spec"),
        "base scenario": man.get("base"),
        "draws": f"{man.get('n_total')} (seed {man.get('seed')}, bootstrap "
        f"{(man.get('spec_table') or {}).get('bootstrap', 'default')})",
        "horizon": f"{study.horizon:g} s ({man.get('n_steps')} steps of {man.get('dt')} s)",
        "t_settle (for *_max)": f"{fmt(study.t_settle)} s",
        "sensor noise": noise_settings(man),
        "detection": detection_settings(man),
    }
    if man.get("overrides"):
        facts["command-line overrides"] = ", ".join(
            f"{k} = {v}" for k, v in man["overrides"].items()
        )
    parts = [f'<p class="schemes">schemes: {swatches}</p>', _kv(facts)]
    if man.get("draws"):
        parts.append("<h3>What is drawn</h3>")
        parts.append(_table(_draws_table(man["draws"], study), "draws"))
    parts += _spec_and_base(man)
    return Section("Study", "\n".join(parts))


def noise_settings(man: dict) -> str:
    """The sensor noise of each scheme, in words: the non-zero stds, biases, ticks and delay
    with their units (the same for every scheme: said once), or "none (exact
    measurements)"."""
    per = man.get("noise") or {}
    if not per:
        flags = man.get("sensors") or {}
        if any(any(v for v in s.values()) for s in flags.values()):
            return "on (see the spec as read)"
        return "none (exact measurements)"
    texts = {s: _noise_text(v, man.get("drawn", [])) for s, v in per.items()}
    if len(set(texts.values())) == 1:
        return next(iter(texts.values()))
    return "; ".join(f"{s}: {t}" for s, t in texts.items())


def _noise_text(values: dict, drawn: list[str]) -> str:
    # deferred: jax (sensors); the report imports no jax at the top
    from .sensors import SensorParams

    units = {fl.name: fl.metadata.get("unit", "") for fl in dataclasses.fields(SensorParams)}
    noisy = any(values.get(k) for k in values if k.startswith("std_") and k != "std_scale")
    parts = []
    for k, v in values.items():
        if k == "std_scale" and (not noisy or (v == 1.0 and f"sensors.{k}" not in drawn)):
            continue  # multiplies the stds: said only where it changes them
        if f"sensors.{k}" in drawn:
            parts.append(f"{k} drawn")
        elif v:
            parts.append(f"{k} {fmt(float(v))}{f' {units.get(k)}' if units.get(k) else ''}")
    return ", ".join(parts) if parts else "none (exact measurements)"


def detection_settings(man: dict) -> str:
    """The alarms of a detection study, in words, or "none"."""
    # deferred: jax (metrics); the report imports no jax at the top
    from .metrics import ESTIMATE_UNITS

    det = man.get("detection")
    if not det:
        return "none"
    out = []
    alarms = det.get("alarms") or {}
    for scheme, ests in det.get("estimates", {}).items():
        for e in ests:
            a = (alarms.get(scheme) or {}).get(e)
            unit = ESTIMATE_UNITS.get(e, "")
            text = f"{scheme}: alarm |{e}_hat| > c"
            if a:
                within = (
                    f"within {fmt(a['window'])} s of the onset"
                    if a.get("window") is not None
                    else "at any time after the onset"
                )
                text += (
                    f" held {fmt(a['hold'])} s, armed from t = {fmt(a['t_start'])} s, a detection "
                    f"counted {within}; {a['n']} thresholds c in "
                    f"[{fmt(a['low'])}, {fmt(a['high'])}] {unit}".rstrip()
                )
            out.append(text)
    cells = f"; cells: {', '.join(det['by'])}" if det.get("by") else ""
    return "; ".join(out) + f"; operating point at p_fa <= {fmt(det['target_pfa'])}{cells}"


def _draws_table(records: list[dict], study) -> pd.DataFrame:
    rows = []
    for r in records:
        key = r.get("key", "")
        params = {k: v for k, v in r.items() if k not in ("key", "dist")}
        rows.append(
            {
                "key": key,
                "what": study.drawn_label(key).removesuffix(f" ({key})") if study else "",
                "distribution": r.get("dist", ""),
                "parameters": ", ".join(f"{k} {_short(v)}" for k, v in params.items()),
            }
        )
    return pd.DataFrame(rows)


def _short(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(fmt(x) for x in v) + "]"
    return fmt(v)


def sweep_detection(f: Folder) -> Section | None:
    """With [detection]: the operating point of each scheme, cell and estimate at the target
    p_fa, then every threshold of the ROC (folded), with the ROC and delay figures."""
    ops = f.csv("detection_summary.csv")
    table = f.csv("detection.csv")
    if ops is None and table is None:
        return None
    # deferred: jax (metrics); the report imports no jax at the top
    from .metrics import ESTIMATE_UNITS

    parts = []
    det = (f.man or {}).get("detection") or {}
    by = [k for k in det.get("by", []) if ops is None or k in ops.columns]
    if ops is not None and {"scheme", "estimate", "threshold", "p_d"} <= set(ops.columns):
        target = fmt(float(ops["target_pfa"].iloc[0])) if "target_pfa" in ops else "the target"
        parts.append(
            f"<p>The operating point of each alarm: the smallest grid threshold c with p_fa <= "
            f"{target} (the most sensitive admissible alarm), with its detection probability "
            "p_d (Wilson interval) and detection delay over the faulty draws; AUC over the "
            "whole threshold grid.</p>"
        )
        rows = []
        for r in ops.to_dict("records"):
            unit = ESTIMATE_UNITS.get(r["estimate"], "")
            row = {"scheme": r["scheme"], **{k.split(".")[-1]: r[k] for k in by}}
            row["alarm on"] = f"|{r['estimate']}_hat|"
            row[f"threshold c{f' [{unit}]' if unit else ''}"] = _Num(r["threshold"])
            row["p_fa"] = _Num(r["p_fa"])
            row["p_d [95 % CI]"] = _Num(interval(r["p_d"], r["p_d_ci_low"], r["p_d_ci_high"]))
            row["delay median [s]"] = _Num(r.get("delay_median"))
            row["delay p95 [s]"] = _Num(r.get("delay_p95"))
            row["AUC"] = _Num(r.get("auc"))
            rows.append(row)
        parts.append(_table(_frame(rows), "detection_summary"))
    elif ops is not None:
        parts.append(_details("detection_summary.csv", _table(ops, "detection_summary"), True))
    if table is not None:
        every = _table(_with_intervals(table), "detection")
        parts.append(_details(f"detection.csv: every threshold ({len(table)} rows)", every))
    figs = []
    for p in sorted(f.out.glob("roc_*.png")):
        e = p.stem.removeprefix("roc_")
        figs.append((p.name, ROC_CAPTION.format(e=e)))
        figs.append((f"delay_{e}.png", DELAY_CAPTION.format(e=e)))
    return Section("Detection", "\n".join(parts), f.figures(*figs))


def _with_intervals(table: pd.DataFrame) -> pd.DataFrame:
    """A table with its `X`, `X_ci_low`, `X_ci_high` columns as one "X [95 % CI]" column,
    the interval under the value (a line break: a table of five intervals, curves.csv, was
    1890 px wide on one line)."""
    out = {}
    for c in table.columns:
        if c.endswith(("_ci_low", "_ci_high")):
            continue
        if f"{c}_ci_low" in table and f"{c}_ci_high" in table:
            out[f"{c} [95 % CI]"] = [
                _Num(interval(m, lo, hi).replace(" [", "\n[", 1))
                for m, lo, hi in zip(
                    table[c], table[f"{c}_ci_low"], table[f"{c}_ci_high"], strict=True
                )  # fmt: skip
            ]
        else:
            out[c] = table[c]
    return _frame(out)


def sweep_summary(f: Folder) -> Section | None:
    """The statistics of each scheme and plot metric (every other metric folded), with the
    distribution and drawn-value figures of the plot metrics."""
    s = f.csv("summary.csv")
    if s is None:
        return None
    # deferred: jax (study); the report imports no jax at the top
    from .study import with_units

    s = with_units(s, f.study)
    plot = list((f.man.get("plots") or {}).get("metrics") or [])
    cells = _cell_columns(f, s)
    rows = []
    for r in s.to_dict("records"):
        fails = int(r["n_diverged"])
        rows.append(
            {
                "scheme": r["scheme"],
                **{c: _cell(r[c]) for c in cells},
                "metric": r["metric"],
                "unit": _Unit(r["unit"]),
                "diverged (% [95 % CI])": _Num(_rate(fails, r)),
                "mean [95 % CI]": _Num(interval(r["mean"], r["mean_ci_low"], r["mean_ci_high"])),
                "std": _Num(r["std"]),
                "p5": _Num(r["p5"]),
                "p50": _Num(r["p50"]),
                "p95": _Num(r["p95"]),
                "p99": _Num(r["p99"]),
                "cvar95 [95 % CI]": _Num(
                    interval(r["cvar95"], r["cvar95_ci_low"], r["cvar95_ci_high"])
                ),
            }
        )
    table = _frame(rows)
    n = ", ".join(str(x) for x in dict.fromkeys(int(x) for x in s["n_draws"]))
    text = (
        f"<p>Per scheme and metric, over the draws that did not diverge (of {n} draws per "
        "scheme; every metric is a cost: lower is better): the mean with its bootstrap "
        "interval, quantiles, and cvar95 (the mean of the worst 5 %). A diverged draw counts "
        "in <code>diverged</code> only.</p>"
    )
    figs = []
    for m in plot:
        figs.append((f"dist_{m}.png", DIST_CAPTION.format(m=m, label=f.study.label(m))))
        figs.append((f"vs_{m}.png", VS_CAPTION.format(m=m)))
    return Section("Summary", text + "\n".join(_split(table, plot, "summary")), f.figures(*figs))


def _cell_columns(f: Folder, table: pd.DataFrame) -> list[str]:
    """With grid axes: the grid keys and `pooled`, the columns that say which cell a row of
    summary.csv or paired.csv is of (`stats.by_cell`)."""
    return [c for c in (*(f.man.get("grid_keys") or []), "pooled") if c in table.columns]


def _cell(v: Any) -> Any:
    """A cell column's value: blank where a pooled row has no grid value."""
    return "" if _nan(v) else v


PAIRED_NUMBERS = (
    "draws both survived",
    "win rate P(A < B) [95 % CI]",
    "mean A - B [95 % CI]",
    "median A - B [95 % CI]",
)


def _rate(k: int, r: dict) -> str:
    """A count and its rate with the Wilson interval, in %: "2 (1.0 % [0.3, 3.6])"."""
    lo, hi = r.get("failure_rate_ci_low"), r.get("failure_rate_ci_high")
    ci = "" if _nan(lo) or _nan(hi) else f" [{100 * lo:.1f}, {100 * hi:.1f}]"
    return f"{k} ({100 * r['failure_rate']:.1f} %{ci})"


def sweep_paired(f: Folder) -> Section | None:
    """Per pair of schemes and metric: the win rate, the mean and median paired difference
    with their intervals; pairs in different units marked; a note when the schemes drive
    different plants; the forest plot and the paired figures."""
    if len(f.study.schemes) < 2:
        return None
    p = f.csv("paired.csv")
    if p is None:
        return None
    # deferred: jax (study); the report imports no jax at the top
    from .study import NOT_COMPARABLE, with_units

    p = with_units(p, f.study)
    plot = list((f.man.get("plots") or {}).get("metrics") or [])
    cells = _cell_columns(f, p)
    rows = []
    for r in p.to_dict("records"):
        row = {"A - B": f"{r['scheme_a']} - {r['scheme_b']}"}
        row.update({c: _cell(r[c]) for c in cells})
        row["metric"] = r["metric"]
        if str(r["unit"]).startswith(NOT_COMPARABLE):
            row["unit"] = r["unit"]  # the units of A and B, in words: no difference to show
            row.update(dict.fromkeys(PAIRED_NUMBERS, ""))
        else:
            row["unit"] = _Unit(r["unit"])
            row["draws both survived"] = _Num(r["n_both_ok"])
            row["win rate P(A < B) [95 % CI]"] = _Num(
                interval(r["win_rate_a"], r["win_rate_ci_low"], r["win_rate_ci_high"])
            )
            row["mean A - B [95 % CI]"] = _Num(
                interval(r["mean_diff"], r["mean_diff_ci_low"], r["mean_diff_ci_high"])
            )
            row["median A - B [95 % CI]"] = _Num(
                interval(r["median_diff"], r["median_diff_ci_low"], r["median_diff_ci_high"])
            )
        rows.append(row)
    text = [
        "<p>Per draw, A - B over the draws both schemes survived (< 0: A better); win rate = "
        "P(A beats B) over the draws not both diverged (a draw only B survived is a loss for "
        "A; ties count half). A metric in different units for A and B is not comparable and "
        "is not differenced.</p>"
    ]
    note = f.study.plants_note()
    if note:
        text.append(f'<p class="note">Note: {_e(note)}.</p>')
    table = _frame(rows)
    text += _split(table, plot, "paired")
    figs = [("paired.png", FOREST_CAPTION)]
    figs += [(f"paired_{m}.png", PAIRED_CAPTION.format(m=m)) for m in plot]
    shown = f.figures(*figs)
    apart = p["unit"].astype(str).str.startswith(NOT_COMPARABLE)
    never = [m for m in plot if m in set(p.metric) and apart[p.metric == m].all()]
    if never:
        text.append(
            "<p>No paired figure is drawn for "
            + ", ".join(f"<code>{_e(m)}</code>" for m in never)
            + ": no pair of schemes has it in one unit.</p>"
        )
    return Section("Paired comparison", "\n".join(text), shown)


def sweep_sensitivity(f: Folder) -> Section | None:
    """Spearman's rho of each drawn parameter with each plot metric, per scheme (every other
    metric folded)."""
    s = f.csv("sensitivity.csv")
    if s is None or s.empty or not {"scheme", "parameter", "metric", "spearman"} <= set(s):
        return None
    plot = list((f.man.get("plots") or {}).get("metrics") or [])
    wide = s.pivot_table(
        index=["scheme", "metric"], columns="parameter", values="spearman", sort=False
    ).reset_index()
    wide.columns.name = None
    params = [c for c in wide.columns if c not in ("scheme", "metric")]
    wide = _frame({c: list(wide[c]) if c not in params else [_Num(v) for v in wide[c]]
                   for c in wide.columns})  # fmt: skip
    heads = {c: f.study.drawn_label(c) for c in params}
    text = (
        "<p>Spearman's rank correlation of each drawn parameter (columns) with each metric, "
        "per scheme, over the draws that did not diverge: near +1, the metric grows with the "
        "parameter; near 0, it does not depend on it monotonically. The parameters: "
        + "; ".join(f"<code>{_e(k)}</code>: {_e(v)}" for k, v in heads.items())
        + ".</p>"
    )
    return Section("Sensitivity", text + "\n".join(_split(wide, plot, "sensitivity")))


# --- tune sections ------------------------------------------------------------------------


def tune_study(f: Folder) -> Section:
    """What was tuned: spec, scheme, objective, optimizer, draws, the gains (start, tuned,
    range, unit) and the figure comparing start and tuned gains on the base scenario."""
    man = f.man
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
    if (man.get("auto") or {}).get("reason"):  # optimizer.name = "auto": what it ran, why
        facts["auto chose"] = man["auto"]["reason"]
    if man.get("stop_reason"):
        facts["stopped"] = man["stop_reason"]
    parts = [_kv(facts)]
    if man.get("gains"):
        parts.append("<h3>Gains</h3>")
        parts.append(_table(pd.DataFrame(man["gains"]).astype(object), "gains"))
    if (man.get("cost") or {}).get("phases"):
        parts.append("<h3>Cost</h3>")
        parts.append(_tune_cost(man["cost"], man.get("rejected_candidates")))
    if man.get("draws"):
        parts.append("<h3>What is drawn</h3>")
        parts.append(_table(_draws_table(man["draws"], None).drop(columns="what"), "draws"))
    parts += _spec_and_base(man)
    return Section("Study", "\n".join(parts), f.figures(("compare.png", COMPARE_CAPTION)))


def _tune_cost(cost: dict, rejected) -> str:
    """The manifest's `cost`: each phase's forward-equivalents, candidates, gradients and
    history rows, then the total against the budget and the step cap."""
    rows = [
        {"phase": name, **{k: _Num(fmt(v)) for k, v in p.items()}}
        for name, p in cost["phases"].items()
    ]
    rows.append(
        {"phase": "total", "forward_equivalents": _Num(fmt(cost["forward_equivalents"])),
         "candidates": _Num(cost["candidates"]), "gradients": _Num(cost["gradients"]),
         "rows": _Num(sum(p.get("rows", 0) for p in cost["phases"].values()))}
    )  # fmt: skip
    cap = f"the budget {fmt(cost['budget'])}" if cost.get("budget") else "no budget"
    note = (
        f"<p>One forward-equivalent is one candidate's objective over the draws; a gradient "
        f"is charged {fmt(cost.get('gradient_cost_x_forward'))} of them (its CPU time over "
        f"the forward pass's on this run). Caps: {cap}, {cost.get('steps')} steps; "
        f"{rejected if rejected is not None else 0} rejected (non-finite) candidate(s); "
        f"{fmt(cost.get('wall_s'))} s of wall time.</p>"
    )
    return note + _table(_frame(rows), "cost")


def tune_heldout(f: Folder) -> Section | None:
    """The start and tuned gains on fresh draws: mean, change in %, paired difference and win
    rate with their intervals."""
    h = f.csv("heldout.csv")
    if h is None:
        return None
    text = (
        "<p>The start and the tuned gains on draws the tune never saw (paired: the same "
        "draws for both): the change of the mean in %, the mean paired difference tuned - "
        "start and the rate at which the tuned gains win, with their bootstrap intervals.</p>"
    )
    if {"quantity", "start_mean", "tuned_mean", "change"} <= set(h.columns):
        rows = []
        for r in h.to_dict("records"):
            row = {"quantity": r["quantity"]}
            if "horizon_s" in r:
                row["horizon [s]"] = _Num(r["horizon_s"])
            row["draws"] = _Num(r.get("n_draws"))
            row["start mean"] = _Num(r["start_mean"])
            row["tuned mean"] = _Num(r["tuned_mean"])
            row["change"] = _Num(f"{100 * r['change']:+.1f} %" if not _nan(r["change"]) else "")
            if "mean_diff" in r:
                row["tuned - start [95 % CI]"] = _Num(
                    interval(r["mean_diff"], r["mean_diff_ci_low"], r["mean_diff_ci_high"])
                )
            if "win_rate" in r:
                row["tuned wins [95 % CI]"] = _Num(
                    interval(r["win_rate"], r["win_rate_ci_low"], r["win_rate_ci_high"])
                )
            if "start_diverged" in r:
                row["diverged start / tuned"] = _Num(
                    f"{r['start_diverged']} / {r['tuned_diverged']}"
                )
            rows.append(row)
        h = _frame(rows)
    return Section("Held-out draws", text + _table(h, "heldout"))


def tune_history(f: Folder) -> Section | None:
    """Every step of the tune (folded; a value a step does not have is blank) and the history
    figure."""
    h = f.csv("history.csv")
    if h is None:
        return None
    gains = [c for c in h.columns if c.startswith("gains.")]
    rest = [c for c in h.columns if c not in gains]
    parts = [_details(f"history.csv: the objective per step ({len(h)} steps)",
                      _table(_blank_nan(h[rest]), "history"), True)]  # fmt: skip
    if gains and "step" in h:  # a second table: a row of 20 columns does not fit a page
        g = _blank_nan(h[["step", *gains]]).rename(columns=lambda c: c.removeprefix("gains."))
        parts.append(_details("history.csv: the gains per step", _table(g, "history_gains")))
    return Section("History", "\n".join(parts), f.figures(("history.png", HISTORY_CAPTION)))


def _blank_nan(df: pd.DataFrame) -> pd.DataFrame:
    """`df` with NaN cells blank (a polish step has no CMA-ES generation mean)."""
    return df.astype(object).where(df.notna(), "")


# --- reproduce and the tail ---------------------------------------------------------------


def reproduce_tables(f: Folder) -> Section:
    """The printed-vs-ours table of every CSV with `X` and `X_printed` columns."""
    parts = [f"<p>folder <code>{_e(f.out.name)}</code></p>"]
    for path in _csvs(f.out):
        t = printed_vs_ours(_read_csv(path))
        if t is not None:
            parts.append(f"<h3>Printed vs ours: {_e(path.name)}</h3>")
            parts.append(_table(t, f"printed_{path.stem}"))
    return Section("Reproduce", "\n".join(parts))


def other_tables(f: Folder) -> Section | None:
    """Every CSV of the folder no section showed."""
    rest = [p for p in _csvs(f.out) if p.name not in f.used]
    if not rest:
        return None
    parts = [_csv_section(p, open_=f.kind == "reproduce") for p in rest]
    return Section("Tables" if f.kind == "reproduce" else "Other tables", "\n".join(parts))


def other_figures(f: Folder) -> Section | None:
    """Every PNG of the folder no section showed, with a caption by its kind of name."""
    rest = [p.name for p in _pngs(f.out) if p.name not in f.shown]
    if not rest:
        return None
    title = "Figures" if f.kind == "reproduce" else "Other figures"
    return Section(title, "", f.figures(*((n, generic_caption(n)) for n in rest)))


def run_facts(f: Folder) -> Section | None:
    """The manifest's facts: versions, platform, devices, dtype, throughput, compile time and
    its share of the wall time, the compilation cache."""
    man = f.man
    if man is None:
        return None
    keys = ("versions", "platform", "devices", "process_count", "dtype", "robot_steps_per_s",
            "robot_steps_run", "compile_s", "run_s", "tune_s", "wall_s", "compile_cache",
            "chunk", "n_chunks", "resumed", "evaluations", "rejected_steps",
            "stopped_early")  # fmt: skip
    facts = {}
    for k in keys:
        if k in man:
            v = man[k]
            if isinstance(v, dict):
                v = ", ".join(f"{a} {fmt(b)}" for a, b in v.items())
            elif isinstance(v, list):
                v = ", ".join(str(x) for x in v) if v else "none"
            facts[k] = v
    share = compile_share(man)
    if share is not None:
        facts["compile share of the wall time"] = f"{100 * share:.0f} %"
    return Section("Run facts (manifest.json)", _kv(facts))


def compile_share(man: dict) -> float | None:
    """The compile time's share of the wall time of a run's manifest (None if unknown)."""
    c, wall = man.get("compile_s"), man.get("wall_s")
    total = sum(c.values()) if isinstance(c, dict) else c
    if not isinstance(total, (int, float)) or not isinstance(wall, (int, float)) or wall <= 0:
        return None
    return min(float(total) / float(wall), 1.0)


# the sections of each kind of folder, in page order; then the tail of every report
def sweep_robustness(f: Folder) -> Section | None:
    """The headline sentences and the tolerance margins (the report's first lines), with the
    margin and degradation-curve figures (robust/report.py says what is shown)."""
    # deferred: jax (robust.report); the report imports no jax at the top
    from .robust import report as rr

    lines = rr.headline(f.out)
    rows = rr.margin_rows(f.out)
    figs = f.figures(*rr.figures(f.out))
    if not lines and rows is None and not figs:
        return None
    parts = []
    if lines:
        items = "".join(f"<li>{_e(x)}</li>" for x in lines)
        parts.append(f'<ul class="headline">{items}</ul>')
    if rows is not None:
        f.used.add("margins.csv")
        parts.append("<h3>Tolerance margins (margins.csv)</h3>")
        parts.append(_table(rows.astype(object), "margins"))
    return Section("Headline", "\n".join(parts), figs)


def robust_study(f: Folder) -> Section | None:
    """A worst-case search or a Sobol study: its section as robust/output.py builds it."""
    parts = robust_sections(f.out, f.man, f.used, _table)
    if not parts:
        return None
    title = re.sub(r"</?h2>", "", parts[0])
    return Section(title, "\n".join(parts[1:]))


SECTIONS: dict[str, tuple[SectionFn, ...]] = {
    "sweep": (
        sweep_robustness,
        sweep_study,
        sweep_detection,
        sweep_summary,
        sweep_paired,
        sweep_sensitivity,
    ),
    "worst": (robust_study,),
    "sobol": (robust_study,),
    "tune": (tune_study, tune_heldout, tune_history),
    "reproduce": (reproduce_tables,),
}
TAIL: tuple[SectionFn, ...] = (other_tables, other_figures, run_facts)


# --- captions -----------------------------------------------------------------------------

DIST_CAPTION = (
    "The distribution of {m} per scheme over the draws that did not diverge: histogram "
    "(left) and ECDF (right: the fraction of draws at or below x). Lower is better: a curve "
    "further left is the better scheme on {m}; a long right tail is a scheme's bad draws. "
    "Schemes whose {m} is in different units get their own row. Axis: {label}."
)
VS_CAPTION = (
    "{m} of every draw against the drawn parameter it depends on most (the largest mean "
    "|Spearman rho| over schemes; rho per scheme in the legend). A trend says how {m} "
    "degrades as that parameter grows; a spread at one value is what the other drawn "
    "parameters add."
)
FOREST_CAPTION = (
    "Forest plot: for every plot metric and pair of schemes, the mean paired difference "
    "A - B with its bootstrap interval; the win rate P(A < B) is written at the right. A row "
    "left of zero with its interval clear of zero: A is better on that metric. A metric in "
    "different units for A and B is named in its panel, not drawn."
)
PAIRED_CAPTION = (
    "The per-draw difference A - B of {m} over the draws both schemes survived, one panel "
    "per pair: histogram with a rug of every difference, the mean (solid) and median "
    "(dashed) with their bootstrap intervals (bands), zero (black). Mass left of zero: A is "
    "better; the legend gives the numbers and the win rate."
)
ROC_CAPTION = (
    "ROC of the alarm |{e}_hat| > c over the threshold grid, one curve per scheme and cell: "
    "p_d against p_fa on linear axes (left) and on a log p_fa axis (middle: a hollow marker "
    "at the tick 0 is p_fa = 0, no false alarm in any draw), and p_d (solid) and p_fa "
    "(dashed) against the threshold c (right). A star is the operating point at the target "
    "p_fa. Up and left is better; the legend gives each curve's AUC and operating point."
)
DELAY_CAPTION = (
    "ECDF of the detection delay (alarm - fault onset) of the alarm on |{e}_hat| at each "
    "operating point, over the draws with a fault: a curve ends at its p_d. Further left is "
    "faster, higher is more often detected."
)
HISTORY_CAPTION = (
    "The tune's history: the objective J per step (left; the star is the best step) and "
    "each gain relative to its start (right). A flat end is convergence."
)
COMPARE_CAPTION = (
    "The base scenario run with the start gains and with the tuned gains: the path, the "
    "position and heading errors, both inputs with their limits, and each objective term "
    "(weight x mean over the training draws) before and after."
)


def generic_caption(name: str) -> str:
    """The caption of a figure no section claimed, by its kind of name."""
    known = {"run.png": "One recorded run: path, errors, velocities, inputs and estimates."}
    if name in known:
        return known[name]
    m = re.match(r"(dist|vs|paired|roc|delay)_(.+)\.png$", name)
    if m:
        what, x = m.groups()
        return {"dist": DIST_CAPTION.format(m=x, label=x), "vs": VS_CAPTION.format(m=x),
                "paired": PAIRED_CAPTION.format(m=x), "roc": ROC_CAPTION.format(e=x),
                "delay": DELAY_CAPTION.format(e=x)}[what]  # fmt: skip
    return f"{Path(name).stem.replace('_', ' ')}."


# --- shared pieces ------------------------------------------------------------------------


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


def _split(df: pd.DataFrame, plot: list[str], name: str) -> list[str]:
    """The rows of the plot metrics as a table, the other metrics' rows folded below it."""
    if not plot or "metric" not in df or not df.metric.isin(plot).any():
        return [_table(df, name)]
    rest = df[~df.metric.isin(plot)]
    parts = [_table(df[df.metric.isin(plot)], name)]
    if len(rest):
        parts.append(
            _details(f"every other metric ({len(rest)} rows)", _table(rest, f"{name}_other"))
        )
    return parts


def _spec_and_base(man: dict) -> list[str]:
    parts = []
    if man.get("spec_table") is not None:
        text = f"<pre>{_e(json.dumps(man['spec_table'], indent=2))}</pre>"
        parts.append(_details("spec as read", text))
    base = _base_file(man)
    if base is not None:
        text = f"<pre>{_e(base.read_text(errors='replace'))}</pre>"
        parts.append(_details(f"base scenario ({base.name})", text))
    elif man.get("base"):
        parts.append(f"<p>base scenario {_e(man['base'])}: the file is no longer there</p>")
    return parts


# --- HTML pieces --------------------------------------------------------------------------


def _frame(rows: Any) -> pd.DataFrame:
    """A table of cells kept as they are (object columns: pandas would turn the `_Num` and
    `_Unit` cells into plain strings)."""
    return pd.DataFrame(rows, dtype=object)


class _Num(str):
    """A cell shown as a number (right-aligned, not wrapped): a value or an interval."""

    def __new__(cls, v: Any):
        v = v.item() if hasattr(v, "item") else v
        return super().__new__(cls, "" if v is None else fmt(v))


class _Unit(str):
    """A unit cell: wrapped only between the terms of a sum ("(m/s)^2 s + (rad/s)^2 s"),
    never inside one ("V^2 s")."""

    def __new__(cls, v: Any):
        text = "" if _nan(v) else str(v)
        return super().__new__(cls, " + ".join(t.replace(" ", "\u00a0") for t in text.split(" + ")))


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _anchor(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")


def _kv(d: dict) -> str:
    """A table of facts, one per row; a fact the manifest does not have (None) is left out."""
    rows = "".join(
        f"<tr><th>{_e(k)}</th><td>{_e(fmt(v))}</td></tr>" for k, v in d.items() if v is not None
    )
    return f'<table class="kv">{rows}</table>'


def _details(summary: str, inner: str, open_: bool = False) -> str:
    attr = " open" if open_ else ""
    return f"<details{attr}><summary>{_e(summary)}</summary>{inner}</details>"


def _table(df: pd.DataFrame, name: str) -> str:
    head = "".join(f"<th>{_e(c)}</th>" for c in df.columns)
    body = []
    for row in df.itertuples(index=False):
        cells = []
        for v in row:
            v = v.item() if hasattr(v, "item") else v
            if isinstance(v, _Num) or (isinstance(v, (int, float)) and not isinstance(v, bool)):
                cls = ' class="n"'
            elif isinstance(v, _Unit):
                cls = ' class="u"'
            else:
                cls = ""
            cells.append(f"<td{cls}>{_e(fmt(v))}</td>")
        body.append(f"<tr>{''.join(cells)}</tr>")
    return (
        f'<div class="scroll"><table class="data sortable" data-name="{_e(name)}"><thead><tr>'
        f"{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div>"
    )


# columns of a folder's CSV that the page leaves out (they stay in the file): the bin's index
# and centre beside its bounds, counts that are 0 or constant in every row of a finished study
HIDDEN = {
    "curves.csv": ("bin", "x", "n_nonfinite", "n_boot"),
    "curves_paired.csv": ("bin", "x", "n_boot"),
    "pass_rates.csv": ("bin", "x"),
}


def _csv_section(path: Path, open_: bool) -> str:
    df = _read_csv(path)
    hidden = [c for c in HIDDEN.get(path.name, ()) if c in df]
    df = df.drop(columns=hidden)
    note = f"<p>not shown (in the file): {', '.join(hidden)}</p>" if hidden else ""
    if len(df) > MAX_ROWS:
        note += f"<p>first {MAX_ROWS} of {len(df)} rows</p>"
        df = df.head(MAX_ROWS)
    return _details(
        f"{path.name} ({len(df)} rows)", note + _table(_with_intervals(df), path.stem), open_
    )


def _figure_html(out: Path, shown: Shown) -> str:
    data = base64.b64encode((out / shown.file).read_bytes()).decode("ascii")
    return (
        f'<figure id="fig-{_e(Path(shown.file).stem)}"><img alt="{_e(shown.file)}" '
        f'src="data:image/png;base64,{data}"><figcaption><b>{_e(shown.file)}</b>: '
        f"{_e(shown.caption)}</figcaption></figure>"
    )


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.5em auto;
max-width:1320px;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0;font-size:.85em}
td,th{border:1px solid #ddd;padding:.2em .45em;vertical-align:top}
th{background:#f3f3f3;text-align:left;font-weight:600;overflow-wrap:anywhere}
table.data th{cursor:pointer}td.n{text-align:right;font-variant-numeric:tabular-nums;
white-space:pre}
table.kv th{width:13em}figure{margin:1em 0}img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.85em;color:#444;max-width:60em}pre{background:#f7f7f7;padding:.6em;
overflow:auto}.sw{display:inline-block;width:.9em;height:.9em;margin:0 .3em 0 .8em;
vertical-align:middle}details{margin:.4em 0}summary{cursor:pointer}.scroll{overflow-x:auto}
nav.toc{background:#fafafa;border:1px solid #e3e3e3;padding:.3em 1em;display:inline-block}
nav.toc ol{margin:.3em 0;padding-left:1.4em}.note{background:#fff8e1;padding:.4em .6em;
border-left:3px solid #e0a800}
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


def _page(title: str, sections: list[Section], out: Path) -> str:
    toc, body = [], []
    seen: set[str] = set()
    for s in sections:
        a = _anchor(s.title) or "section"
        while a in seen:
            a += "-2"
        seen.add(a)
        n = f" ({len(s.figures)} figure{'s' if len(s.figures) != 1 else ''})" if s.figures else ""
        toc.append(f'<li><a href="#{a}">{_e(s.title)}</a>{n}</li>')
        figs = "".join(_figure_html(out, f) for f in s.figures)
        body.append(f'<section id="{a}"><h2>{_e(s.title)}</h2>{s.html}{figs}</section>')
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{_e(title)}</title><style>{CSS}</style></head><body>"
        f"<h1>{_e(title)}</h1><p>written by nwmr_jax {_e(__version__)} "
        "(<code>nwmr report</code>); self-contained: figures embedded, no network.</p>"
        f'<nav class="toc"><b>Contents</b><ol>{"".join(toc)}</ol></nav>'
        + "\n".join(body)
        + f"<script>{SCRIPT}</script></body></html>\n"
    )
