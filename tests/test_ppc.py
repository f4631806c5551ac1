"""Prescribed performance (4.28)-(4.31) and the GISMC law (4.33)-(4.36) of controllers/ppc.py:
the transformation against its closed-form inverse (4.30), its derivatives against finite
differences along a path, and the law on a double integrator (the per-channel form of (4.10))
against Theorem 4.2: delta(0) = 0, the error never leaves the funnel, it ends inside rho_inf."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax.controllers import ppc

PP = ppc.PPCParams()
ASYM = ppc.PPCParams(s_u=0.6, s_d=1.4, rho0=1.5, rho_inf=0.01, c=0.7)


@pytest.mark.parametrize("p", [PP, ASYM], ids=["symmetric", "asymmetric"])
def test_transform_inverts_4_30(p):
    t = jnp.linspace(0.0, 6.0, 13)
    rho = ppc.funnel(p, t)[0]
    for frac in np.linspace(-0.99, 0.99, 23):
        e = jnp.where(frac < 0, frac * p.s_d, frac * p.s_u) * rho
        back = rho * ppc.H(p, ppc.transform(p, e, rho))
        np.testing.assert_allclose(np.asarray(back), np.asarray(e), rtol=1e-12, atol=1e-15)


def test_funnel_derivatives_and_limits():
    t = jnp.linspace(0.0, 10.0, 21)
    rho, d1, d2 = ppc.funnel(PP, t)
    f = lambda s: ppc.funnel(PP, s)[0]  # noqa: E731
    np.testing.assert_allclose(np.asarray(d1), np.asarray(jax.vmap(jax.grad(f))(t)), rtol=1e-12)
    np.testing.assert_allclose(
        np.asarray(d2), np.asarray(jax.vmap(jax.grad(jax.grad(f)))(t)), rtol=1e-12
    )
    assert float(rho[0]) == pytest.approx(2.0) and float(ppc.funnel(PP, 60.0)[0]) == pytest.approx(
        0.005, rel=1e-12
    )


@pytest.mark.parametrize("p", [PP, ASYM], ids=["symmetric", "asymmetric"])
def test_derivatives_along_a_path_match_finite_differences(p):
    """z*' and z*'' = r e'' + Phi against central differences of z*(e(t), t), float64."""

    def e_of(t):  # inside the funnel: 0.5 rho(t) sin(3 t) + 0.1 rho(t) (within both factors)
        rho = ppc.funnel(p, t)[0]
        return rho * (0.3 * jnp.sin(3.0 * t) + 0.1)

    de_of = jax.grad(e_of)
    dde_of = jax.grad(de_of)

    def z_of(t):
        return ppc.transform(p, e_of(t), ppc.funnel(p, t)[0])

    def dz_of(t):
        return ppc.transformed(p, t, e_of(t), de_of(t)).dz

    h = 1e-5
    for t in (0.05, 0.7, 2.0, 4.5):
        t = jnp.asarray(t)
        tr = ppc.transformed(p, t, e_of(t), de_of(t))
        fd1 = (z_of(t + h) - z_of(t - h)) / (2 * h)
        fd2 = (dz_of(t + h) - dz_of(t - h)) / (2 * h)
        assert float(tr.dz) == pytest.approx(float(fd1), rel=1e-8, abs=1e-9)
        assert float(tr.r * dde_of(t) + tr.phi) == pytest.approx(float(fd2), rel=1e-6, abs=1e-7)


def _double_integrator(z3_error, e0=(1.0, -0.6), T=8.0, dt=1e-3):
    """z1'' = u + z3 per channel (NumPy RK4, held u), z3 = 2 + 0.8 sin t; the law is given
    z3_hat = z3 + z3_error(t) and the reference z1_d = (sin t, cos 0.5 t)."""
    g = ppc.GISMCParams()
    step = jax.jit(lambda s, t, e, de: ppc.gismc_step(g, PP, s, t, e, de, dt))

    def ref(t):
        pos = np.array([np.sin(t), np.cos(0.5 * t)])
        vel = np.array([np.cos(t), -0.5 * np.sin(0.5 * t)])
        return pos, vel, np.array([-np.sin(t), -0.25 * np.cos(0.5 * t)])

    def z3(t):
        return 2.0 + 0.8 * np.sin(t)

    zd, dzd, _ = ref(0.0)
    z, dz = zd + np.array(e0), dzd.copy()
    s = ppc.gismc_init(g, PP, jnp.asarray(0.0), tuple(z - zd), tuple(dz - dzd))
    n = round(T / dt)
    es, deltas, rhos = [], [], []
    for k in range(n):
        t = k * dt
        zd, dzd, ddzd = ref(t)
        e, de = z - zd, dz - dzd
        s, acc, delta = step(s, jnp.asarray(t), tuple(e), tuple(de))
        u = ddzd + np.asarray(acc) - (z3(t) + z3_error(t))
        es.append(e)
        deltas.append(np.asarray(delta))
        rhos.append(float(ppc.funnel(PP, t)[0]))

        def f(tt, x, u=u):
            return np.concatenate([x[2:], u + z3(tt)])

        x = np.concatenate([z, dz])
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        z, dz = x[:2], x[2:]
    return np.array(es), np.array(deltas), np.array(rhos)


@pytest.fixture(scope="module")
def oracle():
    return _double_integrator(lambda t: 0.0)


def test_surface_starts_at_zero_and_stays_near_it(oracle):
    _, delta, _ = oracle
    assert np.abs(delta[0]).max() < 1e-12  # the global term removes the reaching phase
    # exact z3: delta' = -k2 delta - k1 tanh(delta/phi) from 0; only the hold (dt) moves it
    assert np.abs(delta).max() < 1e-2


@pytest.mark.parametrize("err", [0.0, 0.05], ids=["exact z3", "z3 error 0.05 sin 2t"])
def test_error_stays_in_the_funnel_and_ends_inside_rho_inf(err, oracle):
    es, _, rhos = oracle if err == 0.0 else _double_integrator(lambda t: err * np.sin(2 * t))
    assert np.all(np.abs(es) < rhos[:, None])  # (4.29) at every step, both channels
    assert np.abs(es[-500:]).max() < PP.rho_inf  # the last 0.5 s inside the steady funnel
