"""Fault detection under sensor noise: the FO's stationary estimate variance against the
discrete Lyapunov equation, the false-alarm probability against the Gaussian tail, and the
ROC accumulators against alarms recomputed one threshold at a time. float64 (conftest).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from scipy import linalg
from scipy import stats as sps

from nwmr_jax import config as cfgmod
from nwmr_jax import metrics, sensors
from nwmr_jax import stats as st
from nwmr_jax.observers import fo
from nwmr_jax.robot import DCServo, PlantState, tracking_error
from nwmr_jax.sim import make_rollout

DT = 1e-3
L1, L2 = 20.0, 25.0
V_D, W_D = 0.5, 0.4
SIG = sensors.SensorParams(std_x=2e-3, std_y=3e-3, std_theta=1e-3, seed=11)
N_DRAWS, N_STEPS = 4096, 2400
SAMPLES = tuple(range(600, N_STEPS, 300))  # 6 samples per draw, 0.3 s = 6 time constants apart


def _lyapunov_prediction():
    """Var of (zeta, F_hat) of the FO (2.35), Euler, linearised at z = 0, u = (v_d, w_d).

    To first order in the noise n = (n_x, n_y, n_theta) the measured error is z = -n, and
    (2.8) gives x_e' = w_d y_e + F_v, theta_e' = F_w, so with F_hat = zeta + (l1 x_e, l2 th_e)
    zeta_{k+1} = A zeta_k + B z_k, A = diag(1 - dt l1, 1 - dt l2),
    B = -dt [[l1^2, l1 w_d, 0], [0, 0, l2^2]]; P = A P A' + B S B' (S = diag(sigma^2)),
    Var F_hat = P + C S C' with C = [[l1, 0, 0], [0, 0, l2]] (zeta_k is independent of z_k).
    """
    a = np.diag([1 - DT * L1, 1 - DT * L2])
    b = -DT * np.array([[L1**2, L1 * W_D, 0.0], [0.0, 0.0, L2**2]])
    s = np.diag([SIG.std_x**2, SIG.std_y**2, SIG.std_theta**2])
    p = linalg.solve_discrete_lyapunov(a, b @ s @ b.T)
    c = np.array([[L1, 0.0, 0.0], [0.0, 0.0, L2]])
    return p, p + c @ s @ c.T


@pytest.fixture(scope="module")
def fo_run():
    """4096 draws of the FO fed the noisy measurement of a robot held on its reference, with
    the alarm accumulators armed at the last sample only (threshold grid in units of sigma)."""
    _, var_f = _lyapunov_prediction()
    sig_v = math.sqrt(var_f[0, 0])
    grid = tuple(float(k * sig_v) for k in (0.5, 1.0, 2.0, 3.0))
    det = metrics.DetectionSpec(("dv",), (grid,))
    t_last = (N_STEPS - 1) * DT
    dp = (metrics.DetectorParams(threshold=grid[1], t_start=t_last - 0.5 * DT),)
    params = fo.FOParams(l1=L1, l2=L2)
    model = DCServo()
    spec = sensors.spec_for(SIG)
    onset = jnp.inf

    def one(draw):
        p = dataclasses.replace(SIG, draw=draw)
        s = PlantState(*(jnp.zeros(()) for _ in range(3)), jnp.asarray(V_D), jnp.asarray(W_D))
        sst, y = sensors.init(spec, p, model, model, s, DT)

        def em(y):
            x_e, y_e, th_e = tracking_error(y.x, y.y, y.theta, 0.0, 0.0, 0.0)
            return fo.ErrorMeas(x_e, y_e, th_e, V_D, W_D)

        ost = fo.init(params, em(y))
        acc = metrics.detection_init(det, jnp.zeros(()))

        def body(c, k):
            sst, ost, acc = c
            sst, y = sensors.measure(spec, p, model, model, sst, s, k, DT)
            e = em(y)
            f_v, f_w = fo.estimate(params, ost, e)
            t = k * DT
            acc = {
                **acc,
                **metrics.detection_update(acc, det, dp, {"dv": f_v}, t, DT, onset, True),
            }
            out = (ost.zeta_v, ost.zeta_w, f_v, f_w)
            return (sst, fo.step(params, ost, e, (V_D, W_D), DT), acc), out

        (_, _, acc), out = jax.lax.scan(body, (sst, ost, acc), jnp.arange(N_STEPS))
        return tuple(o[jnp.asarray(SAMPLES)] for o in out), metrics.detection_finalize(
            acc, det, dp, onset
        )

    out, fin = jax.jit(jax.vmap(one))(jnp.arange(N_DRAWS))
    return [np.asarray(o) for o in out], {k: np.asarray(v) for k, v in fin.items()}, grid, sig_v


def test_fo_stationary_variance_equals_discrete_lyapunov(fo_run):
    (zv, zw, fv, fw), _, _, _ = fo_run
    p, var_f = _lyapunov_prediction()
    measured = {
        "zeta_v": (zv.var(), p[0, 0]),
        "zeta_w": (zw.var(), p[1, 1]),
        "F_v": (fv.var(), var_f[0, 0]),
        "F_w": (fw.var(), var_f[1, 1]),
    }
    for name, (got, want) in measured.items():
        assert abs(got / want - 1) < 0.05, (name, got, want)


def test_false_alarm_probability_equals_gaussian_tail(fo_run):
    """No hold, armed at one sample: p_fa(c) = P(|F_hat_v| > c) = 2 Q(c / sigma)."""
    _, fin, grid, sig_v = fo_run
    n = N_DRAWS
    for j, c in enumerate(grid):
        k = int(np.isfinite(fin[f"roc_dv_tb_{j:02d}"]).sum())
        lo, hi = st.wilson(k, n, 0.999)
        want = 2 * sps.norm.sf(c / sig_v)
        assert lo <= want <= hi, (c / sig_v, k / n, want, lo, hi)
    # the configured threshold (index 0) equals grid threshold 1 draw by draw
    np.testing.assert_array_equal(fin["det_dv_false_alarm"], np.isfinite(fin["roc_dv_tb_01"]))
    assert not fin["det_dv_detected"].any()  # no fault, no detection


# --- ROC over closed-loop draws -----------------------------------------------------------

N_ROC = 96
GRID_N = 8


def _roc_cfg(tmp_path, threshold=0.05, hold=0.01):
    text = f"""
