"""Gradients of the batched objective: forward mode for few gains, checkpointed reverse mode.

optimizer.gradient = "auto" | "forward" | "reverse":

- forward: `jax.jvp` of the objective vmapped over the n unit tangents, so one scan carries
  the primal and all n tangents (the primal is computed once: vmap leaves what does not
  depend on the tangent unbatched). Memory is that of the forward pass (n + 1 copies of the
  carry), independent of the horizon; cost about 1 + 0.75 n forward passes where flops
  bound it (256 draws, one device), 2.7-2.8x for kanayama_pi's 7 gains at 8 draws on 2
  devices (`nwmr bench --tune`; 6-9x on one device).
- reverse: `jax.value_and_grad` of a rollout through `scan.checkpointed_scan`: every step
  under `jax.checkpoint` and the scan split into segments of `SEGMENT_STEPS` steps, each
  under `jax.checkpoint`. The backward pass recomputes each segment's forward pass once (the
  carries) and each step once (its residuals). Memory: (n_steps / SEGMENT_STEPS) +
  SEGMENT_STEPS carries; sqrt(n_steps) segments would minimize the sum but grow as
  sqrt(n_steps), while a fixed segment length keeps memory flat until the stored segment
  carries rival one segment's, i.e. up to ~10^6 steps. Cost 3-13 forward passes (measured
  over batches of 8-256 draws on 1 and 2 devices; `sharded_value_and_grad` for several),
  whatever the number of gains.
- "auto": forward up to `FORWARD_MAX_GAINS` gains (where 1 + 0.65 n stays below ~8).
- plain_reverse (tests and bench only): value_and_grad of the plain scan (what `nwmr tune`
  did before: memory linear in the horizon).

Why the plain reverse pass cost 16-28 forward passes, and what fixed it (kanayama_pi, 7
gains, 8 draws, 6 s, float32, this 2-core CPU under load; CPU time, min of 6):

    program                       CPU ms   x forward   XLA temp   fusions  dyn.-update-slices
    forward (the objective)         11.7      1.0       0.03 MB        47               0
    forward mode, 7 tangents        66        5.6       0.03 MB        98               0
    plain reverse                  290       24.7      25.2 MB        263             162
    checkpointed segments only     255       23.3       4.2 MB        332             175
    + every step checkpointed       97        8.3       0.43 MB        212              26

The forward program is bound by the per-step cost of its ~47 small kernels (8 draws: a few
hundred flops each), not by flops. The transposed scan stores ~170 residual arrays per step,
each one a dynamic-update-slice into its stacked buffer in the forward sweep and a
dynamic-slice back in the backward sweep: ~330 kernels per step plus 8.4 MB of memory
traffic against 30 kB, so it cost 20-28 forward passes although its flops are only ~6x.
Checkpointing segments alone bounds the memory but keeps the per-step residual traffic;
checkpointing each step (storing only its input carry, recomputing the step in the backward
sweep) removes it, for one more forward pass of flops. `barrier.materialize` (the
conditional that makes XLA's CPU fusions read the controller's outputs from buffers)
stays in the differentiated programs: with and without it the gradient programs measured
the same within the noise (forward mode 5.2x vs 5.6x, reverse 8.1x vs 7.4x), so it is not
what made reverse mode expensive.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.sharding import PartitionSpec as P

from ..batching import local_mesh
from .objective import Batch, finish, make_sums
from .spec import TuneSpec

FORWARD_MAX_GAINS = 10
SEGMENT_STEPS = 1000
MODES = ("forward", "reverse", "plain_reverse")


def gradient_mode(spec: TuneSpec) -> str:
    """The spec's gradient mode, "auto" resolved by the number of tuned gains."""
    mode = spec.gradient
    if mode == "auto":
        return "forward" if len(spec.gains) <= FORWARD_MAX_GAINS else "reverse"
    return mode


def segments_for(n_steps: int, segment_steps: int = SEGMENT_STEPS) -> int:
    """The checkpointed segment count of a horizon of `n_steps` (1: not split)."""
    return max(1, math.ceil(n_steps / segment_steps))


