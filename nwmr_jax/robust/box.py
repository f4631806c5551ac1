"""The drawn box of a sweep spec, and points of it run through the sweep's compiled batches.

The box has one side per drawn key, in the spec's draw order (undrawn keys stay as the base
scenario and the overrides set them):

    uniform(low, high), truncnormal(..., low, high)   [low, high]
    normal(mean, std)        [mean + std z_tail, mean - std z_tail], z_tail = Phi^-1(tail)
    lognormal(mu, sigma)     [exp(mu + sigma z_tail), exp(mu - sigma z_tail)]
    choice(values), grid     the values: a discrete side

A point of the box is u in [0, 1]^d: a continuous side maps u linearly onto [low, high], a
discrete side of n values takes value number min(floor(u n), n - 1), so each value owns an
equal share of [0, 1] (a search over u moves between the values; the point it reports is
a value of the side). The normal and lognormal supports are unbounded, so their side is a
quantile range, `tail` (the [worst] table's, default 0.001: mean -+ 3.09 std) out of each end.

`Evaluator` runs points through `batch.compile_batch` (the program a sweep chunk runs),
padded to one batch size, so that each scheme is compiled once whatever the number of calls.
A point's sensor-noise stream is the draw index it is given (`sweep_spec.noise_values`), so
a point is replayed exactly by a run with `sensors.seed` = the spec's seed and
`sensors.draw` = that index.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time

import jax
import numpy as np

from ..batching import batched_scenario, compile_batch, local_mesh, metric_order
from ..dtype import float_dtype
from ..sweep_spec import SweepSpec, noise_keys, noise_values


@dataclasses.dataclass(frozen=True)
class Axis:
    """One side of the box: a drawn key, its range and, for a discrete side, its values."""

    key: str
    low: float
    high: float
    values: tuple[float, ...] = ()  # grid and choice draws: the values, sorted
    how: str = ""  # how the side was made from the distribution

    @property
    def discrete(self) -> bool:
        return bool(self.values)

    def value(self, u: np.ndarray) -> np.ndarray:
        """The key's values at unit coordinates `u` (float64)."""
        u = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
        if self.discrete:
            n = len(self.values)
            return np.asarray(self.values)[np.minimum((u * n).astype(np.int64), n - 1)]
        return np.where(u >= 1.0, self.high, self.low + u * (self.high - self.low))

    def unit(self, v: np.ndarray) -> np.ndarray:
        """The unit coordinates of values `v` (a discrete value: the middle of its share)."""
        v = np.asarray(v, np.float64)
        if self.discrete:
            n = len(self.values)
            i = np.searchsorted(np.asarray(self.values), v)
            return (np.clip(i, 0, n - 1) + 0.5) / n
        return (v - self.low) / (self.high - self.low)


@dataclasses.dataclass(frozen=True)
class Box:
    """The box of a spec's drawn keys (`from_spec`)."""

    axes: tuple[Axis, ...]
    tail: float

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(a.key for a in self.axes)

    @property
    def d(self) -> int:
        return len(self.axes)

    def values(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """{key: values} of the points `u` (shape (n, d)), in the run's float type."""
        u = np.atleast_2d(np.asarray(u, np.float64))
        dtype = float_dtype()
        return {a.key: a.value(u[:, j]).astype(dtype) for j, a in enumerate(self.axes)}

    def describe(self) -> list[dict]:
        return [
            {"key": a.key, "low": a.low, "high": a.high, "values": list(a.values), "how": a.how}
            for a in self.axes
        ]


def from_spec(spec: SweepSpec, tail: float = 0.001) -> Box:
    """The box of `spec`'s drawn keys; `tail` bounds the normal and lognormal sides."""
    z = -statistics.NormalDist().inv_cdf(tail)  # > 0
    axes = []
    for d in spec.draws:
        a = d.args
        if d.dist in ("choice", "grid"):
            vals = tuple(sorted(set(float(v) for v in d.values)))
            axes.append(Axis(d.key, vals[0], vals[-1], vals, f"{d.dist}: its {len(vals)} values"))
        elif d.dist == "normal":
            lo, hi = a["mean"] - z * a["std"], a["mean"] + z * a["std"]
            axes.append(Axis(d.key, lo, hi, how=f"normal: quantiles {tail:g}, {1 - tail:g}"))
        elif d.dist == "lognormal":
            lo, hi = math.exp(a["mu"] - z * a["sigma"]), math.exp(a["mu"] + z * a["sigma"])
            axes.append(Axis(d.key, lo, hi, how=f"lognormal: quantiles {tail:g}, {1 - tail:g}"))
        else:  # uniform, truncnormal: the support
            axes.append(Axis(d.key, a["low"], a["high"], how=f"{d.dist}: its support"))
    return Box(tuple(axes), tail)


class Evaluator:
    """Points through each scheme's compiled batch (`batch.compile_batch`), padded to `size`.

    `evaluator(scheme, values, index) -> {metric: array}`: `values` {drawn key: array of n},
    `index` the n draw indices (each point's noise stream). Every call runs in batches of
    `size` (rounded up to a multiple of the device count), so a scheme compiles once.
    """

    def __init__(self, spec: SweepSpec, size: int):
        self.spec = spec
        self.mesh = local_mesh()
        n_dev = self.mesh.devices.size
        self.size = max(n_dev, math.ceil(size / n_dev) * n_dev)
        self.row = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("batch"))
        self.compile_s: dict[str, float] = {}
        self.run_s = 0.0
        self.runs: dict[str, int] = {s: 0 for s in spec.schemes}
        self._compiled: dict[str, object] = {}

    def __call__(self, scheme: str, values: dict, index) -> dict[str, np.ndarray]:
        index = np.asarray(index, np.int64)
        n = len(index)
        parts = [
            self._batch(scheme, values, index, i, min(i + self.size, n))
            for i in range(0, n, self.size)
        ]
        self.runs[scheme] += n
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def _batch(self, scheme: str, values: dict, index: np.ndarray, lo: int, hi: int) -> dict:
        cfg = self.spec.configs[scheme]
        sel = np.arange(lo, lo + self.size)
        sel[hi - lo :] = hi - 1  # pad with copies of the last point
        dtype = float_dtype()
        vals = {k: np.asarray(values[k], dtype)[sel] for k in self.spec.keys}
        vals.update(noise_values(cfg, index[sel]))
        keys = self.spec.keys + noise_keys(cfg)
        p = batched_scenario(cfg.scenario, {k: jax.device_put(vals[k], self.row) for k in keys})
        if scheme not in self._compiled:
            t0 = time.perf_counter()
            self._compiled[scheme] = compile_batch(cfg, keys, self.mesh, p)
            self.compile_s[scheme] = time.perf_counter() - t0
        t0 = time.perf_counter()
        m = self._compiled[scheme](p)
        out = {k: np.asarray(m[k])[: hi - lo] for k in metric_order(m)}
        self.run_s += time.perf_counter() - t0
        return out

    def info(self) -> dict:
        return {
            "batch": self.size,
            "devices": [str(d) for d in self.mesh.devices.flat],
            "compile_s": {k: round(v, 3) for k, v in self.compile_s.items()},
            "run_s": round(self.run_s, 3),
            "runs": dict(self.runs),
        }
