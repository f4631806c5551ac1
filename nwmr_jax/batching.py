"""The batch: `jit(vmap(rollout))` of a scheme over drawn scenario leaves, sharded.

Per scheme, `jit(vmap(rollout, in_axes=(axes,)))` in metrics-only mode, `axes` a
Scenario-shaped tree with 0 at drawn leaves and None elsewhere, so undrawn leaves (the
reference, most of the model) stay unbatched and are computed once per step. It is compiled
once per scheme and reused for every chunk (the last chunk is padded), and the batch axis is
sharded over all local devices (`jax.sharding`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from . import metrics as _metrics
from .config import RunConfig
from .schemes import get_scheme
from .sim import Scenario, make_rollout


def path_str(path) -> str:
    return ".".join(str(getattr(p, "name", getattr(p, "idx", p))) for p in path)


def batch_axes(scenario: Scenario, keys) -> Any:
    """The `in_axes` tree: 0 at the drawn leaves, None elsewhere."""
    keys = set(keys)
    return jax.tree_util.tree_map_with_path(
        lambda p, _: 0 if path_str(p) in keys else None, scenario
    )


def batched_scenario(scenario: Scenario, values: dict[str, Any]) -> Scenario:
    """`scenario` with each drawn leaf replaced by its array of values (one per draw)."""
    return jax.tree_util.tree_map_with_path(
        lambda p, leaf_: values.get(path_str(p), leaf_), scenario
    )


# --- the batch -----------------------------------------------------------------------------


def local_mesh() -> jax.sharding.Mesh:
    return jax.sharding.Mesh(np.array(jax.local_devices()), ("batch",))


def batched_rollout(cfg: RunConfig, keys, mesh: jax.sharding.Mesh) -> Callable:
    """`jit(vmap(rollout))` of `cfg`'s scheme in metrics-only mode, batch axis sharded."""
    axes = batch_axes(cfg.scenario, keys)
    rollout = make_rollout(cfg.spec, record=False)
    batched = jax.vmap(lambda p: rollout(p)[0], in_axes=(axes,))
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    shardings = jax.tree.map(lambda a: rep if a is None else row, axes, is_leaf=lambda a: a is None)
    return jax.jit(batched, in_shardings=(shardings,), out_shardings=row)


_COMPILED: dict = {}


def compile_batch(cfg: RunConfig, keys, mesh: jax.sharding.Mesh, p: Scenario) -> Callable:
    """`batched_rollout(...)` lowered and compiled for the shapes of `p`, cached per process.

    The cache key is everything the executable depends on: the static spec, the scheme
    object, the scenario's tree structure, the drawn keys, the leaf shapes/dtypes and the
    devices, so a scheme is compiled once per sweep (and once per test session) whatever the
    number of chunks.
    """
    leaves, treedef = jax.tree.flatten(p)
    sig = tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__))) for x in leaves)
    # the scheme object too: a name re-registered with overwrite=True is a different program
    scheme = get_scheme(cfg.spec.scheme)
    key = (cfg.spec, scheme, treedef, tuple(keys), sig, tuple(d.id for d in mesh.devices.flat))
    if key not in _COMPILED:
        _COMPILED[key] = batched_rollout(cfg, keys, mesh).lower(p).compile()
    return _COMPILED[key]


def metric_order(m: dict) -> list[str]:
    """Metric names in the order of `metrics.names()`, then any others sorted."""
    known = [k for k in _metrics.names(com=True) if k in m]
    return known + sorted(k for k in m if k not in known)
