"""Degradation curves: each metric's statistics per bin of a severity, per scheme.

A severity is a drawn quantity whose effect the study asks about (a fault size, a slip
amplitude): a grid axis, a `[[draw]]` with `severity = true`, or the key of a `[[curve]]`
table. Its draws are split into bins, the same bins for every scheme (a draw's severity does
not depend on the scheme), and per bin, scheme and metric `curves.csv` holds what the summary
holds for the whole sweep (`stats.summary`, the same definitions):

- bins: a grid axis, or a `choice` draw, has one bin per value; a continuous draw has `bins`
  equal-count bins (default 10): the draws sorted by severity (ties in draw order), bin b
  holding ranks [b n / bins, (b + 1) n / bins). `lo`, `hi` are the smallest and largest
  severity in the bin and `x` their median, where the curve is drawn;
- the mean, median, p95 and CVaR95 over the surviving draws with finite values, each with its
  percentile bootstrap interval (the bootstrap of `stats.summary`, with its own resamples per
  bin), and the failure rate (diverged draws) with its Wilson interval.

The other drawn quantities vary within each bin: a bin's statistics are over them as drawn.
With two or more schemes, `curves_paired.csv` holds per bin the paired comparison
(`stats.paired`: win rate and mean difference A - B with their intervals). On a grid axis
with a `baseline` value, it also holds each scheme's paired difference between every cell and
the baseline cell: the cells share their random values (common random numbers), so a draw of
the cell is compared with the same draw at the baseline (scheme_a = scheme_b, `baseline` set).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from .. import stats

DEFAULT_BINS = 10
STAT_COLUMNS = ("mean", "median", "p95", "cvar95")
CURVE_COLUMNS = (
    "axis",
    "bin",
    "lo",
    "hi",
    "x",
    "scheme",
    "metric",
    "n_draws",
    "n_diverged",
    "n_nonfinite",
    *(c for s in STAT_COLUMNS for c in (s, f"{s}_ci_low", f"{s}_ci_high")),
    "failure_rate",
    "failure_rate_ci_low",
    "failure_rate_ci_high",
    "n_boot",
)
PAIR_COLUMNS = (
    "axis",
    "bin",
    "lo",
    "hi",
    "x",
    "scheme_a",
    "scheme_b",
    "baseline",
    "metric",
    "n_counted",
    "n_both_ok",
    "win_rate_a",
    "win_rate_ci_low",
    "win_rate_ci_high",
    "mean_diff",
    "mean_diff_ci_low",
    "mean_diff_ci_high",
    "n_boot",
)


@dataclasses.dataclass(frozen=True)
class Axis:
    """A severity axis: the drawn `key`, its binning, the metrics that get a curve (empty:
    the sweep's plot and requirement metrics) and, on a grid axis, the baseline value the
    cells are compared with (None: no comparison of cells)."""

    key: str
    bins: int = DEFAULT_BINS
    discrete: bool = False  # a grid axis or a choice draw: one bin per value
    grid: bool = False  # a grid axis: its cells share their random values
    metrics: tuple[str, ...] = ()
    baseline: float | None = None


def severities(draws: pd.DataFrame, key: str) -> pd.Series:
    """The severity of every draw (index: draw), from the first scheme's rows."""
    first = draws["scheme"].iloc[0]
    d = draws[draws["scheme"] == first]
    return pd.Series(d[key].to_numpy(np.float64), index=d["draw"].to_numpy()).sort_index()


def bin_of(values: np.ndarray, axis: Axis) -> tuple[np.ndarray, int]:
    """(bin of each value, number of bins): one bin per distinct value of a discrete axis
    (ascending), else equal-count bins of the ranks (module docstring)."""
    values = np.asarray(values, np.float64)
    if axis.discrete:
        distinct, idx = np.unique(values, return_inverse=True)
        return idx.astype(np.int64), len(distinct)
    n = len(values)
    k = max(1, min(axis.bins, n))
    rank = np.empty(n, np.int64)
    rank[np.argsort(values, kind="stable")] = np.arange(n)
    return rank * k // max(n, 1), k


def bins_table(draws: pd.DataFrame, axis: Axis) -> pd.DataFrame:
    """Per draw (index) its severity `value` and `bin`, and per bin its `lo`, `hi`, `x`."""
    sev = severities(draws, axis.key)
    b, _ = bin_of(sev.to_numpy(), axis)
    t = pd.DataFrame({"value": sev.to_numpy(), "bin": b}, index=sev.index)
    g = t.groupby("bin")["value"]
    t["lo"], t["hi"] = t["bin"].map(g.min()), t["bin"].map(g.max())
    t["x"] = t["bin"].map(g.median())
    return t


def _bin_frames(draws: pd.DataFrame, axis: Axis):
    """(bin, lo, hi, x, the rows of the bin's draws) in bin order."""
    t = bins_table(draws, axis)
    per_draw = draws["draw"].map(t["bin"]).to_numpy()
    for b, g in t.groupby("bin", sort=True):
        yield (
            int(b),
            float(g["lo"].iloc[0]),
            float(g["hi"].iloc[0]),
            float(g["x"].iloc[0]),
            (draws[per_draw == b]),
        )


def curves(
    draws: pd.DataFrame,
    schemes: list[str],
    drawn: list[str],
    axes: list[Axis],
    metrics: list[str],
    n_boot: int = 200,
    level: float = 0.95,
    seed: int = 0,
) -> pd.DataFrame:
    """`curves.csv`: per axis, bin, scheme and metric (of the axis's metrics, else `metrics`)
    the statistics of the module docstring."""
    parts = []
    for i, ax in enumerate(axes):
        ms = list(ax.metrics or metrics)
        for b, lo, hi, x, d in _bin_frames(draws, ax):
            s = stats.summary(d, schemes, drawn, n_boot, level, seed, ms, stream=(100 + i, b))
            if s.empty:
                continue
            s = s.rename(columns={f"p50{c}": f"median{c}" for c in ("", "_ci_low", "_ci_high")})
            parts.append(s.assign(axis=ax.key, bin=b, lo=lo, hi=hi, x=x))
    if not parts:
        return pd.DataFrame(columns=list(CURVE_COLUMNS))
    return pd.concat(parts, ignore_index=True)[list(CURVE_COLUMNS)]


def curve_pairs(
    draws: pd.DataFrame,
    schemes: list[str],
    drawn: list[str],
    axes: list[Axis],
    metrics: list[str],
    n_boot: int = 200,
    level: float = 0.95,
    seed: int = 0,
    n_draws: int | None = None,
    grid_keys: list[str] | tuple = (),
) -> pd.DataFrame:
    """`curves_paired.csv`: per axis and bin, every pair of schemes' paired comparison, and on
    a grid axis with a baseline each scheme's cells against the baseline cell (`n_draws`, the
    random draws per cell, and `grid_keys` identify a draw's partner in the other cell)."""
    parts = []
    for i, ax in enumerate(axes):
        ms = list(ax.metrics or metrics)
        for b, lo, hi, x, d in _bin_frames(draws, ax):
            if len(schemes) >= 2:
                p = stats.paired(d, schemes, drawn, n_boot, level, seed, ms, stream=(100 + i, b))
                parts.append(p.assign(axis=ax.key, bin=b, lo=lo, hi=hi, x=x, baseline=math.nan))
        if ax.grid and ax.baseline is not None:
            for j, s in enumerate(schemes):
                c = cell_differences(
                    draws,
                    s,
                    ax.key,
                    ax.baseline,
                    n_draws,
                    grid_keys,
                    drawn,
                    ms,
                    n_boot,
                    level,
                    seed,
                    stream=(200 + i, j),
                )
                parts.append(c)
    parts = [p for p in parts if len(p)]
    if not parts:
        return pd.DataFrame(columns=list(PAIR_COLUMNS))
    return pd.concat(parts, ignore_index=True)[list(PAIR_COLUMNS)]


def cell_differences(
    draws: pd.DataFrame,
    scheme: str,
    key: str,
    baseline: float,
    n_draws: int | None,
    grid_keys,
    drawn: list[str],
    metrics: list[str] | None = None,
    n_boot: int = 200,
    level: float = 0.95,
    seed: int = 0,
    stream: tuple[int, ...] = (),
) -> pd.DataFrame:
    """Scheme `scheme` at every cell of grid axis `key` against itself at `key = baseline`,
    draw by draw: the draw of the other cell with the same replicate (draw % n_draws) and the
    same values of the other grid axes is its partner (`stats.paired`'s statistics, with
    scheme_a = scheme_b = `scheme`: "A" is the cell, "B" the baseline)."""
    d = draws[draws["scheme"] == scheme]
    if n_draws is None:
        raise ValueError("cell_differences needs n_draws (the random draws per grid cell)")
    others = [k for k in grid_keys if k != key]
    values = np.unique(d[key].to_numpy(np.float64))
    if not np.any(values == baseline):
        raise ValueError(f"{key} = {baseline:g} is not a value of the grid ({values.tolist()})")
    pid = (d["draw"].to_numpy() % n_draws).astype(np.int64)
    mult = n_draws
    for k in others:  # a partner id: the replicate and the other axes' cell indices
        _, idx = np.unique(d[k].to_numpy(np.float64), return_inverse=True)
        pid = pid + mult * idx
        mult *= int(idx.max()) + 1
    d = d.assign(draw=pid)
    base = d[d[key].to_numpy(np.float64) == baseline].assign(scheme="b")
    rows = []
    for b, v in enumerate(values):
        if v == baseline:
            continue
        cell = d[d[key].to_numpy(np.float64) == v].assign(scheme="a")
        both = pd.concat([cell, base], ignore_index=True)
        p = stats.paired(both, ["a", "b"], drawn, n_boot, level, seed, metrics, (*stream, b))
        rows.append(
            p.assign(
                scheme_a=scheme,
                scheme_b=scheme,
                axis=key,
                bin=b,
                lo=v,
                hi=v,
                x=v,
                baseline=float(baseline),
            )
        )
    if not rows:
        return pd.DataFrame(columns=list(PAIR_COLUMNS))
    return pd.concat(rows, ignore_index=True)[list(PAIR_COLUMNS)]
