"""The [worst] and [sensitivity] tables of a sweep spec, validated with one-line errors.

`[worst]` configures `nwmr worst SPEC` (the worst-case search of `robust.worst`); an ordinary
`nwmr sweep` of the same spec ignores it:

    [worst]
    metric = "pos_max"        # maximise this metric ...
    # requirement = "pos_max <= 0.1"   # ... or minimise this [[requirement]]'s margin
    budget = 512              # simulations per scheme (the random baseline gets as many)
    initial = 64              # random draws that seed the search (part of the budget)
    population = 16           # CMA-ES candidates per generation (one batch)
    sigma = 0.25              # CMA-ES's first step, as a fraction of each side of the box
    gradient_steps = 0        # forward-mode ascent steps from the best point (smooth metrics)
    tail = 0.001              # normal / lognormal draws: the box is the [tail, 1 - tail]
                              # quantile range of the distribution

`[sensitivity]` chooses what a sweep says about the drawn keys' influence: `method = "rank"`
(the default: Spearman's rho per drawn key, `sensitivity.csv`) or `method = "sobol"` (Sobol
first-order and total indices with intervals, `robust.sobol`; `nwmr sweep` then runs the
Saltelli sample instead of the random draws):

    [sensitivity]
    method = "sobol"
    n_base = 1024             # base sample N (a power of 2): N (d + 2) runs per scheme
    resamples = 100           # bootstrap resamples of the intervals
    metrics = ["pos_rmse"]    # default: the spec's plot metrics
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ..params import leaf
from ..specs import ConfigError, check_keys, check_value, suggest


@dataclasses.dataclass(frozen=True)
class WorstSettings:
    """The [worst] table: what to make worst and the search's budget (`robust.worst`)."""

    metric: str = ""  # the metric to maximise ("" when a requirement is given)
    requirement: str = ""  # the label of the [[requirement]] whose margin is minimised
    budget: int = leaf(512, "simulations per scheme (the random baseline runs as many)", ge=2)
    initial: int = leaf(64, "random draws that seed the search (part of the budget)", ge=1)
    population: int = leaf(16, "CMA-ES candidates per generation (one batch)", ge=2, le=4096)
    sigma: float = leaf(0.25, "CMA-ES's first step, a fraction of each side of the box", gt=0, le=1)
    gradient_steps: int = leaf(
        0, "forward-mode ascent steps from the best point (each costs 1 + d simulations)", ge=0
    )
    tail: float = leaf(
        0.001, "normal / lognormal draws: the box is the [tail, 1 - tail] quantile range", gt=0,
        lt=0.5,
    )  # fmt: skip


WORST_KEYS = {
    "metric": "the metric to maximise (give metric or requirement)",
    "requirement": "a [[requirement]]'s label or name: its margin is minimised",
    **{
        f.name: f.metadata["doc"]
        for f in dataclasses.fields(WorstSettings)
        if f.name not in ("metric", "requirement")
    },
}


@dataclasses.dataclass(frozen=True)
class SobolSettings:
    """The [sensitivity] table with method = "sobol" (`robust.sobol`)."""

    n_base: int = leaf(1024, "base sample N (a power of 2): N (d + 2) runs per scheme", ge=2)
    resamples: int = leaf(100, "bootstrap resamples of the intervals", ge=10, le=100000)
    metrics: tuple[str, ...] = ()  # default: the spec's plot metrics


SENSITIVITY_KEYS = {
    "method": "rank (Spearman's rho, the default) or sobol (Sobol indices with intervals)",
    "n_base": "sobol: base sample N, a power of 2 (N (d + 2) runs per scheme)",
    "resamples": "sobol: bootstrap resamples of the intervals (default 100)",
    "metrics": "sobol: the metrics to analyse (default: the plot metrics)",
}
METHODS = ("rank", "sobol")
MAX_N_BASE = 2**20


