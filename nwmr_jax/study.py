"""What a sweep's tables and figures say about the study they come from: `Study`.

The units of each scheme's metrics (effort's depends on the plant), axis labels with the
settling window, what each drawn key is (its description and unit), which plant each scheme
drives and which schemes can be compared on a metric; read from a sweep's manifest.json
(`study_from_manifest`), so the printed summary, the CSV files, the figures and the report
say the same. `with_units` adds the unit column to a table of per-metric rows.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

from . import metrics as met

NOT_COMPARABLE = "not comparable"


def with_unit(name: str, unit: str | None) -> str:
    """An axis label or table heading: `name [unit]`, or the name alone where the unit is
    unknown."""
    return f"{name} [{unit}]" if unit else name


class Study(NamedTuple):
    """What a sweep's figures say about the study they come from."""

    name: str
    n_draws: int
    horizon: float
    schemes: tuple[str, ...]
    inputs: dict[str, str]  # scheme -> what its inputs are (metrics.input_kind)
    t_settle: float | None
    drawn_units: dict[str, str] = {}  # drawn key -> its unit ("" for a ratio)
    drawn_docs: dict[str, str] = {}  # drawn key -> its one-line description (params.leaf)
    plants: dict[str, str] = {}  # scheme -> the plant kind it drives (Scheme.plant)

    def title(self, what: str) -> str:
        return f"{what}  ({self.name}: {self.n_draws} draws, {self.horizon:g} s horizon)"

    def unit(self, metric: str, scheme: str) -> str | None:
        return met.unit(metric, self.inputs.get(scheme))

    def label(self, metric: str, scheme: str | None = None) -> str:
        """An axis label for `metric` (of `scheme`, for effort), unit and settling included."""
        scheme = scheme if scheme is not None else self.schemes[0]
        text = with_unit(metric, self.unit(metric, scheme))
        if metric in met.SETTLED:
            ts = f" = {self.t_settle:g} s" if self.t_settle is not None else ""
            text += f", over t >= t_settle{ts}"
        return text

    def drawn_unit(self, key: str) -> str | None:
        """The unit of drawn key `key`: "1" for a ratio (a leaf without a unit), None where
        the manifest does not say."""
        unit = self.drawn_units.get(key)
        return "1" if unit == "" else unit

    def drawn_label(self, key: str) -> str:
        """What drawn key `key` is, for an axis or a table: its description and unit, then
        the key, e.g. "time the fault starts [s] (faults.0.t_on)"; the key with its unit
        where the manifest has no description."""
        doc = self.drawn_docs.get(key)
        unit = self.drawn_unit(key)
        return f"{with_unit(doc, unit)} ({key})" if doc else with_unit(key, unit)

    def groups(self, metric: str) -> list[tuple[str | None, list[str]]]:
        """The schemes grouped by the unit of `metric` (one panel per group), in study order."""
        out: dict[str | None, list[str]] = {}
        for s in self.schemes:
            out.setdefault(self.unit(metric, s), []).append(s)
        return list(out.items())

    def comparable(self, metric: str, a: str, b: str) -> bool:
        return self.unit(metric, a) == self.unit(metric, b)

    def pair_unit(self, metric: str, a: str, b: str) -> str:
        """The unit of the difference A - B of `metric`, "" where unknown, or
        "not comparable: <unit of A> vs <unit of B>" where A and B have different units."""
        if not self.comparable(metric, a, b):
            return f"{NOT_COMPARABLE}: {self.unit(metric, a)} vs {self.unit(metric, b)}"
        return self.unit(metric, a) or ""

    def plant(self, scheme: str) -> str:
        """What scheme `scheme` drives, in words: "kinematic plant", "velocity plant
        (dc_servo model)"; from its input kind where the manifest has no plants."""
        kind = self.plants.get(scheme)
        model = self.inputs.get(scheme)
        if kind is None:
            return f"{model} inputs" if model else "unknown plant"
        if kind == "kinematic" or model in (None, kind):
            return f"{kind} plant"
        return f"{kind} plant ({model} model)"

    def plants_note(self) -> str | None:
        """A sentence for the paired comparison when the schemes drive different plants (a
        paired difference then compares closed loops, plants included); None when they all
        drive the same."""
        by = {s: self.plant(s) for s in self.schemes}
        if len(set(by.values())) <= 1:
            return None
        which = "; ".join(f"{s}: {p}" for s, p in by.items())
        return (
            f"the schemes drive different plants ({which}): a paired difference compares the "
            "closed loops, plant included, not the controllers on one plant"
        )


def study_from_manifest(man: dict) -> Study:
    """The Study of a sweep's manifest.json (older manifests lack inputs, t_settle, the drawn
    keys' descriptions and the plants). A spec given as a table (source "<sweep>") is named
    after its base scenario."""
    name = Path(str(man.get("spec", "sweep"))).stem
    if name.startswith("<") and man.get("base"):
        name = f"{Path(str(man['base'])).stem} sweep"
    return Study(
        name=name,
        n_draws=int(man.get("n_total", 0)),
        horizon=float(man.get("dt", 0.0)) * int(man.get("n_steps", 0)),
        schemes=tuple(man["schemes"]),
        inputs=dict(man.get("inputs", {})),
        t_settle=man.get("t_settle"),
        drawn_units=dict(man.get("drawn_units", {})),
        drawn_docs=dict(man.get("drawn_docs", {})),
        plants=dict(man.get("plants", {})),
    )


def with_units(table: Any, study: Study, metric: str = "metric") -> Any:
    """A copy of `table` (a DataFrame of per-metric rows) with a `unit` column right after
    its `metric` column: per row, the unit of its metric for its `scheme`, or, in a table of
    pairs (`scheme_a`, `scheme_b` columns), the unit of the difference A - B
    (`Study.pair_unit`: "not comparable: ..." where A's and B's units differ). A table with
    neither gets the unit of the metric where every scheme has the same, else "". An
    existing `unit` column is replaced. This is the one place the CSV files' units come
    from: summary.csv, paired.csv and every table of per-metric rows a sweep writes."""
    out = table.drop(columns=["unit"]) if "unit" in table.columns else table.copy()
    rows = out.to_dict("records")
    if {"scheme_a", "scheme_b"} <= set(out.columns):
        units = [study.pair_unit(r[metric], r["scheme_a"], r["scheme_b"]) for r in rows]
    elif "scheme" in out.columns:
        units = [study.unit(r[metric], r["scheme"]) or "" for r in rows]
    else:
        units = []
        for r in rows:
            found = {study.unit(r[metric], s) for s in study.schemes}
            units.append((found.pop() or "") if len(found) == 1 else "")
    out.insert(list(out.columns).index(metric) + 1, "unit", units)
    return out
