"""Tracking metrics as running accumulators (notes 14), so sweeps keep O(1) memory per draw.

For each error signal e in (x_e, y_e, theta_e, pos), pos = |(x_e, y_e)|:
IAE = int |e| dt, ISE = int e^2 dt, MAE = IAE/T, MSE = ISE/T, RMSE = sqrt(MSE), and the
largest |e| at or after the settling time. Integrals are left Riemann sums over the control
samples t_k = k dt, k = 0..N-1, T = N dt, so they equal the same sums over a recorded
trajectory. effort = int (u1^2 + u2^2) dt. A draw whose state stops being finite or leaves
the bound is flagged `diverged` and its accumulators freeze at the last good step, so no NaN
reaches an aggregate.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .params import leaf, pytree_dataclass

ERROR_SIGNALS = ("x_e", "y_e", "theta_e", "pos")
STATS = ("mse", "mae", "rmse", "iae", "ise", "max")


@pytree_dataclass
class MetricParams:
    t_settle: float = leaf(5.0, "max |e| is taken over t >= t_settle", ge=0, unit="s")
    bound: float = leaf(1.0e3, "a draw diverges when |x|, |y|, |v| or |omega| exceeds this", gt=0)


def names() -> list[str]:
    """The metric names `finalize` returns, in order."""
    return [f"{s}_{k}" for s in ERROR_SIGNALS for k in STATS] + ["effort", "diverged"]


def init(zero: Array) -> dict[str, Array]:
    acc = {}
    for s in ERROR_SIGNALS:
        acc[f"{s}_iae"] = zero
        acc[f"{s}_ise"] = zero
        acc[f"{s}_max"] = zero
    acc["effort"] = zero
    return acc


def errors(x_e: Array, y_e: Array, theta_e: Array) -> dict[str, Array]:
    return {"x_e": x_e, "y_e": y_e, "theta_e": theta_e, "pos": jnp.sqrt(x_e**2 + y_e**2)}


def update(
    acc: dict[str, Array],
    e: dict[str, Array],
    u1: Array,
    u2: Array,
    t: Array,
    dt: float,
    mp: MetricParams,
    live: Array,
) -> dict[str, Array]:
    """Add one control sample; `live` is False once the draw has diverged."""
    w = jnp.where(live, dt, 0.0)
    settled = live & (t >= mp.t_settle)
    out = {}
    for s in ERROR_SIGNALS:
        a = jnp.abs(e[s])
        out[f"{s}_iae"] = acc[f"{s}_iae"] + w * a
        out[f"{s}_ise"] = acc[f"{s}_ise"] + w * a * a
        out[f"{s}_max"] = jnp.where(settled, jnp.maximum(acc[f"{s}_max"], a), acc[f"{s}_max"])
    out["effort"] = acc["effort"] + w * (u1 * u1 + u2 * u2)
    return out


def finalize(acc: dict[str, Array], horizon: float, diverged: Array) -> dict[str, Array]:
    """Accumulators -> the metrics of `names()`."""
    out = {}
    for s in ERROR_SIGNALS:
        iae, ise = acc[f"{s}_iae"], acc[f"{s}_ise"]
        mse = ise / horizon
        out[f"{s}_mse"] = mse
        out[f"{s}_mae"] = iae / horizon
        out[f"{s}_rmse"] = jnp.sqrt(mse)
        out[f"{s}_iae"] = iae
        out[f"{s}_ise"] = ise
        out[f"{s}_max"] = acc[f"{s}_max"]
    out["effort"] = acc["effort"]
    out["diverged"] = diverged
    return out
