"""A performance barrier for XLA's CPU backend (no effect on values or gradients)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jax import Array


def materialize(tree: Any, t: Array) -> Any:
    """`tree`, computed once into buffers: an XLA performance barrier, values unchanged.

    XLA's CPU backend fuses every consumer with its producers and, when a value feeds several
    outputs, recomputes it inside each of their fusions: the controller and the RK4 chain were
    evaluated once per state variable and accumulator. A conditional's result is a buffer, so
    passing values through one makes the consumers read them. The predicate t >= 0 holds for
    every time of a run (the other branch is never taken); it depends on the step counter, so
    XLA cannot fold it, and it is unbatched under vmap, so the conditional stays one.
    """
    return jax.lax.cond(t >= 0.0, lambda a: a, lambda a: jax.tree.map(jnp.zeros_like, a), tree)
