"""Tolerance margins: up to what severity does a scheme still meet a requirement?

For a requirement (`requirements.Requirement`: metric <= bound, or >= bound, with probability
p), a scheme and a severity axis s, every draw passes or fails (a diverged draw fails).
`margins.csv` holds, per requirement, axis and scheme:

- the overall pass rate with its Wilson interval, and `overall`: "meets" where the interval
  lies at or above p, "misses" where it lies below, "unresolved" where it contains p;
- the margin: the largest severity s* up to which P(pass | s) >= p holds, P marginal over the
  other drawn quantities (they vary as drawn), with a percentile bootstrap interval; or the
  status "holds everywhere" (P >= p over the whole drawn range) or "fails from the smallest
  severity" (P < p already at the smallest drawn severity).

The estimator: a logistic regression of the per-draw pass/fail on the severity,
logit P(pass | s) = c0 + c1 s, fitted by maximum likelihood (Newton's method with step
halving; a weak normal prior, sd 100 on the intercept and 10 on the slope per standard
deviation of s, keeps the fit finite when passes and failures separate); s* solves
c0 + c1 s* = logit(p), clamped to the drawn range. Why this one:
- it uses every draw where it was drawn, with no binning, and needs no monotone shape beyond
  the model's;
- its s* is a smooth function of two maximum-likelihood estimates, so it converges at the
  root-n rate and the bootstrap over draws is consistent for it; the obvious nonparametric
  alternative, isotonic regression, estimates P(s) at the slower cube-root rate and the plain
  bootstrap is known to be inconsistent there (Abrevaya & Huang 2005; Sen, Banerjee &
  Woodroofe 2010), so its intervals would not keep their level;
- the bootstrap resamples draws, the same resampled draws for every scheme and requirement of
  an axis (the comparison stays paired), and each resample is refitted: the interval carries
  the fit's whole uncertainty, also where the delta method's normal approximation of a ratio
  c0 / c1 is poor.
The price is the model: where P(pass | s) is not logistic in s (a plateau below 1, a step),
s* is the logistic's crossing, not the curve's. `fit_p_value` is the Hosmer-Lemeshow test of
the fit over the curve's bins (chi-square with bins - 2 degrees of freedom); a small value
says the fit misses the binned pass rates (`pass_rates.csv` has both), and the headline says
so. With p = 1 no logistic reaches p: the margin is then the smallest severity of a failing
draw, without an interval.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .. import stats
from .curves import Axis, bin_of, severities

PRIOR_VAR = (100.0**2, 10.0**2)  # the weak prior of the intercept and the standardized slope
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
    "fit_c0",
    "fit_c1",
    "fit_p_value",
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


def _terms(a, b, z, y, w):
    """(penalized log-likelihood per resample, P(pass) per draw and resample) at (a, b)."""
    eta = a[:, None] + b[:, None] * z[None, :]
    e = np.exp(-np.abs(eta))
    log1pexp = np.maximum(eta, 0.0) + np.log1p(e)  # log(1 + exp(eta)), without overflow
    p = np.where(eta >= 0.0, 1.0, e) / (1.0 + e)
    ll = (w * (y[None, :] * eta - log1pexp)).sum(axis=1)
    return ll - 0.5 * (a * a / PRIOR_VAR[0] + b * b / PRIOR_VAR[1]), p


def _grouped(z: np.ndarray, y: np.ndarray, w: np.ndarray):
    """The draws with equal (z, y) merged, their weights summed (the likelihood is the
    same): a grid axis or a choice draw has few distinct severities."""
    pairs, inverse = np.unique(np.stack([z, y]), axis=1, return_inverse=True)
    if pairs.shape[1] > 0.5 * len(z):
        return z, y, w
    order = np.argsort(inverse, kind="stable")
    starts = np.flatnonzero(np.diff(inverse[order], prepend=-1))
    return pairs[0], pairs[1], np.add.reduceat(w[:, order], starts, axis=1)


def fit_logistic(
    z: np.ndarray, y: np.ndarray, w: np.ndarray, start=None, iters: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) maximizing the penalized log-likelihood of logit P(y = 1) = a + b z, one fit
    per row of the weights `w` (B x n: how often each draw is in a resample); Newton's method
    from `start` (or 0), each step halved until the objective does not decrease."""
    z, y = np.asarray(z, np.float64), np.asarray(y, np.float64)
    w = np.atleast_2d(np.asarray(w, np.float64))
    z, y, w = _grouped(z, y, w)
    B = w.shape[0]
    a = np.zeros(B) if start is None else np.full(B, float(start[0]))
    b = np.zeros(B) if start is None else np.full(B, float(start[1]))
    f, p = _terms(a, b, z, y, w)
    zs = np.stack([np.ones_like(z), z, z * z], axis=1)  # sums over draws as one product
    for _ in range(iters):
        g = (w * (y[None, :] - p)) @ zs[:, :2]
        ga = g[:, 0] - a / PRIOR_VAR[0]
        gb = g[:, 1] - b / PRIOR_VAR[1]
        h = (w * (p * (1.0 - p))) @ zs
        haa = h[:, 0] + 1.0 / PRIOR_VAR[0]
        hab = h[:, 1]
        hbb = h[:, 2] + 1.0 / PRIOR_VAR[1]
        det = haa * hbb - hab * hab
        da = (hbb * ga - hab * gb) / det
        db = (haa * gb - hab * ga) / det
        t = np.ones(B)
        for _ in range(40):  # step halving where the objective would decrease
            fn, pn = _terms(a + t * da, b + t * db, z, y, w)
            worse = fn < f - 1e-12 * np.abs(f)
            if not worse.any():
                break
            t = np.where(worse, 0.5 * t, t)
        else:
            t = np.where(worse, 0.0, t)  # no ascent left: stay
            fn, pn = _terms(a + t * da, b + t * db, z, y, w)
        a, b, f, p = a + t * da, b + t * db, fn, pn
        if np.max(np.abs(t * da) + np.abs(t * db)) < 1e-10:
            break
    return a, b


