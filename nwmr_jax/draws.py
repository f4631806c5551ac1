"""Draws: distributions and common random numbers keyed by (seed, replicate, key path).

Draw index d is grid cell d // n_draws and replicate r = d % n_draws; the random values of
draw d come from `jax.random` keyed by (seed, r, key path) through `fold_in`, so (1) every
scheme sees the same values (common random numbers: comparisons are paired), (2) every grid
cell sees the same random values, (3) a draw is the same whatever the chunk size or device
count: random values are computed in fixed blocks of `SAMPLE_BLOCK` replicates aligned to the
replicate index, (4) a draw is the same whatever the dtype: jax.random gives each draw's
standard random number (U[0, 1), N(0, 1), the truncated normal, a choice's index) in float32
always, and the host maps it to the value in the run's dtype (`Draw.finish`), so a float64
draw equals the float32 draw to float32 rounding (a --x64 sweep draws the same scenarios).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from .dtype import float_dtype

SAMPLE_BLOCK = 1024


@dataclasses.dataclass(frozen=True)
class Draw:
    """One drawn key: its distribution and the allowed range of the field it sets."""

    key: str
    dist: str
    args: dict
    values: tuple[float, ...] = ()
    weights: tuple[float, ...] = ()

    @property
    def is_grid(self) -> bool:
        return self.dist == "grid"

    @property
    def salt(self) -> int:
        return zlib.crc32(self.key.encode())

    def support(self) -> tuple[float, float]:
        a = self.args
        if self.dist in ("uniform", "truncnormal"):
            return a["low"], a["high"]
        if self.dist == "normal":
            return -math.inf, math.inf
        if self.dist == "lognormal":
            return 0.0, math.inf
        return min(self.values), max(self.values)

    def typical(self) -> float:
        a = self.args
        if self.dist in ("normal", "truncnormal"):
            return min(max(a["mean"], a.get("low", -math.inf)), a.get("high", math.inf))
        if self.dist == "lognormal":
            return math.exp(a["mu"])
        lo, hi = self.support()
        return 0.5 * (lo + hi)

    def unit(self, key: jax.Array) -> jax.Array:
        """The draw's standard random number from `key`, always float32 (pure JAX, vmapped).

        uniform: U[0, 1); normal, lognormal: N(0, 1); truncnormal: N(0, 1) truncated to the
        standardized support; choice: the index of the chosen value (int32). `finish` maps it
        to the value in the run's dtype on the host, so a draw does not depend on the dtype.
        """
        a = self.args
        if self.dist == "uniform":
            return jax.random.uniform(key, (), jnp.float32)
        if self.dist in ("normal", "lognormal"):
            return jax.random.normal(key, (), jnp.float32)
        if self.dist == "truncnormal":
            lo = (a["low"] - a["mean"]) / a["std"]
            hi = (a["high"] - a["mean"]) / a["std"]
            return jax.random.truncated_normal(key, lo, hi, (), jnp.float32)
        if self.dist == "choice":
            p = np.asarray(self.weights, np.float32)
            return jax.random.choice(key, len(self.values), (), p=jnp.asarray(p / p.sum()))
        raise ValueError(f"{self.dist} is not a random distribution")

    def finish(self, unit: np.ndarray, dtype) -> np.ndarray:
        """The values (in `dtype`, on the host) of the standard random numbers `unit`."""
        a = self.args
        dtype = np.dtype(dtype)
        if self.dist == "choice":
            return np.asarray(self.values, dtype)[np.asarray(unit, np.int64)]
        z = np.asarray(unit).astype(dtype)
        c = {k: dtype.type(v) for k, v in a.items()}
        if self.dist == "uniform":
            return np.maximum(c["low"], z * (c["high"] - c["low"]) + c["low"])
        if self.dist == "normal":
            return c["mean"] + c["std"] * z
        if self.dist == "lognormal":
            return np.exp(c["mu"] + c["sigma"] * z)
        return np.clip(c["mean"] + c["std"] * z, c["low"], c["high"])  # truncnormal


# --- sampling ----------------------------------------------------------------------------------


def _sampler(draws: tuple[Draw, ...]) -> Callable:
    """`sample(key, replicates) -> {key path: standard random numbers}`: jit(vmap) over
    replicate indices, float32 (int32 for a choice) whatever jax_enable_x64 says."""

    def one(key, r):
        k = jax.random.fold_in(key, r)
        return {d.key: d.unit(jax.random.fold_in(k, d.salt)) for d in draws}

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


class Drawn(Protocol):
    """What a `DrawTable` reads of a sweep spec (`sweep_spec.SweepSpec` is one): the draws,
    random and grid, the grid's shape, their key paths, and the settings' seed and n_draws."""

    random_draws: tuple[Draw, ...]
    grid_draws: tuple[Draw, ...]
    grid_shape: tuple[int, ...]
    keys: tuple[str, ...]
    settings: Any


class DrawTable:
    """The drawn values of any draw index, computed in blocks aligned to the replicate index."""

    def __init__(self, spec: Drawn):
        self.spec = spec
        self._sample = _sampler(spec.random_draws) if spec.random_draws else None
        self._key = jax.random.key(spec.settings.seed)
        self._blocks: dict[int, dict[str, np.ndarray]] = {}
        self._dtype = dtype = np.dtype(float_dtype())
        self._grid = [np.asarray(d.values, dtype) for d in spec.grid_draws]

    def _block(self, b: int) -> dict[str, np.ndarray]:
        if b not in self._blocks:
            if len(self._blocks) > 8:
                self._blocks.clear()
            r = jnp.arange(b * SAMPLE_BLOCK, (b + 1) * SAMPLE_BLOCK, dtype=jnp.uint32)
            units = self._sample(self._key, r)
            self._blocks[b] = {
                d.key: d.finish(np.asarray(units[d.key]), self._dtype)
                for d in self.spec.random_draws
            }
        return self._blocks[b]

    def values(self, draw_index: np.ndarray) -> dict[str, np.ndarray]:
        """{key path: value per draw index}, in the spec's draw order."""
        n = self.spec.settings.n_draws
        idx = np.asarray(draw_index, np.int64)
        rep, cell = idx % n, idx // n
        out: dict[str, np.ndarray] = {}
        if self._sample is not None:
            blocks = rep // SAMPLE_BLOCK
            cols: dict[str, np.ndarray] = {}
            for b in np.unique(blocks):
                sel = blocks == b
                blk = self._block(int(b))
                for k, v in blk.items():
                    cols.setdefault(k, np.empty(len(idx), v.dtype))[sel] = v[
                        rep[sel] - b * SAMPLE_BLOCK
                    ]
            out.update(cols)
        if self._grid:
            pos = np.unravel_index(cell, self.spec.grid_shape)
            for d, g, p in zip(self.spec.grid_draws, self._grid, pos, strict=True):
                out[d.key] = g[p]
        return {k: out[k] for k in self.spec.keys}
