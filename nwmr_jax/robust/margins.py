"""Tolerance margins: up to what severity does a scheme still meet a requirement?

For a requirement (`requirements.Requirement`: metric <= bound, or >= bound, with probability
p), a scheme and a severity axis s, every draw passes or fails (a diverged draw fails).
`margins.csv` holds, per requirement, axis and scheme:

- the overall pass rate with its Wilson interval, and `overall`: "meets" where the interval
  lies at or above p, "misses" where it lies below, "unresolved" where it contains p;
- the margin: the largest severity s* up to which P(pass | s) >= p holds, P marginal over the
  other drawn quantities (they vary as drawn), with a percentile bootstrap interval; or the
  status "holds everywhere" (P >= p over the whole drawn range: s* is its largest severity)
  or "fails from the smallest severity" (P < p already at the smallest drawn one: s* is it).

The estimator: the isotonic regression of the per-draw pass/fail on the severity (the
maximum-likelihood P that does not increase with s, by pool-adjacent-violators), and s* the
largest drawn severity at which it is >= p; the interval: the percentiles of s* over
bootstrap resamples of the draws (the same resampled draws for every scheme and requirement of
an axis, so the schemes' intervals are paired). Why this one:
- monotonicity is the one assumption a severity justifies; no shape is imposed. The pass
  rates of closed loops are not logistic: they sit on a plateau (below 1 where other drawn
  quantities fail some draws at any severity) and fall off a cliff where the loop loses
  control. On `sweeps/ch3_1_tolerance.toml` a logistic fit in s (tried first) put the 95 %
  crossing of the offset-point baselines at w_a = 0.24 although their pass rate is 0.86-0.92
  in every bin up to w_a = 0.66, never 0.95, and MFC-iPID's at 0.767 [0.766, 0.768], left of
  its cliff at 0.775 (a Hosmer-Lemeshow test rejected the first fit, not the second). The
  isotonic fit says "fails from the smallest severity" and 0.775;
- the bootstrap over draws carries the sampling error of the whole fit. Its known limit:
  where P is smooth the isotonic estimate converges at the cube-root rate and the plain
  bootstrap is not consistent for it in theory (Abrevaya & Huang 2005; Sen, Banerjee &
  Woodroofe 2010). Measured on pass/fail drawn from a known logistic curve (no simulation;
  `tests/test_curves_margins.py`), the nominal 95 % interval covered the true margin in 93 %
  of 400 replications of 1000 or 4000 continuous draws and in 94 % with 40 grid values: close
  to, and slightly below, its level. Where P has a cliff the margin is the cliff's location
  and its interval is narrow.
At the smallest severities the fit rests on few draws: where P sits just below p there, the
first draws can pass often enough to put s* (and its interval) within the first few percent
of the range (the boundary spike of isotonic regression: about 100 draws where P = 0.90
against p = 0.95), which says that the scheme fails essentially from the start. With p = 1
the margin is the severity just below the first failing draw.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .. import stats
from .curves import Axis, bin_of, severities

HOLDS, FAILS, MARGIN = "holds everywhere", "fails from the smallest severity", "margin"
NO_AXIS = "no severity axis"
MARGIN_COLUMNS = (
    "requirement",
    "metric",
    "bound",
    "upper",
    "p",
    "axis",
    "scheme",
    "n_draws",
    "n_pass",
    "pass_rate",
    "pass_rate_ci_low",
    "pass_rate_ci_high",
    "overall",
    "status",
    "margin",
    "margin_ci_low",
    "margin_ci_high",
    "severity_min",
    "severity_max",
    "n_boot",
)
PASS_COLUMNS = (
    "requirement",
    "axis",
    "bin",
    "lo",
    "hi",
    "x",
    "scheme",
    "n_draws",
    "n_pass",
    "pass_rate",
    "pass_rate_ci_low",
    "pass_rate_ci_high",
    "fitted",
)


def isotonic(values: np.ndarray, passes: np.ndarray) -> np.ndarray:
    """The non-increasing least-squares (and maximum-likelihood) fit of `passes` against
    `values` by pool-adjacent-violators, per draw in the input order (equal values pooled)."""
    v, y = np.asarray(values, np.float64), np.asarray(passes, np.float64)
    u, inv = np.unique(v, return_inverse=True)
    w = np.bincount(inv, minlength=len(u)).astype(np.float64)
    s = np.bincount(inv, weights=y, minlength=len(u))
    means, weights, sizes = [], [], []
    for wi, si in zip(w, s, strict=True):
        m, n, k = si / wi, wi, 1
        while means and means[-1] < m:  # a rise: pool with the block before
            m = (means[-1] * weights[-1] + m * n) / (weights[-1] + n)
            n += weights.pop()
            k += sizes.pop()
            means.pop()
        means.append(m)
        weights.append(n)
        sizes.append(k)
    fit = np.repeat(means, sizes)
    return fit[inv]


def _groups(values: np.ndarray, passes: np.ndarray, w: np.ndarray, p: float):
    """The distinct severities (ascending) and, per row of the weights `w` (B x n), the
    weight and the sum of w (pass - p) of each."""
    order = np.argsort(values, kind="stable")
    v, y, w = values[order], passes[order], w[:, order]
    u, start = np.unique(v, return_index=True)
    return u, np.add.reduceat(w, start, axis=1), np.add.reduceat(w * (y - p), start, axis=1)


def crossing(values: np.ndarray, passes: np.ndarray, p: float, w: np.ndarray):
    """(s*, status) per row of the weights `w` (B x n copies of each draw; a resample): the
    largest severity in the resample where its isotonic fit is >= p (module docstring).

    With C_i the cumulative sum of w (pass - p) over the severities up to the i-th, the
    fit at the i-th is >= p exactly when max_{b >= i} C_b >= max_{a < i} C_a (the min-max
    formula of isotonic regression), which holds on a leading run of severities."""
    values, passes = np.asarray(values, np.float64), np.asarray(passes, np.float64)
    w = np.atleast_2d(np.asarray(w, np.float64))
    u, wg, d = _groups(values, passes, w, p)
    c = np.concatenate([np.zeros((len(w), 1)), np.cumsum(d, axis=1)], axis=1)
    before = np.maximum.accumulate(c[:, :-1], axis=1)
    after = np.maximum.accumulate(c[:, :0:-1], axis=1)[:, ::-1]
    ok = after >= before - 1e-9 * (1.0 + np.abs(before))
    here = wg > 0  # the severities in the resample
    good = ok & here
    g = len(u)
    last = g - 1 - np.argmax(good[:, ::-1], axis=1)  # the last resampled one with fit >= p
    first = np.argmax(here, axis=1)
    none = ~good.any(axis=1)
    every = (ok | ~here).all(axis=1)
    s = np.where(none, u[first], u[last])
    status = np.where(every, HOLDS, np.where(none, FAILS, MARGIN))
    return s, status


def estimate(
    severity: np.ndarray, passes: np.ndarray, p: float, counts=None, level: float = 0.95
) -> dict:
    """The margin of one scheme, requirement and axis from the per-draw severity and
    pass/fail (module docstring): `status`, `margin`, its percentile bootstrap interval over
    the resamples `counts` (B x n copies of each draw; None: no interval), `n_boot` and each
    draw's isotonic `fitted` P(pass)."""
    v = np.asarray(severity, np.float64)
    y = np.asarray(passes, np.float64)
    s, status = crossing(v, y, p, np.ones((1, len(v))))
    out = {
        "status": str(status[0]),
        "margin": float(s[0]),
        "margin_ci_low": math.nan,
        "margin_ci_high": math.nan,
        "n_boot": 0,
        "fitted": isotonic(v, y),
    }
    if counts is None or not len(counts):
        return out
    sb, _ = crossing(v, y, p, counts)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(sb, [alpha, 1.0 - alpha])
    return out | {"margin_ci_low": float(lo), "margin_ci_high": float(hi), "n_boot": len(counts)}


