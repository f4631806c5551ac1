"""What a sweep's tables and figures say about the study they come from: `Study`.

The units of each scheme's metrics (effort's depends on the plant), axis labels with the
settling window, and which schemes can be compared on a metric; read from a sweep's
manifest.json (`study_from_manifest`), so the printed summary, the figures and the report
say the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from . import metrics as met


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

    def groups(self, metric: str) -> list[tuple[str | None, list[str]]]:
        """The schemes grouped by the unit of `metric` (one panel per group), in study order."""
        out: dict[str | None, list[str]] = {}
        for s in self.schemes:
            out.setdefault(self.unit(metric, s), []).append(s)
        return list(out.items())

    def comparable(self, metric: str, a: str, b: str) -> bool:
        return self.unit(metric, a) == self.unit(metric, b)


def study_from_manifest(man: dict) -> Study:
    """The Study of a sweep's manifest.json (older manifests lack inputs and t_settle)."""
    return Study(
        name=Path(str(man.get("spec", "sweep"))).stem,
        n_draws=int(man.get("n_total", 0)),
        horizon=float(man.get("dt", 0.0)) * int(man.get("n_steps", 0)),
        schemes=tuple(man["schemes"]),
        inputs=dict(man.get("inputs", {})),
        t_settle=man.get("t_settle"),
        drawn_units=dict(man.get("drawn_units", {})),
    )
