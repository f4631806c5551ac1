"""The first rule of the scheme contract, checked when a plugin is loaded: a scheme traces.

`trace(scheme)` checks what would otherwise fail late, inside the first compile of a run,
sweep or tune, with a JAX traceback:

- signature: `init` must take the protocol's 2 arguments `(gains, ctx)` and `step` its 3
  `(gains, cstate, ctx)` (`ctx` the step's `observers.Context`); `schemes.register` refuses
  another signature already, this check is for a `Scheme` traced without registering it;
- structure: `step` must return `(cstate, Command(u1, u2, v_c, w_c), estimates)`, the new
  `cstate` of the structure `init` returned and `estimates` a dict of arrays;
- concretisation: neither may use a traced value as a Python value (`float(x)`, `int(x)`,
  `if x > 0:` on an array), which fails once the numbers are abstract under `jit`.

It builds the scheme's default scenario (its default gains and model) on a run of three
10 ms steps and traces its metrics-only rollout (what every sweep and tune compiles) once with
`jax.eval_shape`, which runs `init` and `step` on abstract values and compiles nothing
(0.3-1.5 s per scheme on a shared 2-core machine).
`plugins` runs it on every scheme a plugin registers, so a broken plugin is one line naming
the plugin file and the scheme; `testing.check_scheme` runs it first too, before its
compiled checks. This module sits in layer 4 with `plugins` (it needs `config` and `sim`,
nothing above), so that loading a plugin does not reach up to `testing` (layer 8).
"""

from __future__ import annotations

import inspect
import os
import traceback
from pathlib import Path

import jax
import numpy as np

from . import config
from .schemes import Scheme
from .sim import make_rollout
from .specs import ConfigError

INIT_ARGS = ("gains", "ctx")
STEP_ARGS = ("gains", "cstate", "ctx")
STEP_RETURNS = "(cstate, Command(u1, u2, v_c, w_c), {name: estimate})"
HORIZON_STEPS = 3
DT = 0.01

# frames of these folders are not the user's: this package, jax, numpy, the standard library
_NOT_USER = tuple(
    Path(f).resolve().parent for f in (__file__, jax.__file__, np.__file__, os.__file__)
)


class SchemeContractError(AssertionError):
    """A scheme breaks the contract; the message names the scheme and the broken rule."""


def trace(scheme: Scheme) -> None:
    """Trace `scheme`'s rollout once on a tiny default scenario (module docstring);
    `SchemeContractError` (one line: the scheme, the rule, where in the user's code) if its
    signature, the structure of what it returns, or a concretisation is wrong."""
    where = f"scheme {scheme.name!r}"
    _signature(scheme.init, "init", INIT_ARGS, where)
    _signature(scheme.step, "step", STEP_ARGS, where)
    table = {
        "scheme": scheme.name,
        "sim": {"dt": DT, "horizon": HORIZON_STEPS * DT},
        "metrics": {"t_settle": 0.0},
    }
    try:
        cfg = config.from_table(table, where, quiet=True, scheme=scheme)
    except ConfigError as exc:
        raise SchemeContractError(f"{where}: its default scenario is invalid ({exc})") from None
    try:
        jax.eval_shape(make_rollout(cfg.spec, record=False), cfg.scenario)
    except Exception as exc:  # noqa: BLE001 - whatever user code raises is reported
        raise SchemeContractError(f"{where}: {_problem(exc)}{_user_frame(exc)}") from None


def _signature(fn, name: str, args: tuple[str, ...], where: str) -> None:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # a builtin or a C function: nothing to check here
        return
    try:
        sig.bind(*args)
    except TypeError:
        have = ", ".join(sig.parameters)
        raise SchemeContractError(
            f"{where}: {name}({have}) cannot take the protocol's {len(args)} arguments; "
            f"write {name}({', '.join(args)})"
        ) from None


_CONCRETE = (
    jax.errors.ConcretizationTypeError,
    jax.errors.TracerBoolConversionError,
    jax.errors.TracerIntegerConversionError,
    jax.errors.TracerArrayConversionError,
)


def _problem(exc: BaseException) -> str:
    first = _first_line(exc)
    if isinstance(exc, _CONCRETE):
        return (
            "uses a traced value as a Python value (float(), int(), bool() or an `if` on an "
            f"array), which fails under jit; use jnp (jnp.where for a branch) ({first})"
        )
    return (
        f"its init/step do not give what the closed loop needs: step must return "
        f"{STEP_RETURNS} with cstate of the structure init returns ({first})"
    )


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def _user_frame(exc: BaseException) -> str:
    """`, at FILE:LINE` of the deepest frame of the traceback outside this package, jax,
    numpy and the standard library (the user's code), or nothing."""
    for fs in reversed(traceback.extract_tb(exc.__traceback__)):
        p = Path(fs.filename).resolve()
        if p.suffix == ".py" and not any(p.is_relative_to(d) for d in _NOT_USER):
            return f", at {fs.filename}:{fs.lineno}"
    return ""