def verdict(lo: float, hi: float, p: float) -> str:
    """'meets' (the interval at or above p), 'misses' (below p) or 'unresolved'."""
    return "meets" if lo >= p else "misses" if hi < p else "unresolved"


def _base(req, scheme: str, ok: np.ndarray, level: float) -> dict:
    k, n = int(ok.sum()), len(ok)
    lo, hi = stats.wilson(k, n, level)
    return {
        "requirement": req.label,
        "metric": req.metric,
        "bound": req.bound,
        "upper": req.upper,
        "p": req.p,
        "scheme": scheme,
        "n_draws": n,
        "n_pass": k,
        "pass_rate": k / n if n else math.nan,
        "pass_rate_ci_low": lo,
        "pass_rate_ci_high": hi,
        "overall": verdict(lo, hi, req.p),
    }


def margins(
    draws: pd.DataFrame,
    schemes: list[str],
    requirements,
    axes: list[Axis],
    n_boot: int = 200,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(`margins.csv`, `pass_rates.csv`): per requirement, axis and scheme (module
    docstring), and per bin of the axis (`curves`' bins) the pass rate with its Wilson
    interval beside the isotonic fit's mean; without an axis, one row per requirement and
    scheme with its pass rate."""
    rows, pass_rows = [], []
    by = {s: draws[draws["scheme"] == s].set_index("draw").sort_index() for s in schemes}

    def passes(req, d):
        return req.passes(d[req.metric].to_numpy(np.float64), d["diverged"].to_numpy(bool))

    if not axes:
        for req in requirements:
            for s in schemes:
                rows.append(
                    _base(req, s, passes(req, by[s]), level) | {"axis": "", "status": NO_AXIS}
                )
    for i, ax in enumerate(axes):
        sev = severities(draws, ax.key)
        v = sev.to_numpy()
        groups, _ = bin_of(v, ax)
        nb = stats.n_boot_for(len(v), n_boot)
        rng = np.random.default_rng([seed, 5000 + i])  # shared by the schemes and requirements
        counts = stats._resample_counts(rng, len(v), nb) if nb else None
        for req in requirements:
            for s in schemes:
                y = passes(req, by[s].loc[sev.index]).astype(np.float64)
                row = _base(req, s, y, level) | {"axis": ax.key}
                est = estimate(v, y, req.p, counts, level)
                fitted = est.pop("fitted")
                row |= est | {"severity_min": float(v.min()), "severity_max": float(v.max())}
                rows.append(row)
                for g in np.unique(groups):
                    sel = groups == g
                    kg, ng = int(y[sel].sum()), int(sel.sum())
                    glo, ghi = stats.wilson(kg, ng, level)
                    pass_rows.append(
                        {
                            "requirement": req.label,
                            "axis": ax.key,
                            "bin": int(g),
                            "lo": float(v[sel].min()),
                            "hi": float(v[sel].max()),
                            "x": float(np.median(v[sel])),
                            "scheme": s,
                            "n_draws": ng,
                            "n_pass": kg,
                            "pass_rate": kg / ng,
                            "pass_rate_ci_low": glo,
                            "pass_rate_ci_high": ghi,
                            "fitted": float(fitted[sel].mean()),
                        }
                    )
    out = pd.DataFrame(rows, columns=list(MARGIN_COLUMNS))
    return out, pd.DataFrame(pass_rows, columns=list(PASS_COLUMNS))
