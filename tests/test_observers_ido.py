"""IDO (4.14)-(4.22) on a synthetic plant of the form (4.10), written here.

Per channel z1 is given in closed form (z1a = sin t, z1b = 0.5 cos 2t), z3 is chosen, and the
known input u = N tau + Q is whatever makes z1'' = u + z3, i.e. u = z1'' - z3. The observer
sees z1 at the samples and u held over each period.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax.observers import ido

DT = 1e-3


def _plant(t, z3a, z3b):
    z1a, z1b = np.sin(t), 0.5 * np.cos(2 * t)
    dda, ddb = -np.sin(t), -2.0 * np.cos(2 * t)
    return z1a, z1b, dda - z3a, ddb - z3b


def _observe(p, z1a, z1b, ua, ub):
    s0 = ido.init(p, ido.OutputMeas(z1a[0], z1b[0]), z2a=1.0, z2b=0.0)  # z2(0) = (1, 0)

    def body(s, inp):
        out = ido.estimate(p, s)
        return ido.step(p, s, ido.OutputMeas(inp[0], inp[1]), (inp[2], inp[3]), DT), out

    return jax.lax.scan(body, s0, (z1a, z1b, ua, ub))[1]


_jit_observe = jax.jit(_observe)


def observe(p, t, z3a, z3b):
    return _jit_observe(p, *_plant(t, z3a, z3b))


def _linear_error_gain(xi, w):
    s = 1j * w
    return abs(s * (s + 2 * xi) ** 2 / (s**3 + 4 * xi * s**2 + 4 * xi**2 * s + xi**3))


def test_poles_are_the_documented_ones():
    xi = 100.0
    poles = np.sort(np.roots([1, 4 * xi, 4 * xi**2, xi**3]).real)
    np.testing.assert_allclose(poles, [-2.618034 * xi, -xi, -0.381966 * xi], rtol=1e-6)


def test_constant_disturbance_converges():
    t = np.arange(1500) * DT
    z3a, z3b = 3.0 + 0 * t, -2.0 + 0 * t
    est = observe(ido.IDOParams(), t, z3a, z3b)
    for name, z3 in (("z3a", z3a), ("z3b", z3b)):
        err = np.abs(np.asarray(est[name]) - z3)
        assert err[:10].max() > 1.0  # it starts far off (z3_hat(0) = 0) ...
        # ... and converges to the O(dt) floor of the sampled observer (~1e-3 z2)
        assert err[t >= 0.5].max() < 5e-3 * np.abs(z3[0]), err[t >= 0.5].max()


@pytest.mark.parametrize("alpha1", [0.0, 50.0])
def test_sinusoid_error_within_the_bound_of_its_poles(alpha1):
    A, w = 5.0, 3.0
    t = np.arange(4000) * DT
    z3a, z3b = A * np.sin(w * t), 0 * t
    p = ido.IDOParams(alpha1=alpha1)
    est = observe(p, t, z3a, z3b)
    err = (np.asarray(est["z3a"]) - z3a)[t >= 1.0]
    bound = A * _linear_error_gain(p.xi, w)  # 0.60 at xi = 100, w = 3
    amp = np.abs(err).max()
    if alpha1 == 0.0:  # beta_hat stays 0: the linear observer, its error is the bound
        assert np.asarray(est["beta"]).max() == 0.0
        assert amp == pytest.approx(bound, rel=0.05), (amp, bound)
    else:  # the adaptive robust term may only help
        assert np.asarray(est["beta"]).max() > 0.0
        assert amp <= 1.05 * bound, (amp, bound)


def test_alarm_fires_within_200_ms_of_a_fault_and_never_before():
    t = np.arange(3000) * DT
    t_f = 1.5
    p = ido.IDOParams()  # threshold 10, hold 0.1 s
    z3a = 2.0 * np.sin(t) + np.where(t >= t_f, 12.0, 0.0)  # background well below threshold
    z3b = 1.5 * np.cos(t)
    alarm = np.asarray(observe(p, t, z3a, z3b)["alarm"])
    assert not alarm[t < t_f].any()
    first = t[alarm > 0][0]
    assert t_f < first <= t_f + 0.2, first
    assert alarm[t >= first + 0.01].all()  # it stays up while the fault lasts


def test_vmap_over_gains_equals_loop():
    t = np.arange(400) * DT
    z3a, z3b = 3.0 * np.sin(2 * t), 1.0 + 0 * t
    xis = jnp.array([60.0, 100.0, 150.0])
    axes = ido.IDOParams(0, *(None,) * 8)
    batched = jax.jit(jax.vmap(_observe, in_axes=(axes, None, None, None, None)))(
        ido.IDOParams(xi=xis), *_plant(t, z3a, z3b)
    )
    for i in range(3):
        single = observe(ido.IDOParams(xi=float(xis[i])), t, z3a, z3b)
        for k in single:
            np.testing.assert_allclose(
                np.asarray(batched[k])[i], np.asarray(single[k]), rtol=1e-11, atol=1e-12
            )
