"""Robustness statistics of a sweep's `draws.parquet`: summary, paired comparison, sensitivity.

Every metric is a cost (lower is better). Statistics are taken over the draws that did not
diverge; a diverged draw counts in `failure_rate` and nowhere else, so no aggregate is NaN
while at least one draw of the scheme survived (with none, the statistics are empty). A
surviving draw whose metric is infinite by definition (a detection delay of a fault that was
never detected) is counted in `n_nonfinite` and left out of that metric's statistics.

- summary: mean, std (ddof 1; 0 for a single draw), p5, p50, p95, p99 (linear interpolation,
  numpy's default), CVaR95 = the mean of the values at or above p95 (the worst 5 %), and the
  failure rate with its Wilson score interval. Confidence intervals of the statistics are
  percentile bootstrap intervals over `n_boot` resamples of the surviving draws (bootstrap
  quantiles use the inverted empirical CDF). To bound the cost, n_boot is reduced to keep
  n_boot * n_draws <= 2e7 (at that size the intervals are tiny); the number used is a column.
- paired: per pair of schemes (A, B) and metric, over the draws where not both diverged:
  win_rate = P(A beats B), where a draw that only B survived is a loss for A and ties count
  half; over the draws that both survived: the mean and median of A - B, with bootstrap CIs
  of the mean and median difference and the win rate (the same resampled draws for all;
  a resample's median is its inverted-empirical-CDF median, as in the summary).
- sensitivity: Spearman rank correlation (average ranks) of each drawn parameter with each
  metric, per scheme, over surviving draws; 0 where either column is constant.
- per grid cell (`by_cell`): with grid axes, the pooled rows (every draw; `pooled` True and
  the grid columns empty) and then one group of rows per cell of the grid axes (the grid
  values as columns), each computed as the pooled rows of a sweep of that cell alone would be
  (the same bootstrap streams), so a cell's rows equal those of a one-cell sweep with the
  same draws.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pandas as pd

QUANTILES = {"p5": 0.05, "p50": 0.50, "p95": 0.95, "p99": 0.99}
STATS = ("mean", "std", *QUANTILES, "cvar95")
BOOT_BUDGET = 2e7


def n_boot_for(n: int, n_boot: int) -> int:
    if n <= 1 or n_boot <= 0:
        return 0
    return int(min(n_boot, max(20, BOOT_BUDGET // n)))


def point_stats(x: np.ndarray) -> dict[str, float]:
    """The summary statistics of the surviving values `x` (float64)."""
    if len(x) == 0:
        return {s: math.nan for s in STATS}
    out = {"mean": float(np.mean(x)), "std": float(np.std(x, ddof=1)) if len(x) > 1 else 0.0}
    qs = np.quantile(x, list(QUANTILES.values()))
    for name, q in zip(QUANTILES, qs, strict=True):
        out[name] = float(q)
    out["cvar95"] = float(np.mean(x[x >= out["p95"]]))
    return out


def _boot_stats(xs: np.ndarray, counts: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of resamples of the sorted values `xs`, `counts[b, i]` copies of xs[i]
    (every resample at once: a quantile is the first sorted value whose cumulative count
    reaches p n, CVaR95 the mean from the p95 on)."""
    n = xs.shape[0]
    mean = counts @ xs / n
    var = np.maximum(counts @ (xs * xs) / n - mean * mean, 0.0) * (n / (n - 1))
    out: dict[str, np.ndarray] = {"mean": mean, "std": np.sqrt(var)}
    cws = np.cumsum(counts, axis=1)
    rows = np.arange(len(counts))
    for name, p in QUANTILES.items():
        k = np.minimum((cws < p * n).sum(axis=1), n - 1)
        out[name] = xs[k]
        if name == "p95":
            tail_cx = np.cumsum((counts * xs)[:, ::-1], axis=1)[:, ::-1]
            tail_c = np.cumsum(counts[:, ::-1], axis=1)[:, ::-1]
            out["cvar95"] = tail_cx[rows, k] / tail_c[rows, k]
    return out


