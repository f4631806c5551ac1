"""The plant: kinematics, tracking error, velocity dynamics and the plant kinds the loop runs.

A plant kind is a pair of pure functions over `PlantState` (named scalar leaves):

- `hold(state, u1, u2)`: the state at the start of a zero-order-hold period;
- `derivative(model, faults, dists, t, state, u1, u2, on=None)`: the right-hand side, where
  `model` is the *true* (perturbed) parameter set, (u1, u2) the saturated command and `on`
  an optional pair (fault switch states, disturbance switch states) sampled at the control
  instant (default: sampled at t).

`kinematic`: the velocity commands are applied directly (v, omega = u); faults of (2.7)/(4.1)
act on the realised velocities. `velocity`: the velocity dynamics (2.30) driven by motor
inputs, with input faults (2.27) and disturbances. The torque-level model with centre-of-mass
offset and wheel slip (4.1)-(4.10) is a third kind that chapter 4 adds here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from jax import Array

from .. import disturbances as _dist
from .. import faults as _faults
from .dynamics import MODELS, DCServo, Pioneer, velocity_dynamics
from .kinematics import error_dynamics, tracking_error, unicycle, wrap_angle

__all__ = [
    "MODELS",
    "PLANTS",
    "DCServo",
    "Pioneer",
    "PlantKind",
    "PlantState",
    "error_dynamics",
    "tracking_error",
    "unicycle",
    "velocity_dynamics",
    "wrap_angle",
]


class PlantState(NamedTuple):
    """Pose and drive velocities (the velocities before velocity faults act)."""

    x: Array
    y: Array
    theta: Array
    v: Array
    w: Array


class PlantKind(NamedTuple):
    name: str
    hold: Callable
    derivative: Callable
    has_motors: bool
    doc: str


def _realised_pose_rate(model, faults, t, s: PlantState, on_f=None):
    dv, dw = _faults.velocity_deviation(faults, t, s.v, s.w, model.h, on_f)
    return unicycle(s.theta, s.v - dv, s.w - dw)


def _kinematic_hold(s: PlantState, u1: Array, u2: Array) -> PlantState:
    return s._replace(v=u1, w=u2)


def _kinematic_derivative(model, faults, dists, t, s: PlantState, u1, u2, on=None) -> PlantState:
    dx, dy, dth = _realised_pose_rate(model, faults, t, s, None if on is None else on[0])
    zero = 0.0 * s.v
    return PlantState(dx, dy, dth, zero, zero)


def _velocity_hold(s: PlantState, u1: Array, u2: Array) -> PlantState:
    return s


def _velocity_derivative(model, faults, dists, t, s: PlantState, u1, u2, on=None) -> PlantState:
    on_f, on_d = (None, None) if on is None else on
    u1f, u2f = _faults.motor_input(faults, t, u1, u2, on_f)
    d_v, d_w = _dist.lumped(dists, t, on_d)
    dv, dw = velocity_dynamics(model, s.v, s.w, u1f, u2f, d_v, d_w)
    dx, dy, dth = _realised_pose_rate(model, faults, t, s, on_f)
    return PlantState(dx, dy, dth, dv, dw)


PLANTS = {
    "kinematic": PlantKind(
        "kinematic",
        _kinematic_hold,
        _kinematic_derivative,
        False,
        "unicycle (2.3); the commands (v_c, omega_c) are the drive velocities",
    ),
    "velocity": PlantKind(
        "velocity",
        _velocity_hold,
        _velocity_derivative,
        True,
        "unicycle (2.3) driven by the velocity dynamics (2.30) with motor inputs",
    ),
}
