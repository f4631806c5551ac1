"""Extended HGO (3.16) on a synthetic (3.15) plant with known velocities and disturbance.

Truth: v = 0.5 + 0.2 sin 2t, omega = 0.4 cos t, theta = 0.3 + 0.4 sin t, and (x, y) from
SciPy's solve_ivp (rtol 1e-12); D = (0.8, -0.5), so the known input term handed to the
observer is b = (v' - D_v, omega' - D_omega).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nwmr_jax.observers import higo

DT, N = 1e-3, 1500
D = (0.8, -0.5)


def _truth():
    t = np.arange(N) * DT
    v = 0.5 + 0.2 * np.sin(2 * t)
    w = 0.4 * np.cos(t)
    th = 0.3 + 0.4 * np.sin(t)

    def f(tt, s):
        vv, tht = 0.5 + 0.2 * np.sin(2 * tt), 0.3 + 0.4 * np.sin(tt)
        return [vv * np.cos(tht), vv * np.sin(tht)]

    sol = solve_ivp(f, (0, t[-1]), [1.0, -0.5], t_eval=t, rtol=1e-12, atol=1e-12)
    b_v = 0.4 * np.cos(2 * t) - D[0]
    b_w = -0.4 * np.sin(t) - D[1]
    return t, sol.y[0], sol.y[1], th, v, w, b_v, b_w


@pytest.fixture(scope="module")
def run():
    t, x, y, th, v, w, b_v, b_w = _truth()
    p = higo.HiGOParams()

    def go(p, s0):
        def body(s, inp):
            xk, yk, thk, bv, bw = inp
            out = higo.estimate(p, s)
            return higo.step(p, s, higo.PoseMeas(xk, yk, thk), (bv, bw), DT), (s, out)

        return jax.lax.scan(body, s0, (x, y, th, b_v, b_w))[1]

    go = jax.jit(go)
    s0 = higo.init(p, higo.PoseMeas(x[0], y[0], th[0]))  # velocity guess 0: 100 % off
    plain = go(p, s0)
    offset = go(p, s0._replace(x_hat=s0.x_hat + 0.05))  # 5 cm pose error: peaking
    return (t, v, w), plain, offset, p


@pytest.mark.parametrize("name, i", [("v", 1), ("w", 2)])
def test_velocity_error_below_1_percent_after_100_ms(run, name, i):
    (t, *truth), (_, est), _, _ = run
    true = truth[i - 1]
    ok = t >= 0.1
    err = np.abs(np.asarray(est[name]) - true)[ok]
    assert np.all(err <= 0.01 * np.abs(true[ok])), (err / np.abs(true[ok])).max()


def test_estimates_never_peak_beyond_saturation(run):
    _, _, (state, est), p = run
    assert np.abs(np.asarray(state.v_hat)).max() > 1.5 * p.v_max  # the raw state peaks
    assert np.abs(np.asarray(state.Dv_hat)).max() > 2 * p.d_max
    assert np.abs(np.asarray(est["v"])).max() <= p.v_max
    assert np.abs(np.asarray(est["w"])).max() <= p.w_max
    assert np.abs(np.asarray(est["Dv"])).max() <= p.d_max
    assert np.abs(np.asarray(est["Dw"])).max() <= p.d_max


@pytest.mark.parametrize("name, d", [("Dv", D[0]), ("Dw", D[1])])
def test_constant_disturbance_estimate_converges(run, name, d):
    (t, *_), (_, est), (_, est_off), _ = run
    for e in (est, est_off):
        err = np.abs(np.asarray(e[name]) - d)
        assert err[t >= 0.5].max() < 0.01 * abs(d)


def test_vmap_over_gains_equals_loop():
    t, x, y, th, v, w, b_v, b_w = _truth()
    eps = jnp.array([0.01, 0.02, 0.04])
    p = higo.HiGOParams(eps=eps)
    s0 = higo.init(higo.HiGOParams(), higo.PoseMeas(x[0], y[0], th[0]))

    def go(p):
        def body(s, inp):
            return higo.step(p, s, higo.PoseMeas(*inp[:3]), inp[3:], DT), None

        return jax.lax.scan(body, s0, (x[:300], y[:300], th[:300], b_v[:300], b_w[:300]))[0]

    axes = higo.HiGOParams(*(None,) * 3, 0, *(None,) * 3)
    batched = jax.jit(jax.vmap(go, in_axes=(axes,)))(p)
    for i in range(3):
        single = jax.jit(go)(higo.HiGOParams(eps=float(eps[i])))
        for a, b in zip(batched, single, strict=True):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-12, atol=1e-12)
