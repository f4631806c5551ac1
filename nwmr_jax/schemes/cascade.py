"""`cascade`: a scheme from an outer law, observers and an inner loop.

One control step of a cascade, `step(gains, state, ctx)` with `ctx` the step's
`observers.Context` (its model wrapped in a `NominalModel`, its `err` the tracking error):

    signals = {**obs.estimate(gains.<key>, state, ctx) for each observer}     in order
    fault   = (gains.compensate, signals["dv"], signals["dw"])  if an observer estimates dv
    cmd     = outer.command(gains.<outer_key>, ctx, signals, fault, inner.rates)
    cmd     = barrier.materialize(cmd, t)        if an inner loop or an observer reads it
    state, (u1, u2), est = inner.step(gains.<inner_key>, state, ctx, cmd, signals)
    observers updated with Command(u1, u2, v_c, w_c), in the reverse order of `observers`
    estimates = {**signals, **est}

The performance barrier. XLA's CPU backend fuses every consumer with its producers and
recomputes a value inside each consumer's fusion (`barrier.materialize`): the outer law (the
tracking error, its trigonometry, the jvp of the law) would be evaluated once per inner-loop
output, per observer state variable and per accumulator that reads the command. So the
cascade passes the velocity command (and its rates) through `materialize` exactly where it
has more than one consumer: when there is an inner loop or an observer update. A scheme that
applies the command directly and has no observer (`kanayama`, `offset_point`) gets none: the
simulator already materializes the controller's outputs once per step. The barrier changes no
value and no gradient, so scheme authors never need to call it.

Observers are listed from the outer loop inwards (`{"observer": IFO, "eso": ESO}`) and
updated innermost first, the order in which the hand-written schemes updated them (the
inner loop's ESO before the outer loop's IFO). `ctx.model` is a `NominalModel`, so the
nominal coefficients that an inner loop and an observer both read are traced once.

The state is `CascadeState(inner, observers)`: the inner loop's state (or `()`) and a tuple of
the observers' states in the order of `observers`. Everything here is Python at trace time:
which parts there are and which signals they produce is fixed when the step is traced.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax

from ..barrier import materialize
from ..controllers import InnerLoop, OuterLaw, VelocityCommand
from ..observers import Context, NominalModel, Observer
from ..params import group, leaf
from . import Command, Scheme
from .common import error_meas


class CascadeState(NamedTuple):
    inner: Any
    observers: tuple


def _part(gains, key: str | None):
    return gains if key is None else getattr(gains, key)


def _fault(gains, signals: dict):
    if "dv" not in signals:
        return None
    if not hasattr(gains, "compensate"):
        raise TypeError(
            f"{type(gains).__name__} has no leaf `compensate`: a scheme with a fault observer "
            "(an estimate `dv`) needs the compensation weight c of (3.25)/(3.71) in its gains"
        )
    return gains.compensate, signals["dv"], signals["dw"]


def _first_line(cls: type) -> str:
    doc = (cls.__doc__ or cls.__name__).strip()
    return doc.splitlines()[0].rstrip(".") if doc else cls.__name__


def cascade_gains(
    name: str,
    outer: OuterLaw,
    inner: InnerLoop | None,
    observers: Mapping[str, Observer],
    outer_key: str = "kinematic",
    inner_key: str = "inner",
) -> type:
    """A gains dataclass for the parts: the outer law's gains under `outer_key`, each
    observer's parameters under its key, `compensate` (c of (3.25)/(3.71), default 1) where an
    observer estimates the faults `dv`, `dw`, the inner loop's gains under `inner_key`. Every
    field is a group with the part's defaults; the docs are the first lines of their classes'
    docstrings."""

    def need(cls, what):
        if cls is None:
            raise TypeError(f"cascade {name!r}: gains=None needs {what} to name its gains class")
        return cls

    fields = [(outer_key, need(outer.gains, "the outer law"), None)]
    for key, o in observers.items():
        fields.append((key, need(o.params, f"observer {key!r}"), None))
    if any({"dv", "dw"} <= set(o.signals) for o in observers.values()):
        c = leaf(
            1.0, "weight c of the fault compensation v_c + c Delta_hat (3.25)/(3.71)", ge=0, le=1
        )
        fields.append(("compensate", float, c))
    if inner is not None:
        fields.append((inner_key, need(inner.gains, "the inner loop"), None))
    spec = [(k, cls, f if f is not None else group(cls, _first_line(cls))) for k, cls, f in fields]
    title = "".join(part.capitalize() for part in name.split("_")) + "Gains"
    cls = dataclasses.make_dataclass(title, spec, frozen=True)
    cls.__doc__ = f"Gains of the cascade {name!r}, built from its parts."
    cls.__module__ = __name__
    return jax.tree_util.register_dataclass(cls)


def cascade(
    outer: OuterLaw,
    inner: InnerLoop | None = None,
    observers: Mapping[str, Observer] | None = None,
    *,
    plant: str = "velocity",
    name: str,
    gains: type | None = None,
    doc: str = "",
    outer_key: str | None = "kinematic",
    inner_key: str = "inner",
) -> Scheme:
    """The `Scheme` of outer law `outer`, observers and inner loop `inner` (see the module).

    `observers` maps the field of `gains` that holds an observer's parameters to the observer
    (`{"observer": ifo.IFO, "eso": eso.ESO}`); `outer_key` and `inner_key` name the fields of
    the outer law's and the inner loop's gains (`outer_key=None`: the gains are the outer
    law's own). Without an inner loop the velocity command is the input (kinematic plant).
    `gains=None` builds the gains class from the parts (`cascade_gains`), so that swapping or
    adding an observer is one argument. The result is not registered: pass it to
    `schemes.register`.
    """
    obs = dict(observers or {})
    for key, o in obs.items():
        if not isinstance(o, Observer):
            raise TypeError(f"observers[{key!r}] is a {type(o).__name__}, not an Observer")
    if inner is not None and not isinstance(inner, InnerLoop):
        raise TypeError(f"inner is a {type(inner).__name__}, not an InnerLoop")
    if gains is None:
        if outer_key is None:
            raise TypeError(f"cascade {name!r}: gains=None needs an outer_key")
        gains = cascade_gains(name, outer, inner, obs, outer_key, inner_key)
    rates = inner is not None and inner.rates
    barrier = inner is not None or bool(obs)

    def init(g, ctx: Context) -> CascadeState:
        # only an observer's init may read the tracking error (the inner loops' do not)
        err = error_meas(ctx.meas, ctx.ref) if obs else None
        ctx = ctx._replace(model=NominalModel(ctx.model), err=err)
        s_in = inner.init(_part(g, inner_key), ctx) if inner is not None else ()
        return CascadeState(s_in, tuple(o.init(getattr(g, k), ctx) for k, o in obs.items()))

    def step(g, cstate: CascadeState, ctx: Context):
        err = error_meas(ctx.meas, ctx.ref)
        ctx = ctx._replace(model=NominalModel(ctx.model), err=err)
        t = ctx.t
        signals: dict = {}
        for (key, o), s in zip(obs.items(), cstate.observers, strict=True):
            est = o.estimate(getattr(g, key), s, ctx)
            if clash := signals.keys() & est.keys():
                raise ValueError(f"scheme {name!r}: two observers estimate {sorted(clash)}")
            signals.update(est)
        cmd = outer.command(_part(g, outer_key), ctx, signals, _fault(g, signals), rates)
        if barrier:
            cmd = VelocityCommand(*materialize(tuple(c for c in cmd if c is not None), t))
        if inner is not None:
            s_in, (u1, u2), est = inner.step(_part(g, inner_key), cstate.inner, ctx, cmd, signals)
        else:
            s_in, (u1, u2), est = (), (cmd.v_c, cmd.w_c), {}
        out = Command(u1, u2, cmd.v_c, cmd.w_c)
        # updated in the reverse order: the last listed (nearest the actuators) first
        pairs = list(zip(obs.items(), cstate.observers, strict=True))
        new = tuple(
            reversed([o.update(getattr(g, k), s, ctx, out) for (k, o), s in reversed(pairs)])
        )
        return CascadeState(s_in, new), out, {**signals, **est}

    return Scheme(name, plant, gains, init, step, doc)
