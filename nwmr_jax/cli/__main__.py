"""`python -m nwmr_jax.cli`: the `nwmr` command."""

import sys

from . import main

sys.exit(main())