def forward_value_and_grad(J: Callable) -> Callable:
    """`vg(x, *args) -> ((J, aux), dJ/dx)` by forward mode, all tangents in one pass."""

    def vg(x, *args):
        def along(t):
            return jax.jvp(lambda x_: J(x_, *args), (x,), (t,), has_aux=True)

        value, dvalue, aux = jax.vmap(along)(jnp.eye(x.shape[0], dtype=x.dtype))
        return (value[0], jax.tree.map(lambda a: a[0], aux)), dvalue

    return vg


def _sums_value_and_grad(spec: TuneSpec, mode: str) -> Callable:
    """`vg(x, values, mask) -> ((weighted sum, (sums, n, n_div)), d(weighted sum)/dx)` of the
    draws given (`objective.make_sums`), in `mode`: what each device computes on its shard."""
    if mode == "forward":
        return forward_value_and_grad(make_sums(spec))
    if mode == "reverse":
        sums = make_sums(spec, segments=segments_for(spec.config.spec.n_steps))
        return jax.value_and_grad(sums, has_aux=True)
    if mode == "plain_reverse":
        return jax.value_and_grad(make_sums(spec), has_aux=True)
    raise ValueError(f"gradient mode {mode!r}: allowed: {', '.join(MODES)}")


def value_and_grad(spec: TuneSpec, mode: str) -> Callable:
    """`vg(x, values, mask) -> ((J, (terms, n_div)), dJ/dx)` of `spec` in `mode` (not jitted,
    one device or jit's sharding of the draws)."""
    return _finished(_sums_value_and_grad(spec, mode))


def _finished(sums_vg: Callable) -> Callable:
    """The objective and its gradient from a value-and-gradient of the draws' sums."""

    def vg(x, values, mask):
        (total, (per, n, n_div)), g = sums_vg(x, values, mask)
        value, aux = finish(total, per, n, n_div)
        return (value, aux), g / n

    return vg


def sharded_value_and_grad(spec: TuneSpec, mode: str, mesh, values) -> Callable:
    """`value_and_grad` with each device differentiating its own shard of the draws
    (`jax.shard_map`) and the sums added across devices once, at the end (`psum`).

    Under plain jit, reverse mode's transposed scan sums the gains' cotangent over the draws at
    every step, and the SPMD partitioner put that sum's all-reduce (7 scalars for
    kanayama_pi) inside the backward loop: one cross-device rendezvous per step. On 2 CPU
    devices the reverse-mode gradient of kanayama_pi (8 draws, 5 s) cost 28-33x the forward
    pass and gismc's 74x (`nwmr bench --tune`; flops per device were already halved). Here
    each device accumulates its cotangent locally, and the program's only all-reduce is the
    final one: 3-6x."""
    local = _sums_value_and_grad(spec, mode)

    def per_device(x, vals, mask):
        out = local(x, vals, mask)
        return jax.lax.psum(out, "batch")

    mapped = jax.shard_map(
        per_device,
        mesh=mesh,
        in_specs=(P(), {k: P("batch") for k in values}, P("batch")),
        out_specs=P(),
        # the scan's carry starts from replicated values (the gains) and becomes per-device:
        # the varying-across-devices type check would refuse it; the psum makes it replicated
        check_vma=False,
    )
    return _finished(mapped)


def make_value_and_grad(spec: TuneSpec, batch: Batch, mesh=None, mode: str | None = None):
    """jit of the batched objective's value and gradient, drawn values sharded over devices.

    mode: "forward", "reverse" or "plain_reverse" (`gradients.value_and_grad`); default: the
    spec's `optimizer.gradient`, "auto" choosing by the number of gains. With several
    devices, each differentiates its shard of the draws (`sharded_value_and_grad`).
    """
    mesh = mesh or local_mesh()
    mode = mode or gradient_mode(spec)
    if not spec.sweep.draws or mesh.devices.size == 1:
        return jax.jit(value_and_grad(spec, mode))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    vg = sharded_value_and_grad(spec, mode, mesh, batch.values)
    shard = {k: row for k in batch.values}
    return jax.jit(vg, in_shardings=(rep, shard, row), out_shardings=rep)
