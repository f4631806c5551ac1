"""`python -m nwmr_jax.cli`: the `nwmr` command."""

from . import entry

entry()
