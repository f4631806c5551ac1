"""FO, IFO and ESO under jax.vmap over their gains equal the loop of single runs, and the FO
step equals a NumPy transcription of Chen's observer (2.35) with p, L of docs/equations.md §3."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from nwmr_jax.observers import eso, fo, ifo

DT, N = 1e-3, 600
T = np.arange(N) * DT


def _error_inputs():
    meas = fo.ErrorMeas(
        0.2 * np.cos(3 * T),
        0.1 * np.sin(2 * T),
        0.3 * np.sin(T + 0.4),
        0.5 + 0 * T,
        0.2 * np.cos(T),
    )
    u = (0.6 + 0.1 * np.sin(5 * T), 0.3 * np.cos(4 * T))
    return meas, u


def _scan(mod, p, meas, u, with_dt):
    s0 = mod.init(p, jax.tree.map(lambda a: a[0], meas))

    def body(s, inp):
        m, uk = inp
        est = mod.estimate(p, s, m, DT) if with_dt else mod.estimate(p, s)
        return mod.step(p, s, m, uk, DT), est

    return jax.lax.scan(body, s0, (meas, u))[1]


def _check_vmap(mod, p_batch, axes, singles, meas, u, with_dt=True):
    def go(p):
        return _scan(mod, p, meas, u, with_dt)

    batched = jax.jit(jax.vmap(go, in_axes=(axes,)))(p_batch)
    single = jax.jit(go)
    for i, p in enumerate(singles):
        ref = single(p)
        for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(ref), strict=True):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-12, atol=1e-14)


def _axes(cls, *batched):
    return cls(**{f.name: (0 if f.name in batched else None) for f in dataclasses.fields(cls)})


def test_fo_vmap_over_gains_equals_loop():
    meas, u = _error_inputs()
    l1, blend = [10.0, 20.0, 35.0], [0.0, 0.5, 1.0]
    p = fo.FOParams(l1=jnp.array(l1), init_blend=jnp.array(blend))
    singles = [fo.FOParams(l1=a, init_blend=b) for a, b in zip(l1, blend, strict=True)]
    _check_vmap(fo, p, _axes(fo.FOParams, "l1", "init_blend"), singles, meas, u)


def test_ifo_vmap_over_gains_equals_loop():
    meas, u = _error_inputs()
    tau_l, tau_f = [0.1, 0.3, 0.6], [0.01, 0.02, 0.05]
    p = ifo.IFOParams(tau_L=jnp.array(tau_l), tau_f=jnp.array(tau_f))
    singles = [ifo.IFOParams(tau_L=a, tau_f=b) for a, b in zip(tau_l, tau_f, strict=True)]
    _check_vmap(ifo, p, _axes(ifo.IFOParams, "tau_L", "tau_f"), singles, meas, u)


def test_eso_vmap_over_gains_equals_loop():
    meas = eso.VelocityMeas(0.5 + 0.1 * np.sin(3 * T), 0.2 * np.cos(2 * T))
    u = (2.0 * np.cos(5 * T), -1.0 + 0 * T)
    om, al = [50.0, 100.0, 200.0], [0.3, 0.5, 0.9]
    p = eso.ESOParams(omega_v=jnp.array(om), alpha=jnp.array(al))
    singles = [eso.ESOParams(omega_v=a, alpha=b) for a, b in zip(om, al, strict=True)]
    _check_vmap(eso, p, _axes(eso.ESOParams, "omega_v", "alpha"), singles, meas, u, False)


def test_fo_matches_numpy_chen_observer():
    """zeta' = -L g zeta - L (g p + f + g u), u = (v_d cos th_e - v, w_d - w), (2.34)-(2.35)."""
    meas, (v, w) = _error_inputs()
    l1, l2, c = 15.0, 25.0, 0.7
    got = _scan(fo, fo.FOParams(l1=l1, l2=l2, init_blend=c), meas, (v, w), True)
    L = np.array([[l1, 0, 0], [0, 0, l2]])
    x, y, th, vd, wd = meas
    zeta = -c * np.array([l1 * x[0], l2 * th[0]])
    for k in range(N):
        g = np.array([[1, -y[k]], [0, x[k]], [0, 1]])
        f = np.array([y[k] * wd[k], vd[k] * np.sin(th[k]) - x[k] * wd[k], 0.0])
        uk = np.array([vd[k] * np.cos(th[k]) - v[k], wd[k] - w[k]])
        p = np.array([l1 * x[k], l2 * th[k]])
        np.testing.assert_allclose([got[0][k], got[1][k]], zeta + p, rtol=1e-10, atol=1e-12)
        zeta = zeta + DT * (-L @ g @ zeta - L @ (g @ p + f + g @ uk))
