"""State, disturbance and fault observers, one module each, and their one protocol.

Every observer module keeps its equations as plain functions over its own measurement type
(`fo.init/estimate/step` on the tracking error, `eso.init/estimate/step` on the drive
velocities, ...) and exposes one `Observer` object that adapts them to a closed loop, in the
manner of optax's `GradientTransformation(init, update)`:

    init(params, ctx) -> state
    estimate(params, state, ctx) -> {name: signal}     before the command of the step
    update(params, state, ctx, cmd) -> state           after it, with what was commanded

`ctx` is the step's `Context` (nominal model, limits, measurement, reference, tracking
error, t, dt); `cmd` is the scheme's `Command` (u1, u2, v_c, w_c: the applied inputs after
saturation and the velocity commands). The estimate comes before the update because the fault
observers' estimate feeds the command of the same step, and the update needs that command.
Estimates are always a dict of named signals; the names are the simulator's: `dv`, `dw`
(velocity faults (2.7)), `v`, `w` (drive velocities), `Dv`, `Dw` (lumped disturbances of the
velocity dynamics), `Fv`, `Fw` (the ultra-local F), or names without a truth (`z3a`, ...).

| object                     | sees (meas)           | update input          | estimates        |
| -------------------------- | --------------------- | --------------------- | ---------------- |
| `fo.FO`, `ifo.IFO`         | tracking error (2.4)  | commanded (v_c, w_c)  | dv, dw           |
| `eso.ESO`                  | drive velocities      | k1 u1 + k2 v, ...     | v, w, Dv, Dw     |
| `higo.HIGO`                | pose                  | B_hat tau             | v, w, Dv, Dw     |
| `ido.IDO`                  | centre of mass (4.10) | N tau + Q             | z3a, z3b, ...    |
| `ultralocal.ALGEBRAIC`,    | drive velocities      | applied (u1, u2)      | Fv, Fw           |
| `ultralocal.DIFFERENCE`    |                       |                       |                  |
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from jax import Array


class Context(NamedTuple):
    """What every part of a closed loop may read at one control step (never the truth).

    `model` is a `NominalModel` (the nominal model, `coefficients()` computed once per step);
    `err` is the tracking error (2.4) with the reference velocities (`fo.ErrorMeas`),
    computed once per step by the scheme and shared by the outer law and the observers. At
    init `t` is None, and a cascade without observers passes `err` = None (no part reads it).
    """

    model: Any
    limits: Any
    meas: Any
    ref: Any
    err: Any
    t: Array
    dt: float


class NominalModel:
    """The nominal model as the parts of one step see it: every attribute of `model`, with
    `coefficients()` (k1 ... k4 of (2.30), which an inner loop and an observer may both read)
    computed once, where it is first asked for, so a step traces it once, as a hand-written
    step that shares it would (XLA does not always merge the copies)."""

    def __init__(self, model: Any):
        self._model = model
        self._k = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._model, name)

    def coefficients(self):
        if self._k is None:
            self._k = self._model.coefficients()
        return self._k


class Observer(NamedTuple):
    """An observer as three pure functions with fixed signatures (see the module docstring).

    `params` is its parameter dataclass (what `schemes.cascade` puts in a scheme's gains when
    it builds them), `signals` the names its `estimate` returns.
    """

    init: Callable[[Any, Context], Any]
    estimate: Callable[[Any, Any, Context], dict[str, Array]]
    update: Callable[[Any, Any, Context, Any], Any]
    params: type | None = None
    signals: tuple[str, ...] = ()
