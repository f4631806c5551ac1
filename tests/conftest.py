"""Test settings: float64 and strict rank promotion, as diffrax's tests run.

Tolerances are stated per test for float64; tests that check float32 say so.

The persistent compilation cache is off (NWMR_COMPILE_CACHE=0, inherited by the commands and
examples the tests start): a test run neither reads nor writes the user's cache folder, and
compiles what it measures. tests/test_compile_cache.py turns it on in folders of its own.
"""

import os

os.environ["NWMR_COMPILE_CACHE"] = "0"

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
