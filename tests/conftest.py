"""Test settings: float64 and strict rank promotion, as diffrax's tests run.

Tolerances are stated per test for float64; tests that check float32 say so.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
