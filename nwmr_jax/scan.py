"""Scans of a closed-loop step that the tuner differentiates: `checkpointed_scan`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


def checkpointed_scan(body: Callable, carry: Any, n: int, segments: int) -> Any:
    """The final carry of `lax.scan(body, carry, arange(n))`, for reverse mode: each step
    under `jax.checkpoint`, and the scan split into `segments` segments, each under
    `jax.checkpoint`.

    Step: the transposed scan stores only the step's input carry and recomputes the step
    (its residuals, about 175 arrays per step for kanayama_pi, each a dynamic-update-slice
    into a stacked buffer and a dynamic-slice back, made the plain reverse pass cost 20-28
    forward passes; recomputing costs one more forward pass). Segments (segments > 1): an
    outer scan over the segments' first step indices, an inner scan over a segment's steps
    (their indices generated inside the segment, so no array of the horizon's length is
    stored; the last segment takes the remainder): one carry per segment and one segment's
    carries at a time are stored, memory O(segments + steps per segment) carries. The values
    are those of the plain scan.
    """
    step = jax.checkpoint(body)
    if segments <= 1:
        return jax.lax.scan(step, carry, jnp.arange(n, dtype=jnp.int32))[0]
    length = n // segments

    def run(c, first, size):
        return jax.lax.scan(step, c, first + jnp.arange(size, dtype=jnp.int32))[0]

    segment = jax.checkpoint(lambda c, first: run(c, first, length))
    starts = jnp.arange(segments, dtype=jnp.int32) * length
    carry, _ = jax.lax.scan(lambda c, first: (segment(c, first), None), carry, starts)
    if n > segments * length:
        carry = jax.checkpoint(
            lambda c: run(c, jnp.int32(segments * length), n - segments * length)
        )(carry)
    return carry
