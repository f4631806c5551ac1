"""Plant + RK4 against scipy's solve_ivp, the measured convergence order, the reference
derivatives against jax.jacfwd, and the k1..k4 of docs/equations.md §2."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_reference import dc_servo_k, velocity_plant_rhs
from scipy.integrate import solve_ivp

from nwmr_jax.disturbances import DisturbanceWindow
from nwmr_jax.faults import FaultWindow, windows_on
from nwmr_jax.references import REFERENCES, Circle, Figure8, Line, Sine, evaluate
from nwmr_jax.robot import PLANTS, DCServo, Pioneer, PlantState
from nwmr_jax.sim import rk4

PERIOD = 0.04  # control period of the open-loop tests: the input is held over it
N_PERIODS = 50  # 2 s
FAULTS = (
    dict(t_on=0.4, v_b=0.25, v_freq=1.0, w_a=0.3, mu_R=0.1),
    dict(t_on=0.8, t_off=1.6, alpha_1=0.7, du_2=0.3, v_c=0.01),
)
DISTS = (
    dict(t_on=0.2, v_amp=3.0, v_freq=5.0, v_phase=np.pi / 2, w_amp=2.0, w_freq=4.0, w_bias=0.1),
)
S0 = np.array([0.1, -0.2, 0.3, 0.2, -0.1])


def inputs():
    rng = np.random.default_rng(0)
    return rng.uniform(-20, 20, N_PERIODS), rng.uniform(-10, 10, N_PERIODS)


def jax_open_loop(substeps: int):
    """Open-loop plant under held random inputs, windows sampled at each period's start."""
    model = DCServo()
    faults = tuple(FaultWindow(**f) for f in FAULTS)
    dists = tuple(DisturbanceWindow(**d) for d in DISTS)
    plant = PLANTS["velocity"]
    u1s, u2s = inputs()

    def body(s, xs):
        k, u1, u2 = xs
        t = k * PERIOD

        on = (windows_on(faults, t), windows_on(dists, t))

        def f(tt, ss):
            return plant.derivative(model, faults, dists, tt, ss, u1, u2, on)

        s = rk4(f, t, s, PERIOD, substeps)
        return s, jnp.stack(list(s))

    s0 = PlantState(*(jnp.asarray(v) for v in S0))
    ks = jnp.arange(N_PERIODS, dtype=jnp.float64)
    _, traj = jax.jit(lambda: jax.lax.scan(body, s0, (ks, jnp.asarray(u1s), jnp.asarray(u2s))))()
    return np.asarray(traj)


@pytest.fixture(scope="module")
def scipy_reference():
    """solve_ivp (DOP853, rtol 1e-11) period by period; fault and disturbance switches lie on
    period boundaries, so every interval is smooth."""
    k = dc_servo_k(69.263, 4.729)
    u1s, u2s = inputs()
    s, out = S0.copy(), []
    for n in range(N_PERIODS):
        t0 = n * PERIOD
        sol = solve_ivp(
            lambda t, y, a=u1s[n], b=u2s[n], ts=t0: velocity_plant_rhs(
                y, t, a, b, k, FAULTS, DISTS, 0.3, ts
            ),
            (t0, t0 + PERIOD),
            s,
            method="DOP853",
            rtol=1e-11,
            atol=1e-13,
        )
        s = sol.y[:, -1]
        out.append(s)
    return np.array(out)


def test_rk4_plant_matches_solve_ivp(scipy_reference):
    """float64, h = 1 ms: max error below 1e-10 over 2 s with all fault kinds and disturbances."""
    traj = jax_open_loop(substeps=40)
    err = np.max(np.abs(traj - scipy_reference))
    assert err < 1e-10, err


def test_rk4_convergence_order_is_four(scipy_reference):
    hs, errs = [], []
    for sub in (1, 2, 4, 8):
        traj = jax_open_loop(substeps=sub)
        hs.append(PERIOD / sub)
        errs.append(np.max(np.abs(traj - scipy_reference)))
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 3.7 <= slope <= 4.3, (slope, errs)


def test_dc_servo_and_pioneer_coefficients_match_docs_equations():
    """Notes 2: k = (0.289, -5.78, 1.269, -7.61) (DC servo) and (3.840, -3.827, 3.986, -4.292)."""
    np.testing.assert_allclose(DCServo().coefficients(), (0.2888, -5.776, 1.269, -7.612), rtol=2e-3)
    np.testing.assert_allclose(Pioneer().coefficients(), (3.840, -3.827, 3.986, -4.292), rtol=1e-3)
    np.testing.assert_allclose(DCServo().coefficients(), dc_servo_k(69.263, 4.729), rtol=1e-14)


@pytest.mark.parametrize(
    "ref", [Circle(), Figure8(), Line(heading=0.7), Sine()], ids=list(REFERENCES)
)
def test_reference_derivatives_equal_jacfwd(ref):
    """Closed-form v, omega, dv, dw, x', y', x'', y'' equal jax.jacfwd of the pose (float64)."""
    ts = jnp.linspace(0.0, 30.0, 13)

    def pose(t):
        r = evaluate(ref, t)
        return jnp.stack([r.x, r.y, jnp.unwrap(jnp.stack([r.theta, r.theta]))[0]])

    for t in ts:
        r = evaluate(ref, t)
        d = jax.jacfwd(pose)(t)
        np.testing.assert_allclose(d[:2], [r.dx, r.dy], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d[2], r.w, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(jnp.hypot(r.dx, r.dy), r.v, rtol=1e-12)
        dd = jax.jacfwd(lambda tt: jnp.stack(evaluate(ref, tt)[7:9]))(t)
        np.testing.assert_allclose(dd, [r.ddx, r.ddy], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            jax.jacfwd(lambda tt: evaluate(ref, tt).v)(t), r.dv, rtol=1e-10, atol=1e-12
        )
        np.testing.assert_allclose(
            jax.jacfwd(lambda tt: evaluate(ref, tt).w)(t), r.dw, rtol=1e-10, atol=1e-12
        )