def crossing(a, b, p: float, z_min: float, z_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(z*, status) per fit: the largest z in [z_min, z_max] up to which the fitted
    P(pass) >= p (module docstring); z_min where it fails there, z_max where it holds
    everywhere."""
    a, b = np.atleast_1d(a), np.atleast_1d(b)
    logit = math.log(p / (1.0 - p))
    low = a + b * z_min < logit  # P < p at the smallest severity
    high = a + b * z_max >= logit  # P >= p at the largest (and so everywhere, if it holds at
    # the smallest: a logistic is monotone)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(b != 0, (logit - a) / np.where(b != 0, b, 1.0), z_max)
    z = np.where(low, z_min, np.where(high, z_max, np.clip(z, z_min, z_max)))
    status = np.where(low, FAILS, np.where(high, HOLDS, MARGIN))
    return z, status


def chi2_sf(x: float, k: int) -> float:
    """P(chi^2_k > x): the regularized upper incomplete gamma Q(k / 2, x / 2) (series below
    a + 1, continued fraction above, as in Numerical Recipes' gammq)."""
    if k <= 0 or not math.isfinite(x):
        return math.nan if k <= 0 else 0.0
    a, x = k / 2.0, max(x, 0.0) / 2.0
    if x == 0.0:
        return 1.0
    lg = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        ap = a
        for _ in range(1000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-15:
                break
        return max(0.0, 1.0 - total * math.exp(lg))
    tiny = 1e-300
    b_ = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b_
    h = d
    for i in range(1, 1000):
        an = -i * (i - a)
        b_ += 2.0
        d = an * d + b_
        d = tiny if abs(d) < tiny else d
        c = b_ + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return min(1.0, math.exp(lg) * h)


def hosmer_lemeshow(y: np.ndarray, fitted: np.ndarray, groups: np.ndarray) -> float:
    """The Hosmer-Lemeshow p-value of fitted probabilities over the given groups."""
    hl, g = 0.0, 0
    for k in np.unique(groups):
        sel = groups == k
        n, o, e = int(sel.sum()), float(y[sel].sum()), float(fitted[sel].sum())
        den = e * (1.0 - e / n)
        if den > 1e-12:
            hl += (o - e) ** 2 / den
        g += 1
    return chi2_sf(hl, g - 2) if g > 2 else math.nan


def verdict(lo: float, hi: float, p: float) -> str:
    """ "meets" (the interval at or above p), "misses" (below p) or "unresolved"."""
    return "meets" if lo >= p else "misses" if hi < p else "unresolved"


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
    docstring); without an axis, one row per requirement and scheme with its pass rate."""
    rows, pass_rows = [], []
    by = {s: draws[draws["scheme"] == s].set_index("draw").sort_index() for s in schemes}
    for req in requirements:
        for s in schemes:
            d = by[s]
            ok = req.passes(d[req.metric].to_numpy(np.float64), d["diverged"].to_numpy(bool))
            lo, hi = stats.wilson(int(ok.sum()), len(ok), level)
            base = {
                "requirement": req.label,
                "metric": req.metric,
                "bound": req.bound,
                "upper": req.upper,
                "p": req.p,
                "scheme": s,
                "n_draws": len(ok),
                "n_pass": int(ok.sum()),
                "pass_rate": ok.mean() if len(ok) else math.nan,
                "pass_rate_ci_low": lo,
                "pass_rate_ci_high": hi,
                "overall": verdict(lo, hi, req.p),
            }
            if not axes:
                rows.append(base | {"axis": "", "status": NO_AXIS})
    for i, ax in enumerate(axes):
        sev = severities(draws, ax.key)
        groups, _ = bin_of(sev.to_numpy(), ax)
        v = sev.to_numpy()
        n = len(v)
        nb = stats.n_boot_for(n, n_boot)
        rng = np.random.default_rng([seed, 5000 + i])
        counts = stats._resample_counts(rng, n, nb) if nb else None
        for req in requirements:
            for s in schemes:
                d = by[s].loc[sev.index]
                y = req.passes(d[req.metric].to_numpy(np.float64), d["diverged"].to_numpy(bool))
                y = y.astype(np.float64)
                k = int(y.sum())
                lo, hi = stats.wilson(k, n, level)
                row = {
                    "requirement": req.label,
                    "metric": req.metric,
                    "bound": req.bound,
                    "upper": req.upper,
                    "p": req.p,
                    "axis": ax.key,
                    "scheme": s,
                    "n_draws": n,
                    "n_pass": k,
                    "pass_rate": k / n if n else math.nan,
                    "pass_rate_ci_low": lo,
                    "pass_rate_ci_high": hi,
                    "overall": verdict(lo, hi, req.p),
                    "severity_min": float(v.min()),
                    "severity_max": float(v.max()),
                    "n_boot": 0,
                }
                est = estimate(v, y, req.p, counts, level)
                fitted = est.pop("fitted")
                row |= est
                row["fit_p_value"] = hosmer_lemeshow(y, fitted, groups)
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


def estimate(
    severity: np.ndarray, passes: np.ndarray, p: float, counts=None, level: float = 0.95
) -> dict:
    """The margin of one scheme, requirement and axis from the per-draw severity and
    pass/fail (module docstring): `status`, `margin`, its percentile bootstrap interval over
    the resamples `counts` (B x n copies per draw; None: no interval), the fit
    logit P(pass) = fit_c0 + fit_c1 s, `n_boot`, and each draw's `fitted` probability."""
    v = np.asarray(severity, np.float64)
    y = np.asarray(passes, np.float64)
    n, nan = len(v), math.nan
    mu, sd = float(v.mean()), float(v.std())
    sd = sd if sd > 0 else 1.0
    z = (v - mu) / sd
    z_min, z_max = float(z.min()), float(z.max())
    a, b = fit_logistic(z, y, np.ones((1, n)))
    a, b = float(a[0]), float(b[0])
    out = {
        "fit_c0": a - b * mu / sd,  # logit P = c0 + c1 s in the severity's unit
        "fit_c1": b / sd,
        "fitted": 1.0 / (1.0 + np.exp(-(a + b * z))),
        "margin_ci_low": nan,
        "margin_ci_high": nan,
        "n_boot": 0,
    }
    if p >= 1.0:  # no logistic reaches 1: the smallest severity of a failing draw
        fails = v[y < 0.5]
        if not len(fails):
            return out | {"status": HOLDS, "margin": float(v.max())}
        m = float(fails.min())
        return out | {"status": FAILS if m <= v.min() else MARGIN, "margin": m}
    zs, status = crossing(a, b, p, z_min, z_max)
    out |= {"status": str(status[0]), "margin": float(mu + sd * zs[0])}
    if counts is None or not len(counts):
        return out
    ab, bb = fit_logistic(z, y, counts, start=(a, b))
    zb, _ = crossing(ab, bb, p, z_min, z_max)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(mu + sd * zb, [alpha, 1.0 - alpha])
    return out | {"margin_ci_low": float(lo), "margin_ci_high": float(hi), "n_boot": len(counts)}