def _resample_counts(rng: np.random.Generator, n: int, b: int) -> np.ndarray:
    """b multinomial resamples of n draws, as copies per draw (b x n, as floats for BLAS);
    the same numbers as b successive rng.integers(0, n, n)."""
    idx = rng.integers(0, n, (b, n)) + n * np.arange(b)[:, None]
    return np.bincount(idx.ravel(), minlength=b * n).reshape(b, n).astype(np.float64)


def boot_ci(
    x: np.ndarray,
    n_boot: int,
    level: float,
    rng: np.random.Generator,
    counts: np.ndarray | None = None,
) -> dict[str, tuple[float, float]]:
    """Percentile bootstrap intervals of every statistic of `x`; `counts` (n_boot x len(x))
    are resampled draws shared by several metrics (drawn from `rng` if None)."""
    n = len(x)
    if n_boot == 0:
        return {s: (math.nan, math.nan) for s in STATS}
    order = np.argsort(x, kind="stable")
    xs = x[order]
    if counts is None:
        counts = _resample_counts(rng, n, n_boot)
    got = _boot_stats(xs, counts[:, order])
    a = (1.0 - level) / 2.0
    q = np.quantile(np.stack([got[s] for s in STATS]), [a, 1.0 - a], axis=1)
    return {s: (float(q[0, i]), float(q[1, i])) for i, s in enumerate(STATS)}


