"""The measurement model (sensors.py): noise statistics, encoder ticks, delay, determinism.

float64 (conftest). Statistical checks use fixed seeds and intervals at 1e-4 two-sided risk
each (|z| < 3.9 for means and correlations, chi-square quantiles for variances), so a correct
implementation passes with overwhelming probability and a wrong std, bias or stream fails.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

from nwmr_jax import config as cfgmod
from nwmr_jax import sensors
from nwmr_jax.robot import DCServo, PlantState
from nwmr_jax.sim import make_rollout

Z = 3.9  # two-sided 1e-4 normal quantile
DT = 1e-3
MODEL = DCServo()


def _run_measure(spec, p, states, truth=MODEL, model=MODEL):
    """Measure a sequence of plant states (arrays of length n) step by step."""
    s0 = PlantState(*(a[0] for a in states))

    def go(p, states):
        st, y0 = sensors.init(spec, p, truth, model, s0, DT)

        def body(st, ks):
            k, s = ks
            st, y = sensors.measure(spec, p, truth, model, st, PlantState(*s), k, DT)
            return st, tuple(y)

        n = states[0].shape[0]
        _, ys = jax.lax.scan(body, st, (jnp.arange(n, dtype=jnp.int32), tuple(states)))
        return ys

    return jax.jit(go)(p, tuple(jnp.asarray(a) for a in states))


def _constant(n, values=(1.0, -2.0, 0.3, 0.5, 0.2)):
    return tuple(np.full(n, v) for v in values)


NOISY = sensors.SensorParams(
    std_x=0.01, std_y=0.02, std_theta=0.005, std_v=0.03, std_w=0.04,
    bias_x=0.001, bias_y=-0.002, bias_theta=0.003, bias_v=-0.004, bias_w=0.005, seed=7,
)  # fmt: skip


@pytest.fixture(scope="module")
def noise_samples():
    n = 20000
    spec = sensors.spec_for(NOISY)
    states = _constant(n)
    ys = _run_measure(spec, NOISY, states)
    err = [np.asarray(y) - s for y, s in zip(ys, states, strict=True)]
    return n, err


def test_noise_mean_and_variance_within_sampling_intervals(noise_samples):
    n, err = noise_samples
    lo, hi = sps.chi2.ppf([5e-5, 1 - 5e-5], n - 1) / (n - 1)
    for c, (sd, b) in enumerate(zip(sensors.NOISE_KEYS, sensors.BIAS_KEYS, strict=True)):
        std, bias = getattr(NOISY, sd), getattr(NOISY, b)
        e = err[c]
        assert abs(e.mean() - bias) < Z * std / math.sqrt(n), (sd, e.mean(), bias)
        ratio = e.var(ddof=1) / std**2
        assert lo < ratio < hi, (sd, ratio, lo, hi)


def test_channels_and_steps_uncorrelated(noise_samples):
    n, err = noise_samples
    z = [(e - e.mean()) / e.std() for e in err]
    for i in range(5):
        assert abs(np.mean(z[i][1:] * z[i][:-1])) < Z / math.sqrt(n)  # white in time
        for j in range(i + 1, 5):
            assert abs(np.mean(z[i] * z[j])) < Z / math.sqrt(n), (i, j)


def test_streams_of_two_draws_uncorrelated_and_reproducible():
    n = 20000
    spec = sensors.spec_for(NOISY)
    states = _constant(n)
    a = _run_measure(spec, dataclasses.replace(NOISY, draw=3), states)
    b = _run_measure(spec, dataclasses.replace(NOISY, draw=4), states)
    a2 = _run_measure(spec, dataclasses.replace(NOISY, draw=3), states)
    for c in range(5):
        np.testing.assert_array_equal(np.asarray(a[c]), np.asarray(a2[c]))
        r = np.corrcoef(np.asarray(a[c]), np.asarray(b[c]))[0, 1]
        assert abs(r) < Z / math.sqrt(n), (c, r)
    # another seed is another stream
    c = _run_measure(spec, dataclasses.replace(NOISY, draw=3, seed=8), states)
    assert abs(np.corrcoef(np.asarray(a[0]), np.asarray(c[0]))[0, 1]) < Z / math.sqrt(n)


def test_a_channel_stream_does_not_depend_on_which_channels_are_on():
    """Channel c is element c of the step's normal vector: switching v noise off leaves x's."""
    n = 200
    states = _constant(n)
    only_x = sensors.SensorParams(std_x=0.01, seed=7)
    a = _run_measure(sensors.spec_for(only_x), only_x, states)
    b = _run_measure(sensors.spec_for(NOISY), dataclasses.replace(NOISY, bias_x=0.0), states)
    np.testing.assert_allclose(np.asarray(a[0]), np.asarray(b[0]), rtol=0, atol=1e-15)


def _numpy_encoder(v, w, ticks, r_true, h_true, r_nom, h_nom):
    """Tick arithmetic: count = floor(N phi_k / 2 pi) - floor(N phi_{k-1} / 2 pi), phi_k the
    wheel angle after k + 1 periods at the sampled speeds, turned back into (v, omega)."""
    out = []
    for sign in (1.0, -1.0):
        rate = (v + sign * h_true * w) / r_true
        phi = np.concatenate([[0.0], np.cumsum(rate * DT)])
        counts = np.diff(np.floor(phi * ticks / (2 * np.pi)))
        out.append(counts * 2 * np.pi / (ticks * DT))
    rr, rl = out
    return r_nom * (rr + rl) / 2, r_nom * (rr - rl) / (2 * h_nom)


def test_quantisation_equals_tick_arithmetic():
    n = 3000
    t = np.arange(n) * DT
    v = 0.6 + 0.5 * np.sin(3 * t)
    w = -0.8 + 1.5 * np.cos(2 * t)
    states = (np.zeros(n), np.zeros(n), np.zeros(n), v, w)
    p = sensors.SensorParams(ticks=2048.0)
    truth = dataclasses.replace(MODEL, r=0.102, h=0.295)  # the true wheels differ
    ys = _run_measure(sensors.spec_for(p), p, states, truth=truth)
    v_np, w_np = _numpy_encoder(v, w, 2048.0, 0.102, 0.295, MODEL.r, MODEL.h)
    # step 0 is measured twice (init and step 0) from the same fraction: both give count 0..
    np.testing.assert_allclose(np.asarray(ys[3]), v_np, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(ys[4]), w_np, rtol=0, atol=1e-9)
    # one tick of one wheel per period is the resolution: 2 pi r / (N dt) / 2 in v
    step = 2 * np.pi * MODEL.r / (2048.0 * DT) / 2
    assert np.all(np.abs(np.asarray(ys[3]) - v * MODEL.r / 0.102) <= 2 * step + 1e-9)
    # the pose is not touched
    np.testing.assert_array_equal(np.asarray(ys[0]), states[0])


@pytest.mark.parametrize("d", [1, 3, 5])
def test_delay_shifts_by_exactly_k_steps(d):
    n = 400
    t = np.arange(n) * DT
    states = (np.sin(t), np.cos(2 * t), t, 1 + t, -t)
    p0 = dataclasses.replace(NOISY, delay=0.0)
    spec = dataclasses.replace(sensors.spec_for(p0), delay_max=5)
    y0 = _run_measure(spec, p0, states)
    yd = _run_measure(spec, dataclasses.replace(p0, delay=float(d)), states)
    for c in range(5):
        a, b = np.asarray(y0[c]), np.asarray(yd[c])
        np.testing.assert_array_equal(b[d:], a[:-d])
        np.testing.assert_array_equal(b[:d], np.full(d, a[0]))


def _cfg(tmp_path, sensors_text="", horizon=0.5):
    text = f"""
