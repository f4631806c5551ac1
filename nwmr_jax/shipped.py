"""Where the committed scenario files, sweep specs and tune specs are (configs/, sweeps/,
tunes/): beside the package in a clone or an editable install, else where `pip install .`
puts them (`<prefix>/share/nwmr_jax/...`)."""

from __future__ import annotations

import sys
from pathlib import Path


def shipped_dir(kind: str) -> Path:
    """The folder of the committed `kind` files ("configs", "sweeps" or "tunes")."""
    beside = Path(__file__).resolve().parent.parent / kind
    if beside.is_dir():
        return beside
    return Path(sys.prefix) / "share" / "nwmr_jax" / kind


def config_dir() -> Path:
    """The committed configs/ (see the module)."""
    return shipped_dir("configs")
