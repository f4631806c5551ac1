"""The plant: kinematics, tracking error, velocity dynamics and the plant kinds the loop runs.

A plant kind is a pair of pure functions over `PlantState` (named scalar leaves):

- `hold(state, u1, u2)`: the state at the start of a zero-order-hold period;
- `derivative(model, faults, dists, t, state, u1, u2, on=None)`: the right-hand side, where
  `model` is the *true* (perturbed) parameter set, (u1, u2) the saturated command and `on`
  an optional pair (fault switch states, disturbance switch states) sampled at the control
  instant (default: sampled at t);
- `known_accel(model, state, u1, u2)`: the part of (v', omega') the *nominal* `model` knows
  (None for the kinematic plant); the lumped disturbance D the observers estimate, and whose
  truth the simulator records, is the rest: D = (v', omega') - known_accel.

`models` names the model kinds (`MODELS`) the plant runs on.

`kinematic`: the velocity commands are applied directly (v, omega = u); faults of (2.7)/(4.1)
act on the realised velocities. `velocity`: the velocity dynamics (2.30) driven by motor
inputs, with input faults (2.27) and disturbances; known part k1 u1 + k2 v, k3 u2 + k4 omega.
`torque`: the Fierro-Lewis reduced dynamics with centre-of-mass offset d (`torque.py`,
docs/equations.md §2(c)) driven by the wheel torques (u1, u2) = (tau_R, tau_L), with the same fault
windows (input faults (2.27) on the torques, velocity deviations (2.7), wheel loss (4.1)) and the
external disturbances entering v', omega'; the pose is the wheel-axle centre, (3.15)'s z1, and the
known part is (3.15)'s B tau. On every plant the pose moves with the drive velocities less
the velocity faults and the wheel slip (docs/equations.md §13): `realised_velocity`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from jax import Array

from .. import disturbances as _dist
from .. import faults as _faults
from .dynamics import MODELS, DCServo, Pioneer, velocity_dynamics
from .kinematics import error_dynamics, tracking_error, unicycle, wrap_angle
from .torque import TorqueDrive, torque_dynamics

__all__ = [
    "MODELS",
    "PLANTS",
    "DCServo",
    "Pioneer",
    "PlantKind",
    "PlantState",
    "TorqueDrive",
    "error_dynamics",
    "realised_velocity",
    "torque_dynamics",
    "tracking_error",
    "truth_names",
    "truths",
    "unicycle",
    "velocity_dynamics",
    "wrap_angle",
]


class PlantState(NamedTuple):
    """Pose and drive velocities (the velocities before velocity faults and slip act; the
    pose moves with `realised_velocity`)."""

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
    known_accel: Callable | None
    models: tuple[str, ...]


def realised_velocity(model, faults, dists, t, s: PlantState, on=None) -> tuple[Array, Array]:
    """(v, omega) the pose moves with: the drive velocities less the velocity faults
    (2.7)/(4.1) and the wheel slip of the disturbance windows (docs/equations.md §13).

    `s` is the state of the hold period (`hold(state, u1, u2)`): on the kinematic plant its
    drive velocities are the command being applied, not the previous one. The simulator
    records this as `v_real`, `omega_real` at each sample (the value at t_k+, the start of
    the hold period).
    """
    on_f, on_d = (None, None) if on is None else on
    dv, dw = _faults.velocity_deviation(faults, t, s.v, s.w, model.h, on_f)
    sv, sw = _dist.slip_velocity(dists, t, model.r, model.h, on_d)
    return s.v - dv - sv, s.w - dw - sw


def truths(plant: PlantKind, model, truth, faults, dists, t, s: PlantState, u1, u2) -> dict:
    """True values of the quantities observers estimate, for `<name>_true` columns.

    dv, dw: the velocity faults (2.7)/(4.1), the fault alone. A fault observer fed the commanded
    velocities (docs/equations.md §3) estimates the command minus the realised velocity, which is
    the fault plus the inner loop's error v_c - v (plus slip): the recording holds that as
    `dv_lumped_true`, `dw_lumped_true` beside `dv_true`, `dw_true` (the metrics `dv_est_*` compare
    with the fault alone). v, w: the drive velocities; Dv, Dw: the lumped disturbance relative to
    the *nominal* `model`, v' minus the part of it the plant kind says that model knows
    (`known_accel`: k1 u1 + k2 v for the velocity plant (2.30), B tau for the torque plant (3.15)),
    which holds input faults, model error and external disturbances together. `truth` is the true
    model the plant runs on.
    """
    dv, dw = _faults.velocity_deviation(faults, t, s.v, s.w, truth.h)
    out = {"dv": dv, "dw": dw, "v": s.v, "w": s.w}
    if plant.has_motors:
        ds = plant.derivative(truth, faults, dists, t, s, u1, u2)
        a_v, a_w = plant.known_accel(model, s, u1, u2)
        out["Dv"] = ds.v - a_v
        out["Dw"] = ds.w - a_w
        ext_v, ext_w = _dist.lumped(dists, t)
        out["Dv_ext"], out["Dw_ext"] = ext_v + 0.0 * s.v, ext_w + 0.0 * s.v
    return out


def truth_names(plant: PlantKind) -> tuple[str, ...]:
    """The keys `truths` returns for `plant`."""
    motors = ("Dv", "Dw", "Dv_ext", "Dw_ext") if plant.has_motors else ()
    return ("dv", "dw", "v", "w", *motors)


def _realised_pose_rate(model, faults, dists, t, s: PlantState, on=None):
    return unicycle(s.theta, *realised_velocity(model, faults, dists, t, s, on))


def _kinematic_hold(s: PlantState, u1: Array, u2: Array) -> PlantState:
    return s._replace(v=u1, w=u2)


def _kinematic_derivative(model, faults, dists, t, s: PlantState, u1, u2, on=None) -> PlantState:
    dx, dy, dth = _realised_pose_rate(model, faults, dists, t, s, on)
    zero = 0.0 * s.v
    return PlantState(dx, dy, dth, zero, zero)


def _velocity_hold(s: PlantState, u1: Array, u2: Array) -> PlantState:
    return s


def _velocity_derivative(model, faults, dists, t, s: PlantState, u1, u2, on=None) -> PlantState:
    on_f, on_d = (None, None) if on is None else on
    u1f, u2f = _faults.motor_input(faults, t, u1, u2, on_f)
    d_v, d_w = _dist.lumped(dists, t, on_d)
    dv, dw = velocity_dynamics(model, s.v, s.w, u1f, u2f, d_v, d_w)
    dx, dy, dth = _realised_pose_rate(model, faults, dists, t, s, on)
    return PlantState(dx, dy, dth, dv, dw)


def _velocity_known(model, s: PlantState, u1, u2):
    k1, k2, k3, k4 = model.coefficients()
    return k1 * u1 + k2 * s.v, k3 * u2 + k4 * s.w


def _torque_derivative(model, faults, dists, t, s: PlantState, u1, u2, on=None) -> PlantState:
    on_f, on_d = (None, None) if on is None else on
    tau_r, tau_l = _faults.motor_input(faults, t, u1, u2, on_f)
    d_v, d_w = _dist.lumped(dists, t, on_d)
    dv, dw = torque_dynamics(model, s.v, s.w, tau_r, tau_l, d_v, d_w)
    dx, dy, dth = _realised_pose_rate(model, faults, dists, t, s, on)
    return PlantState(dx, dy, dth, dv, dw)


def _torque_known(model, s: PlantState, u1, u2):
    return model.input_accel(u1, u2)


PLANTS = {
    "kinematic": PlantKind(
        "kinematic",
        _kinematic_hold,
        _kinematic_derivative,
        False,
        "unicycle (2.3); the commands (v_c, omega_c) are the drive velocities",
        None,
        ("dc_servo", "pioneer", "torque"),
    ),
    "velocity": PlantKind(
        "velocity",
        _velocity_hold,
        _velocity_derivative,
        True,
        "unicycle (2.3) driven by the velocity dynamics (2.30) with motor inputs",
        _velocity_known,
        ("dc_servo", "pioneer"),
    ),
    "torque": PlantKind(
        "torque",
        _velocity_hold,
        _torque_derivative,
        True,
        "unicycle (2.3) of the axle centre driven by the torque dynamics (3.15), CoM offset d",
        _torque_known,
        ("torque",),
    ),
}
