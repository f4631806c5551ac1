"""Wheel slip (docs/equations.md §13): the pose loses (r/2)(varpi_R + varpi_L) of v and
(r/2h)(varpi_R - varpi_L) of omega while a slip window is on. Checked on the kinematic plant, where
the heading has a closed form, and on the torque plant against SciPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nwmr_jax.disturbances import DisturbanceWindow
from nwmr_jax.robot import PLANTS, DCServo, PlantState
from nwmr_jax.robot.torque import TorqueDrive
from nwmr_jax.sim import rk4

BETA, F, T_ON = 0.15, 1.3, 0.5


def _run(plant_name, model, u, s0, n, dt):
    plant = PLANTS[plant_name]
    dists = (DisturbanceWindow(t_on=T_ON, slip_beta=BETA, slip_freq=F),)

    @jax.jit
    def go(s):
        def body(s, k):
            t = k * dt
            on = ((), (jnp.where(t >= T_ON, 1.0, 0.0),))
            s0 = plant.hold(s, *u)
            s1 = rk4(lambda tt, ss: plant.derivative(model, (), dists, tt, ss, *u, on), t, s0, dt)
            return s1, s1

        return jax.lax.scan(body, s, jnp.arange(n, dtype=jnp.float64))[1]

    return go(s0)


def test_heading_follows_the_closed_form_on_the_kinematic_plant():
    """v = omega = 0 commanded: theta' = -(r/2h) beta (sin f t - cos f t) from T_ON on."""
    m = DCServo()
    dt, n = 1e-3, 3000
    s0 = PlantState(*(jnp.asarray(a) for a in (0.0, 0.0, 0.4, 0.0, 0.0)))
    traj = _run("kinematic", m, (0.0, 0.0), s0, n, dt)
    t = (np.arange(n) + 1) * dt
    ta = np.maximum(t, T_ON)
    c = m.r * BETA / (2 * m.h * F)  # integral of sin - cos from T_ON to t, times r beta / 2h
    theta = 0.4 - c * ((np.cos(F * T_ON) - np.cos(F * ta)) - (np.sin(F * ta) - np.sin(F * T_ON)))
    # float64; windows switch at control instants, T_ON is one, so RK4 is exact to 1e-10
    np.testing.assert_allclose(np.asarray(traj.theta), theta, rtol=0, atol=1e-10)
    assert np.ptp(np.asarray(traj.x)) > 1e-3  # the slip also moves the robot


def test_torque_plant_with_slip_matches_solve_ivp():
    m = TorqueDrive(d=0.1)
    tau = (3.0, 1.0)
    dt, n = 1e-3, 2000
    s0 = PlantState(*(jnp.asarray(a) for a in (0.2, -0.1, 0.3, 0.5, 0.2)))
    traj = _run("torque", m, tau, s0, n, dt)
    j = m.I + m.m * m.d**2

    def rhs(t, y):
        x, yy, th, v, w = y
        on = 1.0 if t >= T_ON else 0.0
        wr, wl = BETA * np.sin(F * t), BETA * np.cos(F * t)
        vr = v - on * m.r / 2 * (wr + wl)
        wrl = w - on * m.r / (2 * m.h) * (wr - wl)
        dv = (tau[0] + tau[1]) / (m.m * m.r) + m.d * w**2
        dw = (m.h * (tau[0] - tau[1]) / m.r - m.m * m.d * v * w) / j
        return [vr * np.cos(th), vr * np.sin(th), wrl, dv, dw]

    t_eval = (np.arange(n) + 1) * dt
    ref = solve_ivp(rhs, (0, n * dt), np.asarray(s0, float), "DOP853", t_eval=t_eval,
                    rtol=1e-12, atol=1e-12, max_step=0.5 * dt)  # fmt: skip
    for i, name in enumerate(("x", "y", "theta", "v", "w")):
        np.testing.assert_allclose(np.asarray(getattr(traj, name)), ref.y[i], atol=1e-9)


@pytest.mark.parametrize("bad", [-0.1, float("nan")])
def test_negative_slip_is_rejected(bad):
    from nwmr_jax import config

    with pytest.raises(config.ConfigError, match="disturbances.0.slip_beta"):
        config.from_table({"disturbances": [{"slip_beta": bad}]}, "cfg.toml")
