"""The objective: the weighted metric means of a batch of draws (its gradient: gradients.py)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..batching import batch_axes, batched_scenario, local_mesh
from ..draws import DrawTable
from ..sim import make_rollout
from ..sweep_spec import noise_keys, noise_values
from .param import set_gains
from .spec import TuneSpec


class Batch(NamedTuple):
    """The drawn values of the objective's batch on the devices, and the mask of real draws."""

    values: dict
    mask: jax.Array
    n: int


def draw_indices(spec: TuneSpec):
    """(sweep spec, draw indices) of the objective's draws: replicates first_replicate ...
    first_replicate + n_draws - 1 of every grid cell (0 ... n_draws - 1 for a plain tune; a
    tuned comparison moves them past the compared sweep's replicates, `compare.py`)."""
    f, n = spec.first_replicate, spec.sweep.settings.n_draws
    if not f:
        return spec.sweep, np.arange(spec.sweep.n_total)
    table = spec.sweep.with_overrides(n_draws=f + n)
    d = np.arange(spec.sweep.n_total)
    return table, (d // n) * (f + n) + f + d % n


def make_batch(spec: TuneSpec, mesh: jax.sharding.Mesh | None = None) -> Batch:
    """The spec's draws (the sweep's common random numbers), padded to the device count."""
    if not spec.sweep.draws:
        return Batch({}, jnp.ones((1,), bool), 1)
    mesh = mesh or local_mesh()
    n_dev = mesh.devices.size
    n = spec.sweep.n_total
    size = n_dev * math.ceil(n / n_dev)
    table, idx = draw_indices(spec)
    idx = idx[np.minimum(np.arange(size), n - 1)]  # pad with copies of the last draw, masked
    vals = DrawTable(table).values(idx)
    vals.update(noise_values(spec.config, idx))  # each draw its own noise stream, as in sweeps
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    on = {k: jax.device_put(v, row) for k, v in vals.items()}
    return Batch(on, jax.device_put(np.arange(size) < n, row), n)


def rollout_spec(spec: TuneSpec, cfg=None):
    """The `SimSpec` the objective compiles: `cfg`'s (default the spec's) with the metric
    groups its objective needs (`metrics.asked`: com_* only where the objective names one)."""
    return (cfg or spec.config).spec.asking(spec.objective)


def make_sums(spec: TuneSpec, segments: int | None = None, cfg=None) -> Callable:
    """`sums(x, values, mask) -> (weighted sum, (metric sums, n, n_diverged))` over the draws
    given: the parts of the objective that add up over draws (over devices, `finish`).

    x: the tuned gains (physical units), in spec.keys order. The weighted sum is
    sum_k w_k sum_d m_k(d) over the real draws d (mask); the objective is it over n.
    segments: the rollout's checkpointed segments (`sim.make_rollout`), for reverse mode.
    cfg: another scenario than the spec's (the held-out check at the base scenario's
    horizon), with the same gains and draws.
    """
    cfg = cfg or spec.config
    rollout = make_rollout(rollout_spec(spec, cfg), record=False, segments=segments)
    keys, weights = spec.keys, spec.objective
    drawn = spec.sweep.keys + (noise_keys(cfg) if spec.sweep.draws else ())

    def metrics_of(p):
        return rollout(p)[0]

    batched = jax.vmap(metrics_of, in_axes=(batch_axes(cfg.scenario, drawn),))

    def sums(x, values, mask):
        p = set_gains(cfg.scenario, keys, x)
        if drawn:
            m = batched(batched_scenario(p, values))
        else:
            m = jax.tree.map(lambda a: a[None], metrics_of(p))
        per = {k: jnp.sum(jnp.where(mask, m[k], 0.0)) for k in weights}
        total = sum(w * per[k] for k, w in weights.items())
        n = jnp.sum(mask).astype(x.dtype)
        return total, (per, n, jnp.sum(mask & m["diverged"]))

    return sums


def finish(total, per: dict, n, n_div):
    """(objective, (terms, n_diverged)) from the sums of `make_sums` over all the draws: the
    weighted mean, NaN when a real draw diverged (its frozen accumulators would otherwise
    reward divergence); terms: each objective metric's mean over the real draws."""
    terms = {k: v / n for k, v in per.items()}
    return jnp.where(n_div > 0, jnp.nan, total / n), (terms, n_div)


def make_objective(spec: TuneSpec, segments: int | None = None, cfg=None) -> Callable:
    """`J(x, values, mask) -> (objective, (terms, n_diverged))`: pure, not jitted.

    x: the tuned gains (physical units), in spec.keys order. terms: each objective metric's
    mean over the real draws. The objective is NaN when a real draw diverged (its frozen
    accumulators would otherwise reward divergence). segments, cfg: `make_sums`'.
    """
    sums = make_sums(spec, segments, cfg)

    def objective(x, values, mask):
        total, (per, n, n_div) = sums(x, values, mask)
        return finish(total, per, n, n_div)

    return objective


def make_value(spec: TuneSpec, batch: Batch, mesh=None, cfg=None) -> Callable:
    """jit of the batched objective alone (the held-out check), drawn values sharded over the
    devices like `gradients.make_value_and_grad`'s."""
    mesh = mesh or local_mesh()
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    J = make_objective(spec, cfg=cfg)
    if not spec.sweep.draws:
        return jax.jit(J)
    shard = {k: row for k in batch.values}
    return jax.jit(J, in_shardings=(rep, shard, row), out_shardings=rep)
