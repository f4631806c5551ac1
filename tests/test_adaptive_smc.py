"""The adaptive SMC of docs/equations.md §7 on a synthetic (3.15) channel plant z2' = B tau + D(t).

With an oracle D_hat, the exact velocities and B_hat = B, the sliding variable obeys
delta' = -lambda delta - lambda_hat tanh(delta / phi) up to the zero-order hold: with
lambda_hat = 0 that is delta(0) e^{-lambda t} (the error of the sampled loop is O(dt),
measured here), with the adaptation on |delta| stays below that envelope. The gain itself:
projection bounds, leakage to lambda_min, dead zone, symmetry in delta."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax.controllers.adaptive_smc import (
    AdaptiveSMCGains,
    AdaptiveSMCState,
    adaptive_smc_init,
    adaptive_smc_step,
    gain_rate,
)
from nwmr_jax.robot import TorqueDrive

T_END = 2.0
Z0 = (1.2, -0.8)  # initial velocities; the command starts at (0.5, 0.3): delta(0) = (0.7, -1.1)


def command(t):
    """theta_c(t) and its derivative, in closed form."""
    th = (0.5 + 0.2 * jnp.sin(2 * t), 0.3 * jnp.cos(t))
    return th, (0.4 * jnp.cos(2 * t), -0.3 * jnp.sin(t))


def d_true(t):
    return 3.0 * jnp.sin(t) + 0.5, 2.0 * jnp.cos(t)


def d_integral(t0, t1):
    """The exact integral of D over [t0, t1] (the plant integrates the ZOH torque exactly)."""
    return (
        3.0 * (jnp.cos(t0) - jnp.cos(t1)) + 0.5 * (t1 - t0),
        2.0 * (jnp.sin(t1) - jnp.sin(t0)),
    )


def run(g: AdaptiveSMCGains, dt: float):
    """Sampled closed loop: delta_k and lambda_hat_k for k = 0 .. T/dt - 1."""
    model = TorqueDrive()
    n = round(T_END / dt)

    def body(carry, k):
        z, s = carry
        t = k * dt
        th, dth = command(t)
        delta = (z[0] - th[0], z[1] - th[1])
        s1, tau = adaptive_smc_step(g, s, model, dth, d_true(t), delta, dt)
        b = model.input_accel(*tau)
        di = d_integral(t, t + dt)
        z1 = (z[0] + dt * b[0] + di[0], z[1] + dt * b[1] + di[1])
        return (z1, s1), (jnp.stack(delta), jnp.stack(s))

    z0 = tuple(jnp.asarray(v) for v in Z0)
    ks = jnp.arange(n, dtype=jnp.float64)
    _, (delta, lam) = jax.jit(lambda: jax.lax.scan(body, (z0, adaptive_smc_init(g, 0.0)), ks))()
    return np.arange(n) * dt, np.asarray(delta), np.asarray(lam)


FIXED = AdaptiveSMCGains(gamma=0.0, lam_min=0.0)  # lambda_hat stays 0: delta' = -lambda delta


def test_sliding_variable_follows_the_exponential_to_first_order_in_dt():
    """lambda_hat = 0, oracle D_hat: |delta_k - delta_0 e^{-lambda t_k}| = O(dt): measured
    error ratio ~2 when dt halves, and below 0.05 |delta(0)| at dt = 1 ms."""
    errs = []
    for dt in (2e-3, 1e-3, 5e-4):
        t, delta, lam = run(FIXED, dt)
        assert np.all(lam == 0.0)
        want = np.outer(np.exp(-FIXED.lam * t), delta[0])
        errs.append(np.max(np.abs(delta - want)))
    ratios = errs[0] / errs[1], errs[1] / errs[2]
    assert all(1.8 < r < 2.2 for r in ratios), (errs, ratios)
    assert errs[1] < 0.05 * np.max(np.abs(delta[0])), errs


def test_adaptive_switching_stays_below_the_exponential_envelope():
    """Default gains (adaptation on): lambda_hat tanh(delta/phi) only adds decay, so |delta|
    stays under |delta_0| e^{-lambda t} (+ the O(dt) hold error measured above), well below
    it at 0.4-0.8 s, down to the hold's floor (< 1e-3) after 1 s; lambda_hat stays in
    [lambda_min, lambda_max]."""
    g = AdaptiveSMCGains()
    t, delta, lam = run(g, 1e-3)
    env = np.outer(np.exp(-g.lam * t), np.abs(delta[0]))
    assert np.all(np.abs(delta) <= env + 2e-3)
    mid = (t >= 0.4) & (t <= 0.8)
    assert np.all(np.abs(delta[mid]) < 0.1 * env[mid])
    assert np.all(np.abs(delta[t >= 1.0]) < 1e-3)
    assert np.all((lam >= g.lam_min) & (lam <= g.lam_max))
    assert lam.max() > g.lam_min + 0.1  # it did adapt


def _gain_sequence(g: AdaptiveSMCGains, deltas, dt=1e-3, start=None):
    model = TorqueDrive()
    s0 = adaptive_smc_init(g, 0.0) if start is None else AdaptiveSMCState(start, start)

    def body(s, d):
        s1, _ = adaptive_smc_step(g, s, model, (0.0, 0.0), (0.0, 0.0), (d, -d), dt)
        return s1, jnp.stack(s1)

    return np.asarray(jax.jit(lambda: jax.lax.scan(body, s0, jnp.asarray(deltas))[1])())


def test_gain_is_projected_and_leaks_to_lambda_min():
    g = AdaptiveSMCGains()
    dt = 1e-3
    rng = np.random.default_rng(3)
    big = rng.normal(0.0, 2.0, 3000)  # 3 s of large sliding variables of both signs
    lam = _gain_sequence(g, big, dt)
    assert np.all((lam >= g.lam_min) & (lam <= g.lam_max))
    assert lam[-1, 0] == g.lam_max and lam[-1, 1] == g.lam_max  # pushed onto the bound
    np.testing.assert_array_equal(lam[:, 0], lam[:, 1])  # symmetric in the sign of delta
    # delta = 0 afterwards: lambda_min + (lambda_max - lambda_min) (1 - sigma dt)^k
    k = np.arange(1, 5001)
    want = g.lam_min + (g.lam_max - g.lam_min) * (1.0 - g.sigma * dt) ** k
    for d in (0.0, 0.9 * g.dead_zone):  # inside the dead zone only the leakage acts
        lam0 = _gain_sequence(g, np.full(5000, d), dt, start=g.lam_max)
        np.testing.assert_allclose(lam0[:, 0], want, rtol=1e-12)
    # and at lambda_min with delta = 0 it stays exactly there
    assert np.all(_gain_sequence(g, np.zeros(100), dt) == g.lam_min)


@pytest.mark.parametrize("d", [0.006, 0.05, 0.4])
def test_growth_outside_the_dead_zone(d):
    """lambda_hat' = gamma |delta| (1 + 2/(pi e_lambda) arctan(|delta|/xi)) at lambda_min, the
    boost between 1 and 1 + 1/e_lambda; a larger e_lambda boosts less."""
    g = AdaptiveSMCGains()
    r = float(gain_rate(g, g.lam_min, d))
    assert g.gamma * d < r < g.gamma * d * (1.0 + 1.0 / g.e_lam)
    assert float(gain_rate(dataclasses.replace(g, e_lam=4.0), g.lam_min, d)) < r
    assert float(gain_rate(g, g.lam_min, -d)) == r
