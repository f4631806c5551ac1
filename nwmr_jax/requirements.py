"""Requirements on a metric: `[[requirement]]` tables of a sweep spec.

A requirement says what a scheme must keep, and how often: `metric <= max` (or `>= min`)
with probability at least `p`, e.g. pos_max <= 0.10 m in 95 % of the draws. Per draw it is
met or not (`passes`), and by how much (`margin`, in the metric's unit: positive where it is
met, negative where it is violated); a diverged draw, or a draw whose metric is not finite,
fails it and has margin -inf. The statistics built on it (pass rates with their intervals,
the largest fault it tolerates, the worst case in the drawn box) treat every failure alike.

    [[requirement]]
    metric = "pos_max"
    max = 0.10            # or: min = ...
    p = 0.95              # default 0.95
    name = "position"     # optional; default "<metric> <= <max>"
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .specs import ConfigError, check_keys, number, suggest

KEYS = {
    "metric": "the metric the requirement bounds (a metric of the sweep's draws)",
    "max": "the metric must be <= max (give max or min)",
    "min": "the metric must be >= min (give max or min)",
    "p": "the probability with which it must hold, in (0, 1] (default 0.95)",
    "name": "a label for tables and figures (default: '<metric> <= <max>')",
}


@dataclasses.dataclass(frozen=True)
class Requirement:
    """metric <= bound (upper = True) or metric >= bound (upper = False), with probability p."""

    metric: str
    bound: float
    upper: bool = True
    p: float = 0.95
    name: str = ""

    @property
    def label(self) -> str:
        return self.name or f"{self.metric} {'<=' if self.upper else '>='} {self.bound:g}"

    def margin(self, values: Any, diverged: Any = None) -> np.ndarray:
        """By how much each draw meets it (bound - value for an upper bound, value - bound
        for a lower one; -inf for a diverged draw or a non-finite value)."""
        v = np.asarray(values, dtype=float)
        m = (self.bound - v) if self.upper else (v - self.bound)
        bad = ~np.isfinite(v)
        if diverged is not None:
            bad |= np.asarray(diverged, dtype=bool)
        return np.where(bad, -np.inf, m)

    def passes(self, values: Any, diverged: Any = None) -> np.ndarray:
        """Whether each draw meets it (a value equal to the bound does)."""
        return self.margin(values, diverged) >= 0


def from_tables(raw: Any, metrics, source: str) -> tuple[Requirement, ...]:
    """The `[[requirement]]` array of a spec, validated; `metrics` are the names it may bound."""
    if raw is None:
        return ()
    if not isinstance(raw, list) or not all(isinstance(r, dict) for r in raw):
        raise ConfigError(
            f"{source}: requirement = {raw!r}: must be an array of tables ([[requirement]])"
        )
    out = []
    metrics = list(metrics)
    for i, r in enumerate(raw):
        path = f"requirement.{i}"
        check_keys(r, KEYS, path, source)
        m = r.get("metric")
        if m not in metrics or m == "diverged":
            raise ConfigError(
                f"{source}: {path}.metric = {m!r}: unknown metric{suggest(m, metrics)}; "
                f"allowed: {', '.join(n for n in metrics if n != 'diverged')}"
            )
        if ("max" in r) == ("min" in r):
            raise ConfigError(f"{source}: {path}: give exactly one of max or min")
        upper = "max" in r
        bound = number(r["max" if upper else "min"], f"{path}.{'max' if upper else 'min'}", source)
        p = number(r.get("p", 0.95), f"{path}.p", source)
        if not 0 < p <= 1:
            raise ConfigError(f"{source}: {path}.p = {p!r}: out of range; allowed: (0, 1]")
        name = r.get("name", "")
        if not isinstance(name, str):
            raise ConfigError(f"{source}: {path}.name = {name!r}: must be a string")
        out.append(Requirement(m, bound, upper, p, name))
    labels = [q.label for q in out]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"{source}: requirement: two requirements are both {labels!r}")
    return tuple(out)


def describe(reqs) -> list[dict]:
    """The requirements as plain dicts (for manifest.json)."""
    return [
        {"metric": q.metric, "bound": q.bound, "upper": q.upper, "p": q.p, "label": q.label}
        for q in reqs
    ]
