"""The recorded velocities the pose moves with (`v_real`, `omega_real`), the fault observers'
lumped truth, and the centre-of-mass metrics `com_*`, float64.

On every plant the recorded pose must integrate (v_real cos theta, v_real sin theta,
omega_real) by the trapezoid rule over the 1 ms samples to 1e-6 of the path length. Where
the realised velocity is continuous (velocity and torque plants) the trapezoid runs between
consecutive samples; a window switching on or off at a control instant makes v_real jump
there, so those few steps are checked apart. On the kinematic plant the velocity is held
over each step (zero-order hold) and jumps at every sample, so the trapezoid runs over the
held value (faults constant in time there, so it is exactly held).
"""

import jax
import numpy as np
import pytest
from numpy_reference import error_metrics

from nwmr_jax import config as cfgmod
from nwmr_jax.results import signals_frame
from nwmr_jax.sim import make_rollout

DT, HORIZON = 1e-3, 4.0
BASE = {
    "sim": {"dt": DT, "horizon": HORIZON, "record_every": 1},
    "reference": {"kind": "figure8", "amplitude": 2.0, "omega": 0.25},
    "initial": {"dx": 0.3, "dy": -0.2, "dtheta": 0.3},
    "metrics": {"t_settle": 1.0},
}
CASES = {
    # kinematic plant, faults constant in time: v_real is held over each step
    "kinematic": {
        "scheme": "kanayama",
        "faults": [{"t_on": 1.0, "t_off": 3.0, "v_a": 0.3, "v_c": 0.05, "w_a": 0.2}],
    },
    # velocity plant (DC servo), a sinusoidal loss and a bias; the FO estimates it
    "velocity": {
        "scheme": "kanayama_pi_fo",
        "faults": [
            {"t_on": 1.0, "t_off": 3.0, "v_b": 0.25, "v_freq": 1.0, "w_a": 0.3},
            {"t_on": 2.0, "v_c": -0.05},
        ],
    },
    # torque plant with d = 0.1: slip and its force from 1 s, a velocity fault from 2 s
    "torque": {
        "scheme": "gismc",
        "model": {"kind": "torque", "d": 0.1},
        "faults": [{"t_on": 2.0, "v_a": 0.3, "w_a": 0.3}],
        "disturbances": [
            {"t_on": 1.0, "slip_beta": 0.15, "slip_freq": 1.0, "v_bias": 0.07, "w_bias": 0.18}
        ],
    },
}


@pytest.fixture(scope="module")
def runs():
    out = {}
    for plant, extra in CASES.items():
        cfg = cfgmod.from_table({**BASE, **extra}, f"<{plant}>")
        m, sig = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
        out[plant] = (cfg, {k: float(v) for k, v in m.items()}, signals_frame(sig))
    return out


def _switches(cfg) -> set[int]:
    """Sample indices where a fault or disturbance window switches."""
    p = cfg.scenario
    ts = [w.t_on for w in (*p.faults, *p.disturbances)]
    ts += [w.t_off for w in (*p.faults, *p.disturbances)]
    return {round(float(t) / DT) for t in ts if np.isfinite(float(t))}


@pytest.mark.parametrize("plant", list(CASES))
def test_pose_integrates_the_realised_velocities(runs, plant):
    cfg, _, tr = runs[plant]
    assert len(tr) == round(HORIZON / DT)
    th = tr.theta.to_numpy()
    v, w = tr.v_real.to_numpy(), tr.omega_real.to_numpy()
    fx, fy = v * np.cos(th), v * np.sin(th)
    if plant == "kinematic":  # held over [t_k, t_k+1)
        gx = v[:-1] * (np.cos(th[:-1]) + np.cos(th[1:]))
        gy = v[:-1] * (np.sin(th[:-1]) + np.sin(th[1:]))
        gw = 2 * w[:-1]
    else:
        gx, gy, gw = fx[:-1] + fx[1:], fy[:-1] + fy[1:], w[:-1] + w[1:]
    res = np.stack(
        [
            np.diff(tr.x) - 0.5 * DT * gx,
            np.diff(tr.y) - 0.5 * DT * gy,
            np.diff(th) - 0.5 * DT * gw,
        ]
    )
    length = float(np.sum(np.hypot(np.diff(tr.x), np.diff(tr.y))))
    assert length > 1.0
    jumps = sorted(k - 1 for k in _switches(cfg) if 0 < k < len(tr)) if plant != "kinematic" else []
    smooth = np.ones(len(tr) - 1, bool)
    smooth[jumps] = False
    turned = float(np.sum(np.abs(np.diff(th))))
    # the pose's drift from the integral of the realised velocities, over the whole run
    # (float64; the trapezoid's own error is dt^2/12 |f''| per unit time)
    drift = np.abs(np.cumsum(np.where(smooth, res, 0.0), axis=1)).max(axis=1)
    assert drift[0] < 1e-6 * length and drift[1] < 1e-6 * length, (drift, length)
    assert drift[2] < 1e-6 * turned, (drift, turned)
    for k in jumps:  # a jump of v_real at t_k+1 costs the trapezoid at most dt/2 |jump|
        jv = abs(v[k + 1] - v[k]) + abs(v[k] - v[k - 1])  # the jump and one step's change
        jw = abs(w[k + 1] - w[k]) + abs(w[k] - w[k - 1])
        bound = 0.5 * DT * np.array([jv, jv, jw]) + 1e-9
        assert np.all(np.abs(res[:, k]) <= bound), k
    # the faults and slip make the realised velocity differ from the drive's (not vacuous)
    on = tr.t >= 1.0
    assert np.max(np.abs(tr.v[on] - tr.v_real[on])) > 0.02
    if plant != "kinematic":
        before = tr.t < 1.0
        np.testing.assert_allclose(tr.v_real[before], tr.v[before], rtol=0, atol=1e-12)


