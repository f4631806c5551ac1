"""Diverged draws carry no metric values: every metric of a draw that diverged is NaN.

The compiled rollouts freeze a diverged draw's accumulators at its last good step
(`metrics.update`), so that no NaN reaches a running sum; what they return for such a draw
is a partial integral, a maximum over part of the horizon, or 0 when the draw was out of
bounds from the first step (`initial.dx = 1e6`): read as a metric, a diverged run would look
better than a good one. So, where metrics leave JAX (`nwmr run`'s metrics.json, a sweep's
chunk tables, a tune's held-out draws and history, `simulate`), `masked` replaces every
metric of a diverged draw by NaN. The statistics (`stats`, `requirements`, the figures)
count such a draw by its `diverged` flag, as documented in docs/metrics.md: in
`failure_rate` and `n_diverged`, as a loss in a paired win rate, as failing a requirement.

Kept as they are: `diverged` itself, and what describes the scenario rather than the run
(`det_onset`, the fault onset, and `det_<estimate>_window`, a detector setting).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

# columns that describe the scenario (or are the flag itself), not the run's outcome
KEPT = ("diverged", "det_onset")
KEPT_SUFFIXES = ("_window",)


def is_metric(name: str) -> bool:
    """Whether `name` is an outcome that a diverged draw does not have."""
    return name not in KEPT and not (name.startswith("det_") and name.endswith(KEPT_SUFFIXES))


def masked(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """`metrics` (one run's scalars or a batch's arrays, with a `diverged` entry) with every
    metric of a diverged draw set to NaN; plain NumPy, outside any compiled program.

    >>> m = masked({"pos_rmse": np.array([0.1, 0.0]), "diverged": np.array([False, True])})
    >>> m["pos_rmse"].tolist(), m["diverged"].tolist()
    ([0.1, nan], [False, True])
    >>> masked({"effort": 0.0, "diverged": True})["effort"]
    nan
    """
    if "diverged" not in metrics:
        return dict(metrics)
    bad = np.asarray(metrics["diverged"], dtype=bool)
    if not bad.any():
        return dict(metrics)
    out: dict[str, Any] = {}
    for name, value in metrics.items():
        if not is_metric(name):
            out[name] = value
            continue
        a = np.asarray(value)
        if not np.issubdtype(a.dtype, np.floating):
            a = a.astype(np.float64)
        a = np.where(bad, np.nan, a)
        out[name] = a.item() if a.ndim == 0 and np.ndim(value) == 0 else a
    return out
