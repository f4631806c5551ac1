"""The named closed-loop architectures: each is an (init, step) pair built from its parts.

A scheme's controller sees only its gains, the *nominal* model, the command limits, the
measurement and the reference; never the true plant, the faults or the disturbances.

    init(gains, model, limits, meas, ref, dt) -> cstate
    step(gains, model, limits, cstate, meas, ref, t, dt) -> (cstate, Command, estimates)

`estimates` maps names such as "dv" to the controller's estimate of that quantity; the
simulator records each as `<name>_hat` beside its truth `<name>_true`. Adding a controller is
adding a module and one `register(Scheme(...))`; `sim.py` does not change. The built-in
schemes live in one module per section of the dissertation (`ch2`, `ch3_1`, `ch3_2`, `ch3_3`,
`ch4`), imported (and so registered) at the end of this module.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from jax import Array


class Command(NamedTuple):
    """The controller's output: inputs (u1, u2) and the velocity commands behind them."""

    u1: Array
    u2: Array
    v_c: Array
    w_c: Array


class Scheme(NamedTuple):
    name: str
    plant: str
    gains: type
    init: Callable
    step: Callable
    doc: str


SCHEMES: dict[str, Scheme] = {}
# scheme name -> checks of a scenario's numbers the scheme needs, each returning an error text
# (naming the key and the allowed range) or None; `config` runs them on every config
CHECKS: dict[str, list[Callable[[Any], str | None]]] = {}


def register(scheme: Scheme) -> Scheme:
    if scheme.name in SCHEMES:
        raise ValueError(f"scheme {scheme.name!r} is already registered")
    SCHEMES[scheme.name] = scheme
    return scheme


# the built-in schemes, one module per section (each registers its schemes on import)
from . import ch2, ch3_1, ch3_2, ch3_3, ch4  # noqa: E402, F401
