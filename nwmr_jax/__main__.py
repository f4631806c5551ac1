"""`python -m nwmr_jax`: the `nwmr` command (as `python -m nwmr_jax.cli`)."""

from .cli import entry

entry()