def test_kinematic_plant_logs_the_command_the_pose_moves_with(runs):
    """The logged drive velocity v there is the previous command; v_real is this step's
    command less the fault."""
    _, _, tr = runs["kinematic"]
    before = tr.t < 1.0
    np.testing.assert_allclose(tr.v_real[before], tr.v_c[before], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.v[before][1:], tr.v_c[before][:-1], rtol=0, atol=1e-12)
    during = (tr.t >= 1.0) & (tr.t < 3.0)
    np.testing.assert_allclose(tr.v_real[during], 0.7 * tr.v_c[during] - 0.05, rtol=0, atol=1e-12)


def test_fault_observer_estimates_the_lumped_fault(runs):
    """The FO fed the commands estimates v_c - v_real (the fault plus the PI loop's error), not
    the fault alone. Its heading channel decouples (docs/equations.md §3: e_2' = -l2 e_2 + F_2'), so
    in discrete time F_hat_k+1 = (1 - l2 dt) F_hat_k + l2 int_step F dt / dt with F the lumped
    omega_c - omega_real; the trapezoid of the recorded lumped truth predicts each step of the
    recorded estimate, the fault alone does not."""
    cfg, _, tr = runs["velocity"]
    np.testing.assert_allclose(tr.dv_lumped_true, tr.v_c - tr.v_real, rtol=0, atol=1e-12)
    a = 1.0 - float(cfg.scenario.gains.observer.l2) * DT
    hat, w = tr.dw_hat.to_numpy(), tr.omega_real.to_numpy()
    lumped = tr.dw_lumped_true.to_numpy()
    right = lumped[:-1] + w[:-1] - w[1:]  # omega_c,k - omega_real(t_k+1-), continuous here
    pred = a * hat[:-1] + (1.0 - a) * 0.5 * (lumped[:-1] + right)
    alone = a * hat[:-1] + (1.0 - a) * tr.dw_true.to_numpy()[:-1]
    keep = np.ones(len(hat) - 1, bool)  # omega_real jumps where a fault window switches
    keep[[k - 1 for k in _switches(cfg)]] = False
    err_lumped = np.abs(hat[1:] - pred)[keep].max()
    err_alone = np.abs(hat[1:] - alone)[keep].max()
    # float64; what is left is omega_d's change within a step, (1 - a) dt/2 |omega_d'|, and the
    # trapezoid's own error
    bound = 2 * (1.0 - a) * 0.5 * np.abs(np.diff(tr.omega_ref)).max() + 1e-9
    assert err_lumped < bound, (err_lumped, bound)
    assert err_alone > 100 * err_lumped, (err_alone, err_lumped)


def test_com_metrics_equal_a_recomputation_from_the_pose(runs):
    """com_* from the running accumulators equal the same sums over the recorded pose and
    heading: CoM (x + d cos theta, ...) minus the reference's point d ahead."""
    cfg, m, tr = runs["torque"]
    d = float(cfg.scenario.model.d)
    ex = tr.x + d * np.cos(tr.theta) - tr.x_ref - d * np.cos(tr.theta_ref)
    ey = tr.y + d * np.sin(tr.theta) - tr.y_ref - d * np.sin(tr.theta_ref)
    e = np.hypot(ex, ey).to_numpy()
    np.testing.assert_allclose(tr.com_x_e, ex, rtol=0, atol=1e-12)
    settled = tr.t.to_numpy() >= float(cfg.scenario.metrics.t_settle)
    for k, want in error_metrics(e, DT, HORIZON, settled).items():
        assert m[f"com_{k}"] == pytest.approx(want, rel=1e-10, abs=1e-14), k
    # the CoM and the axle centre are different points: the metrics differ
    assert abs(m["com_iae"] - m["pos_iae"]) > 1e-3
    # only the torque plant gets them
    assert "com_iae" not in runs["velocity"][1]
    # the metrics-only rollout (what a sweep that asks for com_* runs) gives the same com_*
    m_only, _ = jax.jit(make_rollout(cfg.spec))(cfg.scenario)
    for k in ("com_iae", "com_ise", "com_max"):
        assert float(m_only[k]) == pytest.approx(m[k], rel=1e-12), k
