"""`kanayama_pi_schedule`: kanayama_pi with its Kanayama gains scheduled over time, the
many-gain tuning problem (`tunes/kanayama_pi_schedule.toml`).

Each of k_x, k_y, k_theta of (2.6) is a piecewise-linear function of time through `N_KNOTS`
knots equally spaced on [0, t_end] and held at its last knot's value after t_end:
k(t) = interp(t, (0, t_end / (N - 1), ..., t_end), (k_0, ..., k_{N-1})), so the scheme has
3 N = 24 tunable Kanayama gains (`gains.schedule.k_x_0` ... `gains.schedule.k_theta_7`) and
the PI inner loop's four. With every knot at its default (2, 10, 4: docs/equations.md §1)
it is kanayama_pi exactly. Resolution: the rates v_c', omega_c' that the inner loop may read
are the `jax.jvp` of (2.6) at the step's gains, dk/dt not included (a schedule of a few knots
over seconds changes the gains slowly against the loop's 20 rad/s).

A plugin, not a built-in scheme: a tune spec loads it with `plugin = "nwmr_jax.tuning.schedule"`
(other commands with `--plugin nwmr_jax.tuning.schedule`), so the built-in registry, the key
reference and every built-in scheme's compiled program stay as they are.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..controllers import OuterLaw
from ..controllers.kinematic import KanayamaGains
from ..controllers.pid import PI, PIGains
from ..params import group, leaf
from ..schemes import register
from ..schemes.cascade import cascade
from ..schemes.common import KANAYAMA

N_KNOTS = 8
NAME = "kanayama_pi_schedule"
_GAINS = (  # (name, default, what, unit): KanayamaGains' defaults
    ("k_x", 2.0, "longitudinal gain k_x", "1/s"),
    ("k_y", 10.0, "lateral gain k_y", "1/m^2"),
    ("k_theta", 4.0, "heading gain k_theta", "1/s"),
)


def _schedule_class() -> type:
    fields = [
        (
            f"{name}_{i}",
            float,
            leaf(
                default,
                f"{what} at knot {i} of {N_KNOTS} (t = {i} t_end / {N_KNOTS - 1})",
                gt=0,
                unit=unit,
            ),  # fmt: skip
        )
        for name, default, what, unit in _GAINS
        for i in range(N_KNOTS)
    ]
    fields.append(
        ("t_end", float, leaf(15.0, "time of the last knot (held after it)", gt=0, unit="s"))
    )
    cls = dataclasses.make_dataclass("KanayamaScheduleGains", fields, frozen=True)
    cls.__doc__ = "Kanayama gains (2.6) as piecewise-linear functions of time, knot values."
    cls.__module__ = __name__
    return jax.tree_util.register_dataclass(cls)


KanayamaScheduleGains = _schedule_class()


def scheduled(g, t) -> KanayamaGains:
    """The Kanayama gains at time t: each interpolated linearly between its knots."""
    knots = jnp.linspace(0.0, 1.0, N_KNOTS, dtype=jnp.result_type(t)) * g.t_end

    def at(name):
        values = jnp.stack([getattr(g, f"{name}_{i}") for i in range(N_KNOTS)])
        return jnp.interp(t, knots, values)

    return KanayamaGains(*(at(name) for name, *_ in _GAINS))


def _command(g, ctx, signals, fault, rates):
    return KANAYAMA.command(scheduled(g, ctx.t), ctx, signals, fault, rates)


SCHEDULE = OuterLaw(_command, KanayamaScheduleGains)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class KanayamaPIScheduleGains:
    schedule: KanayamaScheduleGains = group(
        KanayamaScheduleGains, "outer loop: Kanayama law (2.6), gains scheduled over time"
    )
    inner: PIGains = group(PIGains, "inner loop: PI on the velocity errors")


register(
    cascade(
        SCHEDULE,
        PI,
        name=NAME,
        gains=KanayamaPIScheduleGains,
        outer_key="schedule",
        doc="kanayama_pi with k_x, k_y, k_theta piecewise linear in time (8 knots each, 24 "
        "gains: the many-gain tune spec)",
    )
)