def wilson(k: int, n: int, level: float) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n."""
    if n == 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (0.0 if k == 0 else max(0.0, mid - half)), (1.0 if k == n else min(1.0, mid + half))


def metric_columns(df: pd.DataFrame, drawn: list[str], only=None) -> list[str]:
    """The metric columns of draws `df` (`only`: those of them, in `only`'s order)."""
    skip = {"draw", "scheme", "diverged", *drawn}
    # detection outputs (alarm times per threshold) have their own statistics: `detection`
    out = [c for c in df.columns if c not in skip and not c.startswith(("det_", "roc_"))]
    return out if only is None else [m for m in only if m in out]


def summary(
    df: pd.DataFrame,
    schemes: list[str],
    drawn: list[str],
    n_boot: int = 200,
    level: float = 0.95,
    seed: int = 0,
    metrics=None,
    stream: tuple[int, ...] = (),
) -> pd.DataFrame:
    """One row per scheme and metric (module docstring); `metrics`: only these; `stream`:
    extra words of the bootstrap's seed (a bin of a curve has its own resamples)."""
    rows = []
    metrics = metric_columns(df, drawn, metrics)
    for j, name in enumerate(schemes):
        d = df[df["scheme"] == name]
        n = len(d)
        fails = int(d["diverged"].sum())
        ok = d[~d["diverged"].astype(bool)]
        rng = np.random.default_rng([seed, *stream, j])
        nb_all = n_boot_for(len(ok), n_boot)
        shared = _resample_counts(rng, len(ok), nb_all) if nb_all else None
        f_lo, f_hi = wilson(fails, n, level)
        for m in metrics:
            x = ok[m].to_numpy(np.float64)
            finite = np.isfinite(x)
            x = x[finite]
            nb = n_boot_for(len(x), n_boot)
            row = {
                "scheme": name,
                "metric": m,
                "n_draws": n,
                "n_diverged": fails,
                "n_nonfinite": int((~finite).sum()),
                "failure_rate": fails / n if n else 0.0,
                "failure_rate_ci_low": f_lo,
                "failure_rate_ci_high": f_hi,
                "n_boot": nb,
            }
            st = point_stats(x)
            same = finite.all() and shared is not None
            ci = boot_ci(x, nb, level, rng, shared if same else None)
            for s in STATS:
                row[s] = st[s]
                row[f"{s}_ci_low"], row[f"{s}_ci_high"] = ci[s]
            rows.append(row)
    return pd.DataFrame(rows)


def paired(
    df: pd.DataFrame,
    schemes: list[str],
    drawn: list[str],
    n_boot: int = 200,
    level: float = 0.95,
    seed: int = 0,
    metrics=None,
    stream: tuple[int, ...] = (),
) -> pd.DataFrame:
    """One row per pair of schemes (A before B in the spec) and metric (module docstring);
    `metrics` and `stream` as in `summary`."""
    rows = []
    metrics = metric_columns(df, drawn, metrics)
    by = {s: df[df["scheme"] == s].set_index("draw").sort_index() for s in schemes}
    a_ = (1.0 - level) / 2.0
    for ia, a in enumerate(schemes):
        for ib in range(ia + 1, len(schemes)):
            b = schemes[ib]
            A, B = by[a], by[b].loc[by[a].index]
            da, db = A["diverged"].to_numpy(bool), B["diverged"].to_numpy(bool)
            counted = ~(da & db)
            both = ~da & ~db
            nb = n_boot_for(int(counted.sum()), n_boot)
            rng = np.random.default_rng([seed, *stream, 1000 + ia, ib])
            counts = _resample_counts(rng, int(counted.sum()), nb) if nb else None
            for m in metrics:
                xa, xb = A[m].to_numpy(np.float64), B[m].to_numpy(np.float64)
                # an infinite value (never detected) loses to a finite one, ties with another
                win = np.where(both, (xa < xb) + 0.5 * (xa == xb), np.where(db & ~da, 1.0, 0.0))[
                    counted
                ]
                fin = both & np.isfinite(xa) & np.isfinite(xb)
                d_fin = _finite_diff(xa, xb, fin)  # never inf - inf (no RuntimeWarning)
                diff = d_fin[counted]
                live = fin[counted].astype(np.float64)
                row = {
                    "scheme_a": a,
                    "scheme_b": b,
                    "metric": m,
                    "n_counted": int(counted.sum()),
                    "n_both_ok": int(both.sum()),
                    "win_rate_a": float(win.mean()) if len(win) else math.nan,
                    "mean_diff": float(diff.sum() / live.sum()) if live.sum() else math.nan,
                    "median_diff": float(np.median(d_fin[fin])) if fin.any() else math.nan,
                    "n_boot": nb,
                }
                if counts is not None:
                    n_c = len(win)
                    wins = counts @ win / n_c
                    with np.errstate(invalid="ignore", divide="ignore"):
                        diffs = (counts @ diff) / (counts @ live)
                    diffs = diffs[np.isfinite(diffs)]
                    row["win_rate_ci_low"], row["win_rate_ci_high"] = np.quantile(
                        wins, [a_, 1 - a_]
                    )
                    if len(diffs):
                        lo, hi = np.quantile(diffs, [a_, 1 - a_])
                    else:
                        lo = hi = math.nan
                    row["mean_diff_ci_low"], row["mean_diff_ci_high"] = lo, hi
                    med = _boot_median(diff, live, counts)
                    row["median_diff_ci_low"], row["median_diff_ci_high"] = (
                        np.quantile(med, [a_, 1 - a_]) if len(med) else (math.nan, math.nan)
                    )
                else:
                    for k in ("win_rate_ci_low", "win_rate_ci_high"):
                        row[k] = math.nan
                    for k in ("mean_diff_ci_low", "mean_diff_ci_high"):
                        row[k] = math.nan
                    for k in ("median_diff_ci_low", "median_diff_ci_high"):
                        row[k] = math.nan
                rows.append(row)
    cols = [
        "scheme_a", "scheme_b", "metric", "n_counted", "n_both_ok", "win_rate_a",
        "win_rate_ci_low", "win_rate_ci_high", "mean_diff", "mean_diff_ci_low",
        "mean_diff_ci_high", "median_diff", "median_diff_ci_low", "median_diff_ci_high",
        "n_boot",
    ]  # fmt: skip
    return pd.DataFrame(rows, columns=cols)


def _boot_median(diff: np.ndarray, live: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The median of `diff` over the `live` draws of each resample (`counts` rows), by the
    inverted empirical CDF; resamples without a live draw are left out."""
    keep = live > 0
    if not keep.any():
        return np.empty(0)
    order = np.argsort(diff[keep], kind="stable")
    xs = diff[keep][order]
    cw = np.cumsum(counts[:, keep][:, order], axis=1)
    total = cw[:, -1]
    ok = total > 0
    k = np.minimum((cw[ok] >= 0.5 * total[ok, None]).argmax(axis=1), len(xs) - 1)
    return xs[k]


def by_cell(table, df: pd.DataFrame, by, *args, **kw) -> pd.DataFrame:
    """`table(df, *args, **kw)` (`summary` or `paired`) per cell of the grid axes `by`: the
    pooled rows first (`pooled` True, the `by` columns empty), then each cell's rows in
    ascending grid order (`pooled` False, the cell's grid values in the `by` columns). The
    `by` columns and `pooled` stand before `metric`. Without `by`: `table(df, ...)` as is."""
    by = list(by)
    pooled = table(df, *args, **kw)
    if not by:
        return pooled
    parts = [pooled.assign(**{k: math.nan for k in by}, pooled=True)]
    for cell, dc in df.groupby(by, sort=True):
        cell = cell if isinstance(cell, tuple) else (cell,)
        rows = table(dc, *args, **kw)
        parts.append(rows.assign(**dict(zip(by, (float(v) for v in cell), strict=True)),
                                 pooled=False))  # fmt: skip
    out = pd.concat([p for p in parts if len(p)], ignore_index=True) if len(pooled) else parts[0]
    cols = list(pooled.columns)
    at = cols.index("metric") if "metric" in cols else len(cols)
    return out[[*cols[:at], *by, "pooled", *cols[at:]]]


def pooled_rows(table: pd.DataFrame) -> pd.DataFrame:
    """The pooled rows of a summary or paired table (all of them without grid axes)."""
    if "pooled" not in table.columns:
        return table
    keep = table["pooled"].astype(str).str.lower().isin(("true", "1"))
    return table[keep].reset_index(drop=True)


def cell_rows(table: pd.DataFrame) -> pd.DataFrame:
    """The per-cell rows of a summary or paired table (none without grid axes)."""
    if "pooled" not in table.columns:
        return table.iloc[0:0]
    keep = ~table["pooled"].astype(str).str.lower().isin(("true", "1"))
    return table[keep].reset_index(drop=True)


def paired_differences(df: pd.DataFrame, a: str, b: str, metric: str) -> np.ndarray:
    """The per-draw differences A - B of `metric` that `paired` averages: over the draws both
    schemes survived with finite values, in draw order."""
    A = df[df["scheme"] == a].set_index("draw").sort_index()
    B = df[df["scheme"] == b].set_index("draw").loc[A.index]
    xa, xb = A[metric].to_numpy(np.float64), B[metric].to_numpy(np.float64)
    fin = ~A["diverged"].to_numpy(bool) & ~B["diverged"].to_numpy(bool)
    fin &= np.isfinite(xa) & np.isfinite(xb)
    return _finite_diff(xa, xb, fin)[fin]


def _finite_diff(xa: np.ndarray, xb: np.ndarray, fin: np.ndarray) -> np.ndarray:
    """xa - xb where `fin`, 0 elsewhere, subtracting only there: an undetected fault's delay is
    inf in both schemes, and inf - inf would warn (and be NaN)."""
    out = np.zeros(len(xa), np.float64)
    out[fin] = xa[fin] - xb[fin]
    return out


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rho with average ranks; 0 where either column is constant."""
    if len(x) < 2:
        return 0.0
    rx = pd.Series(x).rank().to_numpy()
    ry = pd.Series(y).rank().to_numpy()
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return float(rx @ ry / den) if den > 0 else 0.0


def _rank_corr(rx: np.ndarray, ry: np.ndarray) -> float:
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return float(rx @ ry / den) if den > 0 else 0.0


def sensitivity(df: pd.DataFrame, schemes: list[str], drawn: list[str]) -> pd.DataFrame:
    """Spearman's rho of every drawn key with every metric, per scheme (ranks computed once
    per column; a metric with non-finite values is ranked on its finite rows)."""
    rows = []
    metrics = metric_columns(df, drawn)
    for s in schemes:
        d = df[(df["scheme"] == s) & ~df["diverged"].astype(bool)]
        ranks = {c: d[c].rank().to_numpy() for c in drawn}
        for m in metrics:
            y = d[m].to_numpy(np.float64)
            fin = np.isfinite(y)
            ry = pd.Series(y[fin]).rank().to_numpy()
            for p in drawn:
                if len(ry) < 2:
                    rho = 0.0
                elif fin.all():
                    rho = _rank_corr(ranks[p], ry)
                else:
                    rho = _rank_corr(pd.Series(d[p].to_numpy()[fin]).rank().to_numpy(), ry)
                rows.append({"scheme": s, "parameter": p, "metric": m, "spearman": rho,
                             "n": len(d)})  # fmt: skip
    out = pd.DataFrame(rows, columns=["scheme", "parameter", "metric", "spearman", "n"])
    return out.sort_values(["scheme", "parameter"], key=_order(schemes, drawn), kind="stable")


def _order(schemes: list[str], drawn: list[str]):
    pos = {**{s: i for i, s in enumerate(schemes)}, **{p: i for i, p in enumerate(drawn)}}
    return lambda col: col.map(pos)


def most_influential(sens: pd.DataFrame, metric: str) -> str | None:
    """The drawn parameter with the largest mean |rho| over schemes for `metric`."""
    d = sens[sens["metric"] == metric]
    if d.empty:
        return None
    score = d.assign(a=d["spearman"].abs()).groupby("parameter", sort=False)["a"].mean()
    return str(score.idxmax())


# --- fault detection and ROC (issue 10) ----------------------------------------------------
#
# From the per-draw first alarm times of a sweep with [detection]: for each scheme, watched
# estimate and grid threshold c_j, over the draws that did not diverge, counted as a reviewer
# counts them:
#   p_fa = P(any alarm) over the fault-free draws (for them every alarm is false);
#   p_d  = P(an alarm at or after the onset, at most `window` later, and none before it) over
#          the draws with a fault: a draw whose alarm was raised before the onset is a false
#          alarm of that draw, not a detection (an alarm still raised at the onset would
#          otherwise "detect" the fault with a delay shorter than the hold);
# each with its Wilson score interval, and the delay (alarm - onset) of the detected draws:
# median and p95. Two further named columns keep the other ways of counting:
#   p_fa_pooled = P(an alarm before the onset) over every surviving draw (fault-free draws and
#                 the pre-onset stretch of the faulty ones pooled);
#   p_d_any     = P(an alarm at or after the onset within the window) over the faulty draws,
#                 whatever came before the onset.
# AUC: the trapezoid area through (p_fa, p_d) with the ends (0, 0) and (1, 1), dominated
# thresholds left out (`auc`). The operating
# point at a target p_fa is the smallest grid threshold with p_fa <= target (the most
# sensitive admissible alarm); none where even the largest threshold alarms more, or where
# p_fa is undefined (no fault-free draw: `sweep.detection_tables` warns).

DETECTION_COLUMNS = (
    "scheme", "estimate", "threshold", "n_draws", "n_fault", "n_fault_free", "n_diverged",
    "p_fa", "p_fa_ci_low", "p_fa_ci_high", "p_fa_pooled",
    "p_d", "p_d_ci_low", "p_d_ci_high", "p_d_any", "delay_median", "delay_p95",
)  # fmt: skip


def alarm_columns(df: pd.DataFrame, estimate: str, j: int) -> tuple[np.ndarray, np.ndarray]:
    """(first alarm before the onset, first at or after it) at grid threshold j, per row."""
    tb = df[f"roc_{estimate}_tb_{j:02d}"].to_numpy(np.float64)
    ta = df[f"roc_{estimate}_ta_{j:02d}"].to_numpy(np.float64)
    return tb, ta


def detected(
    tb: np.ndarray, ta: np.ndarray, onset: np.ndarray, window: np.ndarray, any_: bool = False
) -> np.ndarray:
    """Per draw: its fault was detected (an alarm at or after the onset, at most `window`
    later, and, unless `any_`, no alarm before the onset)."""
    fault = np.isfinite(onset)
    delay = ta - np.where(fault, onset, 0.0)
    hit = fault & np.isfinite(ta) & (delay <= window)
    return hit if any_ else hit & ~np.isfinite(tb)


def detection(
    df: pd.DataFrame,
    grids: dict[str, dict[str, tuple]],
    level: float = 0.95,
    by: list[str] | tuple = (),
) -> pd.DataFrame:
    """One row per scheme, cell of the `by` columns (a sweep's grid axes), estimate and grid
    threshold (`grids[scheme][estimate]`, in that order); the counting: the comment above."""
    rows = []
    by = list(by)
    for scheme, per in grids.items():
        d = df[df["scheme"] == scheme]
        cells = d.groupby(by, sort=True) if by else [((), d)]
        for cell, dc in cells:
            cell = cell if isinstance(cell, tuple) else (cell,)
            bad = dc["diverged"].astype(bool).to_numpy()
            ok = dc[~bad]
            onset = ok["det_onset"].to_numpy(np.float64)
            fault = np.isfinite(onset)
            n, nf = len(ok), int(fault.sum())
            n_free = n - nf
            for est, thresholds in per.items():
                window = ok[f"det_{est}_window"].to_numpy(np.float64)
                for j, c in enumerate(thresholds):
                    tb, ta = alarm_columns(ok, est, j)
                    hit = detected(tb, ta, onset, window)
                    k_any = int(detected(tb, ta, onset, window, any_=True).sum())
                    alarm = np.isfinite(tb) | np.isfinite(ta)
                    k_fa, k_d = int((alarm & ~fault).sum()), int(hit.sum())
                    lo_fa, hi_fa = wilson(k_fa, n_free, level)
                    lo_d, hi_d = wilson(k_d, nf, level)
                    dl = (ta - np.where(fault, onset, 0.0))[hit]
                    row = dict(zip(DETECTION_COLUMNS, (
                        scheme, est, c, n, nf, n_free, int(bad.sum()),
                        k_fa / n_free if n_free else math.nan, lo_fa, hi_fa,
                        int(np.isfinite(tb).sum()) / n if n else math.nan,
                        k_d / nf if nf else math.nan, lo_d, hi_d,
                        k_any / nf if nf else math.nan,
                        float(np.median(dl)) if len(dl) else math.nan,
                        float(np.quantile(dl, 0.95)) if len(dl) else math.nan,
                    ), strict=True))  # fmt: skip
                    row.update(zip(by, cell, strict=True))
                    rows.append(row)
    cols = ["scheme", *by, *DETECTION_COLUMNS[1:]]
    return pd.DataFrame(rows, columns=cols)


def auc(p_fa: np.ndarray, p_d: np.ndarray) -> float:
    """Trapezoid area through the ROC points with the ends (0, 0) and (1, 1) added, the
    dominated points left out: p_d counts no draw that alarmed before the onset, so a low
    threshold can have a higher p_fa and a lower p_d than a higher one; such a point (below
    the p_d of a point with no larger p_fa) is one no one would choose. Where p_d never
    falls as p_fa grows, this is the plain trapezoid area."""
    x = np.concatenate([[0.0], np.asarray(p_fa, float), [1.0]])
    y = np.concatenate([[0.0], np.asarray(p_d, float), [1.0]])
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    order = np.lexsort((y, x))
    x, y = x[order], y[order]
    best = y >= np.maximum.accumulate(y)
    x, y = x[best], y[best]
    return float(np.sum(np.diff(x) * (y[1:] + y[:-1]) / 2.0))


def operating_points(
    table: pd.DataFrame, target_pfa: float, by: list[str] | tuple = ()
) -> pd.DataFrame:
    """Per scheme, `by` cell and estimate: the AUC and the row of the operating point at
    `target_pfa` (threshold NaN where no grid threshold keeps p_fa <= target)."""
    rows = []
    keys = ["scheme", *by, "estimate"]
    for cell, g in table.groupby(keys, sort=False):
        g = g.sort_values("threshold")
        ok = g[g["p_fa"] <= target_pfa]
        row = dict(zip(keys, cell, strict=True)) | {"target_pfa": target_pfa}
        row["auc"] = auc(g["p_fa"].to_numpy(), g["p_d"].to_numpy())
        pick = ok.iloc[0] if len(ok) else None
        for col in ("threshold", "p_fa", "p_d", "p_d_ci_low", "p_d_ci_high"):
            row[col] = float(pick[col]) if pick is not None else math.nan
        row["delay_median"] = float(pick["delay_median"]) if pick is not None else math.nan
        row["delay_p95"] = float(pick["delay_p95"]) if pick is not None else math.nan
        rows.append(row)
    return pd.DataFrame(rows)
