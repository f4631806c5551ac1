"""Ultra-local model estimator (3.9): exact for a constant F under zero-order-held inputs.

Plant theta' = F + alpha u with u piecewise constant, so the samples are exactly
theta_k = theta_0 + k dt F + alpha dt sum_{j<k} u_j (computed here in NumPy).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax.observers import ultralocal as ul

DT, N = 1e-3, 400
F = (1.7, -0.6)


def _plant(p, offset=(3.0, -2.0)):
    rng = np.random.default_rng(0)
    u = rng.normal(size=(N, 2)) * 5.0
    alpha = np.array([p.alpha_v, p.alpha_w])
    rates = np.array(F) + alpha * u
    y = np.array(offset) + np.vstack([np.zeros(2), np.cumsum(rates * DT, axis=0)[:-1]])
    return y, u


def _run(init, step, p, y, u):
    s0 = init(p, ul.ChannelMeas(y[0, 0], y[0, 1]))

    def body(s, inp):
        s = step(p, s, ul.ChannelMeas(inp[0], inp[1]), (inp[2], inp[3]), DT)
        return s, ul.estimate(p, s)

    return jax.lax.scan(body, s0, (y[:, 0], y[:, 1], u[:, 0], u[:, 1]))[1]


run_algebraic = jax.jit(lambda p, y, u: _run(ul.init_algebraic, ul.step_algebraic, p, y, u))
run_difference = jax.jit(lambda p, y, u: _run(ul.init_difference, ul.step_difference, p, y, u))


@pytest.mark.parametrize("offset", [(3.0, -2.0), (-50.0, 10.0)])
def test_algebraic_window_exact_for_constant_F(offset):
    p = ul.UltraLocalParams()
    y, u = _plant(p, offset)
    est = run_algebraic(p, y, u)
    n = round(p.window / DT)  # the first estimate is out after the first window
    for name, f in (("Fv", F[0]), ("Fw", F[1])):
        e = np.asarray(est[name])
        assert np.all(e[:n] == 0.0)
        np.testing.assert_allclose(e[n:], f, rtol=0, atol=1e-6)


def test_algebraic_window_tends_to_the_continuous_kernel():
    """w_k -> -(6/T^3)(T - 2 s) dt as n grows (docs/equations.md §6's continuous estimator)."""
    for n in (20, 200, 2000):
        dt = 0.02 / n
        b = 12.0 / (dt * n * (n + 1.0) * (n + 2.0))
        k = np.arange(n + 1)
        w = b * (k - 0.5 * n)
        s = k * dt
        cont = (6.0 / 0.02**3) * (2.0 * s - 0.02) * dt
        assert np.abs(w - cont).max() / np.abs(cont).max() < 3.5 / n


def test_simple_difference_exact_for_constant_F_after_its_lpf():
    p = ul.UltraLocalParams()
    y, u = _plant(p)
    est = run_difference(p, y, u)
    t = np.arange(N) * DT
    for name, f in (("Fv", F[0]), ("Fw", F[1])):
        e = np.asarray(est[name])
        # the raw difference is exact from the second sample; the LPF (tau = 10 ms) settles
        np.testing.assert_allclose(e[t >= 0.25], f, rtol=0, atol=1e-6)
        g = 1.0 - np.exp(-DT / p.tau)
        np.testing.assert_allclose(e[5], f * (1 - (1 - g) ** 5), rtol=1e-9)


def test_vmap_over_gains_equals_loop():
    windows = jnp.array([0.01, 0.02, 0.05])
    alphas = jnp.array([0.2, 0.289, 0.5])
    y, u = _plant(ul.UltraLocalParams())
    axes = ul.UltraLocalParams(0, None, 0, None)
    batched = jax.jit(jax.vmap(run_algebraic, in_axes=(axes, None, None)))(
        ul.UltraLocalParams(alpha_v=alphas, window=windows), y, u
    )
    for i in range(3):
        p = ul.UltraLocalParams(alpha_v=float(alphas[i]), window=float(windows[i]))
        single = run_algebraic(p, y, u)
        for k in single:
            np.testing.assert_allclose(np.asarray(batched[k])[i], single[k], rtol=1e-12)
