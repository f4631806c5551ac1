"""Chapter 3.1: the offset-point law (3.5) against its closed-form error, the iPID (3.10) on a
synthetic ultra-local plant against Theorem 3.1, and the mfc_ipid closed loop against an
independent NumPy loop (tests/numpy_mfc_reference.py), vmap and fault detection."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from numpy_mfc_reference import figure8, mfc_ipid_loop

from nwmr_jax.controllers.ipid import IPIDGains, f_hat, ipid_init, ipid_step
from nwmr_jax.controllers.kinematic import VelocityLimits
from nwmr_jax.controllers.offset_point import OffsetPointGains
from nwmr_jax.disturbances import DisturbanceWindow, Uncertainty
from nwmr_jax.faults import FaultWindow
from nwmr_jax.metrics import MetricParams
from nwmr_jax.references import Figure8
from nwmr_jax.schemes.ch3_1 import MFCIPIDGains
from nwmr_jax.sim import InitialCondition, Scenario, SimSpec, make_rollout

# --- (3.5) on the kinematic plant: e1' = -K e1 ------------------------------------------


def _offset_errors(dt: float, horizon: float = 3.0):
    g = OffsetPointGains()
    p = Scenario(
        reference=Figure8(),
        gains=g,
        limits=VelocityLimits(v_max=100.0, w_max=100.0),  # no clipping: the law as written
        initial=InitialCondition(dx=0.3, dy=-0.2, dtheta=0.4),
    )
    n = round(horizon / dt)
    _, sig = jax.jit(make_rollout(SimSpec("offset_point", dt, n), record=True))(p)
    t, x, y, th = (np.asarray(sig[k]) for k in ("t", "x", "y", "theta"))
    e1 = []
    for tk, xk, yk, thk in zip(t, x, y, th, strict=True):
        r = figure8(2.0, 0.25, tk)
        cd, sd = r["dx"] / r["v"], r["dy"] / r["v"]
        e1.append(
            (
                r["x"] + g.dl * cd - xk - g.dl * math.cos(thk),
                r["y"] + g.dl * sd - yk - g.dl * math.sin(thk),
            )
        )
    e1 = np.array(e1)
    closed = e1[0] * np.exp(-np.array([g.k31, g.k32]) * t[:, None])
    return np.abs(e1 - closed).max(), np.abs(e1[0]).max()


def test_offset_point_law_inverts_the_point_kinematics():
    """Under zero-order hold the law is exact at the samples only, so e1 follows
    e1(0) exp(-k t) to first order in dt: the largest deviation halves with dt (ratio 2 within
    10 %), and at dt = 5 ms it is below 1 % of |e1(0)| (measured: 0.14 %; ratio 2.02)."""
    (d1, e0), (d2, _) = _offset_errors(0.01), _offset_errors(0.005)
    assert e0 > 0.2  # a real initial error (0.25 m)
    assert 1.8 < d1 / d2 < 2.2
    assert d2 < 0.01 * e0


# --- iPID (3.10) on a synthetic ultra-local plant theta' = F + alpha u ------------------


def _ipid_run(g: IPIDGains, dt: float, n: int, F, b=(0.3, -0.2), th0=(1.0, -0.5)):
    """theta_d = b t, theta(0) = th0; the plant integrated exactly under zero-order hold.
    F(t) -> (F_v, F_w). Returns t, e (n x 2), F_hat (n x 2), F (n x 2), the integrals."""

    def body(c, k):
        s, th = c
        t = k * dt
        ref = (b[0] * t, b[1] * t, b[0] + 0.0 * t, b[1] + 0.0 * t)
        s1, (u1, u2) = ipid_step(g, s, ref, th[0], th[1], dt)
        Fv, Fw = F(t)
        # exact for a held u and an F that is constant over the period (held at its t_k value)
        th1 = (th[0] + dt * (Fv + g.alpha_v * u1), th[1] + dt * (Fw + g.alpha_w * u2))
        out = (t, ref[0] - th[0], ref[1] - th[1], *f_hat(s), Fv, Fw, s.i_v, s.i_w)
        return (s1, th1), out

    s0 = ipid_init(g, jnp.asarray(th0[0]), jnp.asarray(th0[1]))
    th = (jnp.asarray(th0[0]), jnp.asarray(th0[1]))
    _, o = jax.lax.scan(body, (s0, th), jnp.arange(n))
    o = [np.asarray(a) for a in o]
    return o[0], np.stack(o[1:3], 1), np.stack(o[3:5], 1), np.stack(o[5:7], 1), np.stack(o[7:], 1)


def _closed_form(g: IPIDGains, t, t0, E0, e0, ch):
    """Theorem 3.1 with F_hat = F: (1 + K_D) E'' + K_P E' + K_I E = 0, e = E', from
    (E0, e0) at t0, by the matrix exponential (and, for K_D = 0, the critically damped form)."""
    kp, ki, kd = (g.kp_v, g.ki_v, g.kd_v) if ch == 0 else (g.kp_w, g.ki_w, g.kd_w)
    A = np.array([[0.0, 1.0], [-ki / (1 + kd), -kp / (1 + kd)]])
    step = scipy.linalg.expm(A * (t[1] - t[0]))  # t is uniform: propagate the exact flow
    x, e = np.array([E0, e0]), np.empty(len(t))
    for k in range(len(t)):
        e[k] = x[1]
        x = step @ x
    if kd == 0.0 and kp**2 == 4 * ki:
        wc, tau = kp / 2, t - t0
        crit = (e0 - wc * (e0 + wc * E0) * tau) * np.exp(-wc * tau)
        np.testing.assert_allclose(e, crit, rtol=0, atol=1e-12)
    return e


@pytest.mark.parametrize("kd", [0.0, 0.5])
def test_ipid_follows_theorem_3_1_for_constant_F(kd):
    """Constant F: the algebraic estimator gives F_hat = F exactly from its first window on
    (1e-9), and from there the error is the closed-form second-order response to first order
    in dt (the discrete loop is forward Euler of that ODE): the deviation halves with dt
    (ratio 2 within 10 %) and is below 1.5 % of the error at the first window's end at
    dt = 1 ms."""
    Fc = (1.7, -3.0)
    g = IPIDGains(kd_v=kd, kd_w=kd)
    dev = []
    for dt in (1e-3, 5e-4):
        n = round(1.0 / dt)
        t, e, Fh, F, E = _ipid_run(g, dt, n, lambda t: (Fc[0] + 0.0 * t, Fc[1] + 0.0 * t))
        k0 = round(g.window / dt) + 1  # the first step that uses a finished window
        np.testing.assert_allclose(Fh[k0:], F[k0:], rtol=0, atol=1e-9)
        assert np.all(Fh[:k0] == 0.0)
        worst = 0.0
        for ch in (0, 1):
            want = _closed_form(g, t[k0:], t[k0], E[k0, ch], e[k0, ch], ch)
            worst = max(worst, np.abs(e[k0:, ch] - want).max() / np.abs(e[k0, ch]))
        dev.append(worst)
    assert 1.8 < dev[0] / dev[1] < 2.2
    assert dev[0] < 0.015


def test_ipid_bounded_F_error_gives_bounded_tracking_error():
    """F(t) = F0 + a sin(nu t): the estimator lags, F_tilde = F_hat - F stays bounded, and
    e = h * F_tilde with h(t) = (1 - wc t) exp(-wc t), int |h| = 2 / (e wc) (Theorem 3.1's
    ultimate bound for K_P = 2 wc, K_I = wc^2). After the transient (t >= 1 s), |e| stays within
    that bound (+2 % for the discretisation); and e is the response of the error ODE
    E'' + K_P E' + K_I E = F_tilde to the measured F_tilde (scipy lsim, zero-order hold) within
    3 % of max |e| (the loop is forward Euler of it, first order in dt)."""
    g = IPIDGains()
    dt, n = 1e-3, 3000
    nu = (5.0, 3.0)
    t, e, Fh, F, _ = _ipid_run(
        g, dt, n, lambda t: (1.0 + 2.0 * jnp.sin(nu[0] * t), -0.5 + 3.0 * jnp.sin(nu[1] * t))
    )
    wc = g.kp_v / 2
    late = t >= 1.0
    sys = scipy.signal.StateSpace([[0.0, 1.0], [-g.ki_v, -g.kp_v]], [[0.0], [1.0]], [[0.0, 1.0]], 0)
    for ch in (0, 1):
        f_tilde = Fh[:, ch] - F[:, ch]
        f_err = np.abs(f_tilde)[t >= g.window + dt].max()
        assert 0.05 < f_err < 1.0  # bounded and not zero: the estimator lags a moving F
        bound = 2.0 * f_err / (math.e * wc)
        worst = np.abs(e[late, ch]).max()
        assert worst <= 1.02 * bound
        _, want, _ = scipy.signal.lsim(sys, f_tilde, t, X0=[0.0, e[0, ch]], interp=False)
        assert np.abs(e[late, ch] - want[late]).max() < 0.03 * worst


# --- mfc_ipid closed loop against the NumPy loop ----------------------------------------

DT, N = 1e-3, 4000  # 4 s: the IFO's warm-up, the disturbance from 1 s, the fault from 1.5 s
FAULT = dict(t_on=1.5, v_b=0.25, v_freq=1.0, w_a=0.3)  # chapter 3.1's fault
DIST = dict(t_on=1.0, t_off=3.5, v_amp=3.0, v_freq=1.0, w_amp=2.0, w_freq=1.0, w_phase=np.pi / 2)
OFFSET = (0.4, -0.3, 0.3)  # large enough that omega_c clips and a motor saturates
SPEC = SimSpec("mfc_ipid", DT, N)


def mfc_scenario(**kw) -> Scenario:
    return Scenario(
        reference=Figure8(),
        gains=MFCIPIDGains(),
        uncertainty=Uncertainty(mass_rel=0.1, inertia_rel=0.1),
        initial=InitialCondition(dx=OFFSET[0], dy=OFFSET[1], dtheta=OFFSET[2]),
        metrics=MetricParams(t_settle=1.0, est_settle=1.0),
        faults=(FaultWindow(**FAULT),),
        disturbances=(DisturbanceWindow(**DIST),),
        **kw,
    )


@pytest.fixture(scope="module")
def recorded():
    return jax.jit(make_rollout(SPEC, record=True))


@pytest.fixture(scope="module")
def run(recorded):
    return recorded(mfc_scenario())


def test_mfc_ipid_matches_numpy_step_by_step(run):
    """float64: every recorded signal, estimates included, within 1e-9 of the NumPy loop."""
    _, sig = run
    want = mfc_ipid_loop(N, DT, OFFSET, 69.263 * 1.1, 4.729 * 1.1, faults=(FAULT,), dists=(DIST,))
    for name, values in want.items():
        np.testing.assert_allclose(np.asarray(sig[name]), values, rtol=0, atol=1e-9, err_msg=name)
    # the command was clipped at the start and the saturation acted: those branches ran
    assert np.abs(want["omega_c"]).max() == pytest.approx(2.5)
    u_right = 0.5 * (want["u1"] + want["u2"])
    assert np.abs(u_right).max() == pytest.approx(24.0)


def test_fault_estimate_reaches_the_true_fault(run):
    """The IFO's omega channel is decoupled (e2' = -l2 e2 + F'), then smoothed (tau_f): a
    fault step F0 at the onset is estimated as F0 (1 - (ta e^(-t/ta) - tf e^(-t/tf))/(ta - tf)),
    ta = 1/l2. The measured detection delay (|estimate| > 0.01) is within 3 ms of that cascade's
    crossing time for the true Delta_omega at the onset. The observer is fed the commanded
    velocities, so it sees Delta + (v_c - v): the compensation step it triggers excites the
    inner loop for about half a second (measured: 10 % overshoot). From 0.5 s after the onset,
    both estimates are within 5 % (RMS) and 10 % (max) of the largest true fault (measured:
    3.4 % and 7.9 % for Delta_v, 1.8 % and 4.4 % for Delta_omega, under the disturbance)."""
    m, sig = run
    t = np.asarray(sig["t"])
    obs = MFCIPIDGains().observer
    ta, tf = 1.0 / obs.l2, obs.tau_f
    k_on = np.searchsorted(t, FAULT["t_on"])
    f0 = float(np.asarray(sig["dw_true"])[k_on])
    s = np.linspace(0.0, 0.1, 100001)
    phi = 1.0 - (ta * np.exp(-s / ta) - tf * np.exp(-s / tf)) / (ta - tf)
    predicted = s[np.argmax(np.abs(f0) * phi > 0.01)]
    assert 0.003 < predicted < 0.05
    assert abs(float(m["dw_delay"]) - predicted) < 0.003
    assert float(m["dv_delay"]) < 0.05
    after = t >= FAULT["t_on"] + 0.5
    for n in ("dv", "dw"):
        hat, true = np.asarray(sig[f"{n}_hat"])[after], np.asarray(sig[f"{n}_true"])[after]
        scale = np.abs(true).max()
        assert scale > 0.05
        assert np.sqrt(np.mean((hat - true) ** 2)) < 0.05 * scale
        assert np.abs(hat - true).max() < 0.1 * scale


def test_vmap_over_two_draws_equals_two_single_runs(recorded):
    base = mfc_scenario()
    fault = dataclasses.replace(base.faults[0], w_a=jnp.array([0.3, 0.15]))
    init = dataclasses.replace(base.initial, dx=jnp.array([0.3, -0.1]))
    pb = dataclasses.replace(base, faults=(fault,), initial=init)
    axes = jax.tree.map(lambda a: 0 if jnp.ndim(a) == 1 else None, pb)
    mb, _ = jax.jit(jax.vmap(make_rollout(SPEC), in_axes=(axes,)))(pb)
    for i in range(2):
        pi = jax.tree.map(lambda a, i=i: a[i] if jnp.ndim(a) == 1 else a, pb)
        mi, _ = recorded(pi)
        for name in mi:
            np.testing.assert_allclose(
                np.asarray(mb[name])[i], np.asarray(mi[name]), rtol=1e-12, atol=1e-15, err_msg=name
            )
    assert float(mb["dw_est_rms"][0]) != float(mb["dw_est_rms"][1])
