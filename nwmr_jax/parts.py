"""The part protocol: every stage of the closed loop as two pure functions over its own state.

One control period is a chain of parts, in the manner of optax's `chain` of
`GradientTransformation(init, update)` pairs and of a scheme's own parts (`observers.Observer`,
`controllers.InnerLoop`): the sensors, the scheme, the actuator, the metric accumulators and
the plant each are

    init(params, ctx) -> (state, outputs)
    step(params, state, ctx) -> (state, outputs)

- `params`: the scenario, every number of the run (a tree of leaves: drawn, vmapped,
  differentiated); each part reads its own fields of it;
- `state`: the part's own named state (a NamedTuple of scalars, a dict, or `()`), carried from
  one step to the next; no part reads another's;
- `ctx`: the `LoopContext` the parts share: the step, the time, the reference, the true plant
  and, in `out`, the named outputs of the parts that ran before it in this step;
- `outputs`: a dict of named signals, which the later parts read from `ctx.out`.

`init` returns outputs as `step` does because a later part's init may need them: the scheme's
observers start from the sensors' first measurement. Which parts there are is static (Python
at trace time); `sim.make_step` composes them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from jax import Array


class LoopContext(NamedTuple):
    """What the parts of the loop share at one control step (at init: k = 0, t = 0).

    `truth` is the true plant's model and `plant` the true state the step starts from: the
    sensors, the actuator, the plant and the metrics read them; the scheme sees only what
    the sensors output (`out["meas"]`) and its nominal model.
    """

    k: Array
    t: Array
    dt: float
    ref: Any
    truth: Any
    plant: Any
    out: dict

    def given(self, outputs: dict) -> LoopContext:
        """This context with `outputs` added to `out` (the next part's context)."""
        return self._replace(out={**self.out, **outputs})


class Part(NamedTuple):
    """One stage of the loop: `init(params, ctx) -> (state, outputs)` and
    `step(params, state, ctx) -> (state, outputs)` (see the module docstring)."""

    init: Callable[[Any, LoopContext], tuple[Any, dict]]
    step: Callable[[Any, Any, LoopContext], tuple[Any, dict]]


def stateless(step: Callable[[Any, LoopContext], dict]) -> Part:
    """A part without state: `step(params, ctx) -> outputs` at every step, no outputs at init."""
    return Part(lambda params, ctx: ((), {}), lambda params, state, ctx: ((), step(params, ctx)))