def _numbers(table: dict, cls, path: str, source: str) -> dict:
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in table and "doc" in f.metadata:
            out[f.name] = check_value(
                table[f.name], f.default, f.metadata, f"{path}.{f.name}", source
            )
    return out


def _name(value: Any, names, kp: str, source: str, what: str) -> str:
    if not isinstance(value, str) or value not in names:
        raise ConfigError(
            f"{source}: {kp} = {value!r}: unknown {what}{suggest(value, names)}; "
            f"allowed: {', '.join(names)}"
        )
    return value


def worst_from_table(
    raw: Any, metrics, requirements, plot_metrics, source: str
) -> WorstSettings | None:
    """The [worst] table (None without one): `metrics` the names it may maximise,
    `requirements` the spec's [[requirement]]s. Without metric and requirement: the spec's
    only requirement if it has one, else the first plot metric."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: worst = {raw!r}: must be a table ([worst])")
    check_keys(raw, WORST_KEYS, "worst", source)
    kw = _numbers(raw, WorstSettings, "worst", source)
    if "metric" in raw and "requirement" in raw:
        raise ConfigError(f"{source}: worst: give metric or requirement, not both")
    labels = {
        **{q.label: q.label for q in requirements},
        **{q.name: q.label for q in requirements if q.name},
    }
    if "metric" in raw:
        names = [m for m in metrics if m != "diverged"]
        kw["metric"] = _name(raw["metric"], names, "worst.metric", source, "metric")
    elif "requirement" in raw:
        if not requirements:
            raise ConfigError(
                f"{source}: worst.requirement = {raw['requirement']!r}: the spec has no "
                "[[requirement]]; add one, or give worst.metric"
            )
        label = _name(raw["requirement"], list(labels), "worst.requirement", source, "requirement")
        kw["requirement"] = labels[label]
    elif len(requirements) == 1:
        kw["requirement"] = requirements[0].label
    else:
        kw["metric"] = plot_metrics[0]
    s = WorstSettings(**kw)
    if s.initial + s.population > s.budget:
        raise ConfigError(
            f"{source}: worst.budget = {s.budget}: must leave at least one generation after the "
            f"initial draws; allowed: >= initial + population = {s.initial + s.population}"
        )
    return s


def sensitivity_from_table(raw: Any, metrics, plot_metrics, source: str) -> SobolSettings | None:
    """The [sensitivity] table: SobolSettings for method = "sobol", None for "rank" (the
    ordinary sweep's rank correlations) or without a table."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: sensitivity = {raw!r}: must be a table ([sensitivity])")
    check_keys(raw, SENSITIVITY_KEYS, "sensitivity", source)
    method = _name(raw.get("method", "rank"), METHODS, "sensitivity.method", source, "method")
    if method == "rank":
        extra = sorted(set(raw) - {"method"})
        if extra:
            raise ConfigError(
                f"{source}: sensitivity.{extra[0]}: only for method = 'sobol' (method = 'rank' "
                "takes no settings)"
            )
        return None
    kw = _numbers(raw, SobolSettings, "sensitivity", source)
    n = kw.get("n_base", SobolSettings.n_base)
    if n & (n - 1) or n > MAX_N_BASE:
        raise ConfigError(
            f"{source}: sensitivity.n_base = {n}: must be a power of 2 (the Sobol' sequence is "
            f"balanced only then); allowed: 2, 4, 8, ..., {MAX_N_BASE}"
        )
    ms = raw.get("metrics", list(plot_metrics))
    if not isinstance(ms, list) or not ms:
        raise ConfigError(
            f"{source}: sensitivity.metrics = {ms!r}: must be a non-empty array of metric names"
        )
    names = [m for m in metrics if m != "diverged"]
    kw["metrics"] = tuple(
        _name(m, names, f"sensitivity.metrics.{j}", source, "metric") for j, m in enumerate(ms)
    )
    if len(set(kw["metrics"])) != len(kw["metrics"]):
        raise ConfigError(f"{source}: sensitivity.metrics = {ms!r}: a metric is listed twice")
    return SobolSettings(**kw)
