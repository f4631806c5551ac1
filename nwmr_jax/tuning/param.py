"""The parametrization: the optimizer's unconstrained z -> each gain inside its box."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..batching import path_str
from ..dtype import float_dtype
from .spec import Gain

# --- the parametrization -------------------------------------------------------------------


class Transform(NamedTuple):
    """x = T(z) elementwise over the tuned gains (see the module docstring)."""

    kind: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    clip_lo: np.ndarray  # the closed interval every x is clipped to
    clip_hi: np.ndarray

    def forward(self, z: jax.Array) -> jax.Array:
        dt = z.dtype
        lo, hi = jnp.asarray(self.lo, dt), jnp.asarray(self.hi, dt)
        out = []
        for i, k in enumerate(self.kind):
            zi = z[i]
            if k == "sigmoid":
                x = lo[i] + (hi[i] - lo[i]) * jax.nn.sigmoid(zi)
            elif k == "log":
                x = lo[i] + jnp.exp(zi)
            elif k == "log_upper":
                x = hi[i] - jnp.exp(zi)
            else:
                x = zi
            out.append(x)
        x = jnp.stack(out)
        return jnp.clip(x, jnp.asarray(self.clip_lo, dt), jnp.asarray(self.clip_hi, dt))

    def inverse(self, x) -> np.ndarray:
        """z = T^-1(x) on the host, in float64 (x strictly inside each box)."""
        x = np.asarray(x, np.float64)
        z = np.empty_like(x)
        for i, k in enumerate(self.kind):
            if k == "sigmoid":
                u = (x[i] - self.lo[i]) / (self.hi[i] - self.lo[i])
                z[i] = np.log(u) - np.log1p(-u)
            elif k == "log":
                z[i] = np.log(x[i] - self.lo[i])
            elif k == "log_upper":
                z[i] = np.log(self.hi[i] - x[i])
            else:
                z[i] = x[i]
        return z


def make_transform(gains: tuple[Gain, ...], dtype=None) -> Transform:
    """The parametrization of `gains`, with clip bounds representable in `dtype`."""
    dtype = np.dtype(dtype or float_dtype())
    fi = np.finfo(dtype)
    clip_lo, clip_hi = [], []
    for g in gains:
        lo = -float(fi.max) if math.isinf(g.lo) else g.lo
        hi = float(fi.max) if math.isinf(g.hi) else g.hi
        if g.lo_open and math.isfinite(g.lo):
            lo = _inward(lo, +1, dtype)
        if g.hi_open and math.isfinite(g.hi):
            hi = _inward(hi, -1, dtype)
        clip_lo.append(lo)
        clip_hi.append(hi)
    return Transform(
        tuple(g.kind for g in gains),
        np.array([g.lo for g in gains]),
        np.array([g.hi for g in gains]),
        np.array(clip_lo, dtype),
        np.array(clip_hi, dtype),
    )


def _inward(b: float, sign: int, dtype) -> float:
    """The nearest `dtype` value strictly inside an open end b, never a subnormal (CPUs may
    flush subnormals to zero, which would put the value back on the bound)."""
    fi = np.finfo(dtype)
    step = max(abs(b) * float(fi.eps), float(fi.tiny))
    v = dtype.type(b + sign * step)
    while not (v > b if sign > 0 else v < b):
        step *= 2
        v = dtype.type(b + sign * step)
    return float(v)


def set_gains(scenario: Any, keys: tuple[str, ...], x: jax.Array) -> Any:
    """`scenario` with the leaf at keys[i] replaced by x[i]."""
    at = {k: i for i, k in enumerate(keys)}
    return jax.tree_util.tree_map_with_path(
        lambda p, v: x[at[k]] if (k := path_str(p)) in at else v, scenario
    )
