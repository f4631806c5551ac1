"""Controllers: kinematic tracking laws (outer loop) and velocity/torque laws (inner loop).

The laws are plain functions over their own gains (`kanayama`, `pi_step`, `pi_smc_step`,
...). Each inner loop is also exposed as one `InnerLoop` object with fixed signatures, so
that `schemes.cascade` can put any of them under any outer law:

    init(gains, ctx) -> state
    step(gains, state, ctx, cmd, signals) -> (state, (u1, u2), estimates)

and each outer law as one `OuterLaw` object (`schemes.common.KANAYAMA`, `ch3_1.OFFSET_POINT`):

    command(gains, ctx, signals, fault, rates) -> VelocityCommand

with `fault` = (c, Delta_v_hat, Delta_omega_hat), the compensation weight and a fault
observer's estimate (None without one), and `rates` whether the inner loop needs v_c', w_c'.

`ctx` is the step's `observers.Context`; `cmd` a `VelocityCommand` (v_c, w_c and, when the
loop asks for them with `rates=True`, their time derivatives v_c', w_c'; None otherwise);
`signals` the observers' estimates of the step (a dict: `v`, `w`, `Dv`, `Dw`, ...), which a
loop reads where it uses an estimate and replaces by the measurement (or zero) where there is
none. The inputs returned are those the actuators are asked for, after the loop's own
saturation where it has one; `estimates` a dict of named signals of its own (or empty).

| object                      | law                               | reads from signals | rates |
| --------------------------- | --------------------------------- | ------------------ | ----- |
| `pid.PI`                    | PI on the velocity errors         | -                  | no    |
| `pid.PID`                   | conventional PID (chapter 3.1)    | -                  | no    |
| `ipid.IPID`                 | iPID (3.10), saturated            | -                  | yes   |
| `pi_smc.PI_SMC`             | PI-surface SMC (3.54), saturated  | Dv, Dw (else 0)    | yes   |
| `adaptive_smc.ADAPTIVE_SMC` | adaptive SMC (3.31) as corrected  | v, w, Dv, Dw       | yes   |
| `adaptive_smc.FIXED_SMC`    | B-SMC, fixed switching gain       | -                  | yes   |

The adaptive SMC is the stable replacement of (3.31) of docs/equations.md §7, saturated.
Chapter 4's GISMC (`ppc.gismc_step`) is not an inner loop of this kind: it acts on the
centre-of-mass error with a funnel, not on a velocity command (see `schemes/ch4.py`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from jax import Array


class VelocityCommand(NamedTuple):
    """The outer loop's command and, where the inner loop needs them, its time derivatives."""

    v_c: Array
    w_c: Array
    dv_c: Array | None = None
    dw_c: Array | None = None


class InnerLoop(NamedTuple):
    """An inner loop as two pure functions (see the module docstring); `rates`: whether its
    law uses the command's time derivative (the outer law then computes it by `jax.jvp`);
    `gains`: its gains dataclass."""

    init: Callable[[Any, Any], Any]
    step: Callable[..., tuple[Any, tuple[Array, Array], dict[str, Array]]]
    rates: bool = False
    gains: type | None = None


class OuterLaw(NamedTuple):
    """An outer (kinematic) law: `command(gains, ctx, signals, fault, rates)` (see above);
    `gains` its gains dataclass."""

    command: Callable[..., VelocityCommand]
    gains: type | None = None