scheme = "kanayama_pi_fo"
[sim]
horizon = {horizon}
[metrics]
t_settle = 0.1
[initial]
dx = 0.1
dy = -0.05
[[faults]]
t_on = 0.2
v_a = 0.2
{sensors_text}
"""
    path = tmp_path / "c.toml"
    path.write_text(text)
    return cfgmod.load(path)


def test_noise_free_scenario_has_no_random_number_work_and_reads_the_state(tmp_path):
    """No [sensors]: nothing compiled in; every part compiled in with zero numbers gives
    the same results bit for bit (the measurement is then the state exactly)."""
    base = _cfg(tmp_path)
    assert not base.spec.sensors.on
    zeros = _cfg(tmp_path, "[sensors]\nstd_x = 0.0\ndelay_max = 0\n")
    assert zeros.spec == base.spec
    hlo = jax.jit(make_rollout(base.spec)).lower(base.scenario).as_text()
    assert "threefry" not in hlo and "rng" not in hlo.lower()
    full = dataclasses.replace(
        base.spec, sensors=sensors.SensorSpec(("bias", "noise"), delay_max=3)
    )
    noisy_hlo = jax.jit(make_rollout(full)).lower(base.scenario).as_text()
    assert "threefry" in noisy_hlo  # the check above can fail
    m0, s0 = jax.jit(make_rollout(base.spec, record=True))(base.scenario)
    m1, s1 = jax.jit(make_rollout(full, record=True))(base.scenario)
    for k in m0:
        np.testing.assert_array_equal(np.asarray(m0[k]), np.asarray(m1[k]), err_msg=k)
    for k in s0:
        np.testing.assert_array_equal(np.asarray(s0[k]), np.asarray(s1[k]), err_msg=k)
    np.testing.assert_array_equal(np.asarray(s1["x_meas"]), np.asarray(s0["x"]))


def test_noise_reaches_the_controller_and_truth_stays_in_the_outputs(tmp_path):
    cfg = _cfg(tmp_path, "[sensors]\nstd_x = 0.02\nstd_theta = 0.01\n")
    roll = jax.jit(make_rollout(cfg.spec, record=True))
    m, sig = roll(cfg.scenario)
    base = _cfg(tmp_path)
    m0, sig0 = jax.jit(make_rollout(base.spec, record=True))(base.scenario)
    nx = np.asarray(sig["x_meas"]) - np.asarray(sig["x"])
    assert 0.015 < nx.std() < 0.025  # the measured column holds the noise
    # the tracking error is the truth's (x_e from x, not x_meas) ...
    assert not np.allclose(np.asarray(sig["x_meas"]), np.asarray(sig["x"]))
    # ... and the observer sees the noise: its estimate is rougher than without noise
    rough = np.std(np.diff(np.asarray(sig["dv_hat"])))
    assert rough > 10 * np.std(np.diff(np.asarray(sig0["dv_hat"])))
    # --seed changes the stream, same seed reproduces it
    m2, sig2 = roll(cfgmod.with_seed(cfg, 1).scenario)
    assert not np.array_equal(np.asarray(sig2["x_meas"]), np.asarray(sig["x_meas"]))
    m3, sig3 = roll(cfgmod.with_seed(cfg, 0).scenario)
    np.testing.assert_array_equal(np.asarray(sig3["x_meas"]), np.asarray(sig["x_meas"]))