scheme = "kanayama_pi_fo"
[sim]
horizon = 1.5
[metrics]
t_settle = 0.1
[[faults]]
t_on = 0.8
v_a = 0.3
[sensors]
std_x = 0.002
std_theta = 0.002
[detection]
[detection.dv]
threshold = {threshold}
hold = {hold}
window = 0.5
t_start = 0.3
roc_low = 0.01
roc_high = 0.5
roc_n = {GRID_N}
"""
    path = tmp_path / f"roc_{threshold}.toml"
    path.write_text(text)
    return cfgmod.load(path)


_BATCHES: dict = {}


def _batch(cfg):
    """N_ROC draws: noise stream = draw index, fault magnitude 0 (fault-free) for a third."""
    p = cfg.scenario
    draws = jnp.arange(N_ROC)
    mag = jnp.where(draws % 3 == 0, 0.0, 0.05 + 0.3 * (draws % 7) / 6.0)
    axes = jax.tree.map(lambda _: None, p)
    sens = dataclasses.replace(p.sensors, draw=draws)
    faults = (dataclasses.replace(p.faults[0], v_a=mag),)
    pb = dataclasses.replace(p, sensors=sens, faults=faults)
    axes = dataclasses.replace(
        axes,
        sensors=dataclasses.replace(axes.sensors, draw=0),
        faults=(dataclasses.replace(axes.faults[0], v_a=0),),
    )
    if cfg.spec not in _BATCHES:  # thresholds and holds are leaves: one compile for all
        rollout = make_rollout(cfg.spec)
        _BATCHES[cfg.spec] = jax.jit(jax.vmap(lambda q: rollout(q)[0], in_axes=(axes,)))
    m = _BATCHES[cfg.spec](pb)
    df = pd.DataFrame({k: np.asarray(v) for k, v in m.items()})
    df["scheme"] = "kanayama_pi_fo"
    df["v_a"] = np.asarray(mag)
    return df


@pytest.fixture(scope="module")
def roc_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("roc")
    cfg = _roc_cfg(tmp)
    return cfg, _batch(cfg), tmp


def test_roc_monotone_and_equal_to_single_threshold_runs(roc_run):
    cfg, df, tmp = roc_run
    grid = cfg.spec.detection.grids[0]
    assert not df["diverged"].any()
    assert (df.loc[df.v_a == 0, "det_onset"] == np.inf).all()
    assert np.isfinite(df.loc[df.v_a > 0, "det_onset"]).all()
    table = st.detection(df, {"kanayama_pi_fo": {"dv": grid}})
    # alarm times are monotone in the threshold, so p_fa and the any-alarm p_d are; p_d, which
    # leaves out the draws that alarmed before the onset, need not be
    assert np.all(np.diff(table["p_fa"]) <= 0) and np.all(np.diff(table["p_d_any"]) <= 0)
    assert np.all(table["p_d"] <= table["p_d_any"])
    assert table["p_d_any"].iloc[0] > table["p_d_any"].iloc[-1]  # the grid spans the range
    # at the smallest threshold every faulty draw alarms on noise before the onset: no detection
    assert table["p_d"].iloc[0] == 0.0 and table["p_d"].max() > 0.5
    for j in (1, 4, 6):
        one = _batch(_roc_cfg(tmp, threshold=grid[j]))
        fa = one["det_dv_false_alarm"].to_numpy()
        np.testing.assert_array_equal(fa, np.isfinite(df[f"roc_dv_tb_{j:02d}"]))
        np.testing.assert_array_equal(
            one["det_dv_t_alarm"], np.minimum(df[f"roc_dv_tb_{j:02d}"], df[f"roc_dv_ta_{j:02d}"])
        )
        row = table.iloc[j]
        fault = np.isfinite(one["det_onset"].to_numpy())
        det = one["det_dv_detected"].to_numpy()
        assert row.p_fa == pytest.approx(fa[~fault].mean(), abs=1e-12)  # fault-free draws
        assert row.p_fa_pooled == pytest.approx(fa.mean(), abs=1e-12)
        assert row.p_d == pytest.approx(det[fault].mean(), abs=1e-12)
        assert not (det[fault] * fa[fault]).any()  # a pre-onset alarm is no detection
        delays = one.loc[det > 0, "det_dv_delay"].to_numpy()
        if len(delays):
            assert row.delay_median == pytest.approx(np.median(delays), abs=1e-12)
            assert row.delay_p95 == pytest.approx(np.quantile(delays, 0.95), abs=1e-12)
            assert np.all(delays <= 0.5 + 1e-12)


def test_hold_delays_alarms_by_at_least_the_hold(roc_run):
    cfg, df, tmp = roc_run
    longer = _batch(_roc_cfg(tmp, hold=0.05))
    # a longer hold never alarms earlier, and alarms at least 0.04 s later where both alarm
    a, b = df["roc_dv_ta_03"].to_numpy(), longer["roc_dv_ta_03"].to_numpy()
    both = np.isfinite(a) & np.isfinite(b)
    assert both.any()
    assert np.all(b[both] >= a[both] + 0.04 - 1e-9)
    assert np.all(np.isfinite(a) | ~np.isfinite(b))


def test_operating_point_and_auc():
    table = pd.DataFrame(
        {
            "scheme": "s",
            "estimate": "dv",
            "threshold": [0.1, 0.2, 0.4],
            "p_fa": [0.5, 0.02, 0.005],
            "p_d": [1.0, 0.9, 0.6],
            "p_d_ci_low": 0.0,
            "p_d_ci_high": 1.0,
            "delay_median": [0.1, 0.2, 0.3],
            "delay_p95": [0.2, 0.3, 0.4],
        }
    )
    ops = st.operating_points(table, 0.01)
    assert ops.threshold.iloc[0] == 0.4 and ops.p_d.iloc[0] == 0.6
    # trapezoids through (0,0) (0.005,0.6) (0.02,0.9) (0.5,1) (1,1)
    want = 0.005 * 0.3 + 0.015 * 0.75 + 0.48 * 0.95 + 0.5 * 1.0
    assert ops.auc.iloc[0] == pytest.approx(want, abs=1e-12)
    assert math.isnan(st.operating_points(table, 0.001).threshold.iloc[0])
