"""The named closed-loop architectures: each is an (init, step) pair built from its parts.

A scheme's controller sees only its gains and the step's `observers.Context`: the *nominal*
model, the command limits, the measurement, the reference, t and dt; never the true plant, the
faults or the disturbances. It has the shape of its parts (`observers.Observer`,
`controllers.InnerLoop`):

    init(gains, ctx) -> cstate                            ctx.t is None at init
    step(gains, cstate, ctx) -> (cstate, Command, estimates)

`ctx.err` is None: a scheme computes the tracking error it needs (`common.error_meas`) itself.
`estimates` maps names such as "dv" to the controller's estimate of that quantity; the
simulator records each as `<name>_hat` beside its truth `<name>_true`. Adding a controller is
adding a module and one `register(Scheme(...))`; `sim.py` does not change. The built-in
schemes live in one module per section of the dissertation (`ch2`, `ch3_1`, `ch3_2`, `ch3_3`,
`ch4`), imported (and so registered) at the end of this module. A user's own schemes are
registered the same way, from a notebook or a plugin module (`nwmr run --plugin FILE`, or an
entry point in the `nwmr_jax.schemes` group: `nwmr_jax.plugins`).
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

from jax import Array

from ..robot import PLANTS


class Command(NamedTuple):
    """The controller's output: inputs (u1, u2) and the velocity commands behind them.

    On the kinematic plant (u1, u2) are the applied velocities (v, omega); on the velocity
    plant the motor inputs of (2.30); on the torque plant the wheel torques (tau_R, tau_L).
    """

    u1: Array
    u2: Array
    v_c: Array
    w_c: Array


class Scheme(NamedTuple):
    """A closed-loop scheme: its name, the plant kind it runs on, its gains and its two steps.

    - `name`: the key in the registry and in configs (`scheme = "..."`);
    - `plant`: "kinematic", "velocity" or "torque" (`nwmr list` describes them);
    - `gains`: a parameter dataclass (`params.pytree_dataclass`, every field a
      `params.leaf` or `params.group`), default-constructible: its defaults are the scheme's
      default gains and its field metadata the key reference of `gains.*`;
    - `init(gains, ctx) -> cstate`, with `ctx` the `observers.Context` at t = 0 (ctx.t None);
    - `step(gains, cstate, ctx) -> (cstate, Command, estimates)`;
    - `doc`: one line for `nwmr list` and the key reference.

    Example:

    >>> from nwmr_jax import Command, Scheme
    >>> from nwmr_jax.controllers.kinematic import KanayamaGains
    >>> def init(gains, ctx):
    ...     return ()
    >>> def step(gains, cstate, ctx):
    ...     v, w = ctx.limits.clip(ctx.ref.v, ctx.ref.w)  # feed-forward only
    ...     return cstate, Command(v, w, v, w), {}
    >>> s = Scheme("feedforward", "kinematic", KanayamaGains, init, step, "reference velocities")
    >>> s.plant
    'kinematic'
    """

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


def register(
    scheme: Scheme,
    overwrite: bool = False,
    checks: Iterable[Callable[[Any], str | None]] | None = None,
) -> Scheme:
    """Add `scheme` to the registry (and so to configs, sweeps, tunes and every command).

    `overwrite=True` replaces a scheme of the same name (a notebook cell re-run); otherwise a
    second scheme of a registered name is a `ValueError`. `checks`: functions of a scenario
    returning an error text (naming the key and the allowed range) or None, run on every
    config of this scheme; replacing a scheme without giving `checks` drops the old ones.
    The scheme is validated here (name, plant kind, a default-constructible gains dataclass,
    callable init and step), so a broken plugin fails on registration with one line.

    >>> from nwmr_jax import get_scheme, register
    >>> s = get_scheme("kanayama")
    >>> mine = register(s._replace(name="my_kanayama"), overwrite=True)
    >>> get_scheme("my_kanayama") is mine
    True
    >>> register(s._replace(name="my_kanayama"))
    Traceback (most recent call last):
    ...
    ValueError: scheme 'my_kanayama' is already registered; overwrite=True replaces it
    >>> _ = unregister("my_kanayama")
    """
    _validate(scheme)
    if scheme.name in SCHEMES and not overwrite:
        raise ValueError(
            f"scheme {scheme.name!r} is already registered; overwrite=True replaces it"
        )
    if checks is not None:
        CHECKS[scheme.name] = list(checks)
    elif scheme.name in SCHEMES:
        CHECKS.pop(scheme.name, None)
    SCHEMES[scheme.name] = scheme
    return scheme


def unregister(name: str) -> Scheme:
    """Remove the scheme `name` (and its checks) from the registry; return it.

    >>> from nwmr_jax import get_scheme, register, unregister
    >>> _ = register(get_scheme("kanayama")._replace(name="scratch"))
    >>> unregister("scratch").name, "scratch" in SCHEMES
    ('scratch', False)
    """
    if name not in SCHEMES:
        raise KeyError(f"scheme {name!r} is not registered")
    CHECKS.pop(name, None)
    return SCHEMES.pop(name)


def get_scheme(scheme: str | Scheme) -> Scheme:
    """The registered scheme of that name (a `Scheme` is returned as it is).

    An unknown name is a `KeyError` naming the closest registered one and all of them.

    >>> from nwmr_jax import get_scheme
    >>> get_scheme("kanayama_pi").plant
    'velocity'
    """
    if isinstance(scheme, Scheme):
        return scheme
    try:
        return SCHEMES[scheme]
    except (KeyError, TypeError):
        close = difflib.get_close_matches(str(scheme), list(SCHEMES), n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise KeyError(
            f"unknown scheme {scheme!r}{hint}; registered: {', '.join(sorted(SCHEMES))}"
        ) from None


def scheme_name(scheme: str | Scheme) -> str:
    """The name of a scheme given by name or as a `Scheme`."""
    return scheme.name if isinstance(scheme, Scheme) else scheme


def _validate(s: Any) -> None:
    if not isinstance(s, Scheme):
        raise TypeError(f"register: expected a nwmr_jax.Scheme, got {type(s).__name__}")
    where = f"scheme {s.name!r}"
    if not isinstance(s.name, str) or not s.name.isidentifier():
        raise ValueError(f"{where}: the name must be an identifier (letters, digits, _)")
    if s.plant not in PLANTS:
        raise ValueError(f"{where}: plant = {s.plant!r}; allowed: {', '.join(PLANTS)}")
    if not (isinstance(s.gains, type) and dataclasses.is_dataclass(s.gains)):
        raise ValueError(f"{where}: gains = {s.gains!r} must be a parameter dataclass")
    try:
        s.gains()
    except Exception as exc:  # the gains' defaults are the scheme's default gains
        raise ValueError(
            f"{where}: gains {s.gains.__name__}() fails ({exc}): every field needs a default"
        ) from None
    for part, args in (("init", "gains, ctx"), ("step", "gains, cstate, ctx")):
        f = getattr(s, part)
        if not callable(f):
            raise ValueError(f"{where}: {part} must be a function")
        try:
            inspect.signature(f).bind(*args.split(", "))
        except TypeError:
            raise ValueError(f"{where}: {part} must take ({args})") from None
        except ValueError:  # a callable without a signature (a builtin): not checked
            pass
    if not isinstance(s.doc, str) or not s.doc.strip():
        raise ValueError(f"{where}: doc must be a line describing the scheme")


# the built-in schemes, one module per section (each registers its schemes on import)
from . import ch2, ch3_1, ch3_2, ch3_3, ch4  # noqa: E402, F401
