"""The floating-point type of the current JAX configuration (one place, imported by every layer)."""

from __future__ import annotations

import jax.numpy as jnp


def float_dtype():
    """float64 when jax_enable_x64 is on, else float32."""
    return jnp.result_type(float)
