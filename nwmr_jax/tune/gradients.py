"""Gradients of the batched objective: forward mode for few gains, checkpointed reverse mode.

optimizer.gradient = "auto" | "forward" | "reverse":

- forward: `jax.jvp` of the objective vmapped over the n unit tangents, so one scan carries
  the primal and all n tangents (the primal is computed once: vmap leaves what does not
  depend on the tangent unbatched). Memory is that of the forward pass (n + 1 copies of the
  carry), independent of the horizon; cost grows with n. "auto" takes it up to
  `FORWARD_MAX_GAINS` gains.
- reverse: `jax.value_and_grad` of a rollout whose scan runs as segments of `SEGMENT_STEPS`
  steps under `jax.checkpoint` (`sim.checkpointed_scan`): the backward pass recomputes each
  segment's forward pass once and stores one segment's residuals, so memory is
  (n_steps / SEGMENT_STEPS) carries + SEGMENT_STEPS steps of residuals. A segment count of
  sqrt(n_steps) minimizes the sum, but then memory grows as sqrt(n_steps); a fixed segment
  length keeps it flat in the horizon while the stored carries (a few hundred bytes per draw
  each) stay small against one segment's residuals (about a kB per draw-step), i.e. up to
  horizons of 10^5-10^6 steps. Cost: about 1 forward + 1 recomputed forward + the backward.
- plain_reverse (tests and bench only): value_and_grad of the plain scan, residuals of every
  step stored (memory linear in the horizon; what `nwmr tune` did before).

Why the plain reverse pass cost 16-28 forward passes (kanayama_pi, 7 gains, 8 draws, CPU):
see `docs/tuning.md` and the bench (`nwmr bench --tune`) for the measured split.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ..batch import local_mesh
from .objective import Batch, make_objective
from .spec import TuneSpec

FORWARD_MAX_GAINS = 12
SEGMENT_STEPS = 1000
MODES = ("forward", "reverse", "plain_reverse")


def gradient_mode(spec: TuneSpec) -> str:
    """The spec's gradient mode, "auto" resolved by the number of tuned gains."""
    mode = spec.gradient
    if mode == "auto":
        return "forward" if len(spec.gains) <= FORWARD_MAX_GAINS else "reverse"
    return mode


def segments_for(n_steps: int, segment_steps: int = SEGMENT_STEPS) -> int | None:
    """The checkpointed segment count of a horizon of `n_steps` (None: too short to split)."""
    k = math.ceil(n_steps / segment_steps)
    return k if k > 1 else None


def forward_value_and_grad(J: Callable) -> Callable:
    """`vg(x, *args) -> ((J, aux), dJ/dx)` by forward mode, all tangents in one pass."""

    def vg(x, *args):
        def along(t):
            return jax.jvp(lambda x_: J(x_, *args), (x,), (t,), has_aux=True)

        value, dvalue, aux = jax.vmap(along)(jnp.eye(x.shape[0], dtype=x.dtype))
        return (value[0], jax.tree.map(lambda a: a[0], aux)), dvalue

    return vg


def value_and_grad(spec: TuneSpec, mode: str) -> Callable:
    """`vg(x, values, mask) -> ((J, (terms, n_div)), dJ/dx)` of `spec` in `mode` (not jitted)."""
    if mode == "forward":
        return forward_value_and_grad(make_objective(spec))
    if mode == "reverse":
        J = make_objective(spec, segments=segments_for(spec.config.spec.n_steps))
        return jax.value_and_grad(J, has_aux=True)
    if mode == "plain_reverse":
        return jax.value_and_grad(make_objective(spec), has_aux=True)
    raise ValueError(f"gradient mode {mode!r}: allowed: {', '.join(MODES)}")


def make_value_and_grad(spec: TuneSpec, batch: Batch, mesh=None, mode: str | None = None):
    """jit of the batched objective's value and gradient, drawn values sharded over devices.

    mode: "forward", "reverse" or "plain_reverse" (`gradients.value_and_grad`); default: the
    spec's `optimizer.gradient`, "auto" choosing by the number of gains.
    """
    mesh = mesh or local_mesh()
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    vg = value_and_grad(spec, mode or gradient_mode(spec))
    if not spec.sweep.draws:
        return jax.jit(vg)
    shard = {k: row for k in batch.values}
    return jax.jit(vg, in_shardings=(rep, shard, row), out_shardings=rep)
