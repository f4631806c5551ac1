"""The torque plant's reduced model (Fierro-Lewis, docs/equations.md §2(c)) integrated by RK4
against SciPy's solve_ivp of the full constrained Lagrangian, written here: three generalized
coordinates q = (x, y, theta) of the wheel-axle centre, the CoM a distance d ahead, the nonholonomic
constraint -x' sin(theta) + y' cos(theta) = 0 with a Lagrange multiplier, held torques."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nwmr_jax.disturbances import Uncertainty
from nwmr_jax.faults import FaultWindow, windows_on
from nwmr_jax.robot import PLANTS, PlantState, TorqueDrive
from nwmr_jax.sim import rk4

PERIOD, N_PERIODS = 0.04, 50  # 2 s, a new torque pair every 40 ms
FAULT = dict(t_on=0.6, t_off=1.4, alpha_1=0.7, du_2=-3.0)  # LoE and bias (2.27) on the torques


def torques():
    rng = np.random.default_rng(1)
    return rng.uniform(-30, 30, N_PERIODS), rng.uniform(-30, 30, N_PERIODS)


def lagrangian_rhs(t, z, tau_r, tau_l, m, inertia, r, h, d):
    """(q, q') -> (q', q''). T = m/2 |p_c'|^2 + I/2 theta'^2 with p_c = (x + d c, y + d s):
    M(q) q'' + C(q, q') = B(q) tau + A^T lambda, A = [-s, c, 0], and the constraint
    differentiated, A q'' + A' q' = 0 (index reduction), solved together for q'' and lambda."""
    x, y, th, dx, dy, dth = z
    c, s = np.cos(th), np.sin(th)
    mass = np.array(
        [
            [m, 0.0, -m * d * s],
            [0.0, m, m * d * c],
            [-m * d * s, m * d * c, inertia + m * d * d],
        ]
    )
    # d/dt(dT/dq') - dT/dq minus M q'': the velocity terms of the Euler-Lagrange equations
    coriolis = np.array([-m * d * c * dth**2, -m * d * s * dth**2, 0.0])
    force = np.array([c * (tau_r + tau_l), s * (tau_r + tau_l), h * (tau_r - tau_l)]) / r
    a = np.array([-s, c, 0.0])
    kkt = np.zeros((4, 4))
    kkt[:3, :3], kkt[:3, 3], kkt[3, :3] = mass, -a, a
    rhs = np.append(force - coriolis, dth * (c * dx + s * dy))  # -A' q'
    ddq = np.linalg.solve(kkt, rhs)[:3]
    return [dx, dy, dth, *ddq]


def scipy_run(model: TorqueDrive, s0):
    u1s, u2s = torques()
    x, y, th, v, w = s0
    z = np.array([x, y, th, v * np.cos(th), v * np.sin(th), w])
    out = []
    for n in range(N_PERIODS):
        t0 = n * PERIOD
        tr, tl = u1s[n], u2s[n]
        if FAULT["t_on"] <= t0 < FAULT["t_off"]:
            tr, tl = FAULT["alpha_1"] * tr, tl + FAULT["du_2"]
        sol = solve_ivp(
            lagrangian_rhs,
            (t0, t0 + PERIOD),
            z,
            args=(tr, tl, model.m, model.I, model.r, model.h, model.d),
            method="DOP853",
            rtol=1e-12,
            atol=1e-13,
        )
        z = sol.y[:, -1]
        c, s = np.cos(z[2]), np.sin(z[2])
        lateral = -s * z[3] + c * z[4]
        out.append([z[0], z[1], z[2], c * z[3] + s * z[4], z[5], lateral])
    return np.array(out)


def jax_run(model: TorqueDrive, s0, substeps: int):
    plant = PLANTS["torque"]
    faults = (FaultWindow(**FAULT),)
    u1s, u2s = torques()

    def body(s, xs):
        k, u1, u2 = xs
        t = k * PERIOD
        on = (windows_on(faults, t), ())

        def f(tt, ss):
            return plant.derivative(model, faults, (), tt, ss, u1, u2, on)

        s = rk4(f, t, s, PERIOD, substeps)
        return s, jnp.stack(list(s))

    init = PlantState(*(jnp.asarray(v) for v in s0))
    ks = jnp.arange(N_PERIODS, dtype=jnp.float64)
    run = jax.jit(lambda: jax.lax.scan(body, init, (ks, jnp.asarray(u1s), jnp.asarray(u2s)))[1])
    return np.asarray(run())


S0 = (0.2, -0.1, 0.4, 0.3, -0.2)


@pytest.mark.parametrize("d", [0.1, -0.15, 0.0])
def test_reduced_model_matches_constrained_lagrangian(d):
    """float64, RK4 at h = 1 ms: pose and (v, omega) within 1e-11 (measured 7e-13 at d = 0.1)
    of the DAE solution over 2 s of random held torques (with an input fault); the DAE's
    lateral velocity stays ~0."""
    model = dataclasses.replace(TorqueDrive(), d=d)
    want = scipy_run(model, S0)
    got = jax_run(model, S0, substeps=40)
    err = np.max(np.abs(got - want[:, :5]), axis=0)
    assert np.all(err < 1e-11), err
    assert np.max(np.abs(want[:, 5])) < 1e-9  # the constraint held in the reference
    # the torques moved the robot, and the offset matters at this tolerance: the d = 0 model
    # misses the d != 0 solution by far more than 1e-9
    assert np.ptp(want[:, 0]) > 0.5 and np.ptp(want[:, 2]) > 0.5
    if d != 0.0:
        miss = jax_run(dataclasses.replace(model, d=0.0), S0, substeps=40) - want[:, :5]
        assert np.max(np.abs(miss)) > 1e-3


def test_rk4_order_four_against_the_lagrangian():
    model = TorqueDrive()
    want = scipy_run(model, S0)[:, :5]
    errs = [np.max(np.abs(jax_run(model, S0, sub) - want)) for sub in (2, 4, 8)]
    slope = np.polyfit(np.log([PERIOD / s for s in (2, 4, 8)]), np.log(errs), 1)[0]
    assert 3.6 <= slope <= 4.4, (slope, errs)


def test_input_matrix_inverse_limits_and_parameter_error():
    """B of (3.15) at d = 0 is docs/equations.md §2(c)'s [[0.144, 0.144], [0.634, -0.634]];
    torques_for is its inverse; each wheel saturates on its own; eta moves m and I as chapter 3.2
    says."""
    m0 = dataclasses.replace(TorqueDrive(), d=0.0)
    b = np.array([m0.input_accel(1.0, 0.0), m0.input_accel(0.0, 1.0)]).T
    np.testing.assert_allclose(b, [[0.1444, 0.1444], [0.6344, -0.6344]], atol=1e-4)
    m = TorqueDrive()
    np.testing.assert_allclose(m.input_accel(*m.torques_for(1.3, -0.7)), (1.3, -0.7), rtol=1e-14)
    assert m.saturate(55.0, -41.0) == (40.0, -40.0)
    assert m.saturate(12.0, -3.0) == (12.0, -3.0)
    p = m.perturbed(Uncertainty(eta=1.0))
    assert (p.m, p.I) == pytest.approx((69.263 + 7.0, 4.729 + 0.5))
