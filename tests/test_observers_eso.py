"""fal-ESO (2.50)-(2.51): closed loop under (3.78) and a step-by-step NumPy reference.

configs/ch2_eso.toml: circle, PI-surface SMC (3.54) + ESO inner loop, IFO-compensated
Kanayama outer loop, D_v = 6 sin(5t + pi/2), D_omega = 5 cos(4t + pi), 10 s.
"""

from pathlib import Path

import jax
import numpy as np
import pytest

from nwmr_jax import config as cfgmod
from nwmr_jax.sim import make_rollout

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
SETTLED = 2.0


@pytest.fixture(scope="module")
def eso_run():
    cfg = cfgmod.load(CONFIGS / "ch2_eso.toml")
    m, sig = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
    return cfg, {k: float(v) for k, v in m.items()}, {k: np.asarray(v) for k, v in sig.items()}


@pytest.mark.parametrize("name, amp", [("Dv", 6.0), ("Dw", 5.0)])
def test_disturbance_estimate_within_15_percent(eso_run, name, amp):
    _, _, sig = eso_run
    t = sig["t"]
    ok = t >= SETTLED
    err = np.abs(sig[f"{name}_hat"] - sig[f"{name}_true"])[ok]
    assert np.abs(sig[f"{name}_true"][ok]).max() == pytest.approx(amp, rel=1e-3)
    assert err.max() <= 0.15 * amp, err.max()


@pytest.mark.parametrize("name", ["v", "w"])
def test_velocity_estimate_within_0p01(eso_run, name):
    _, _, sig = eso_run
    ok = sig["t"] >= SETTLED
    err = np.abs(sig[f"{name}_hat"] - sig[f"{name}_true"])[ok]
    assert err.max() <= 1e-2, err.max()


def _fal(e, alpha, delta):
    return e / delta ** (1 - alpha) if abs(e) <= delta else abs(e) ** alpha * np.sign(e)


def test_matches_numpy_eso_step_by_step(eso_run):
    """Feed the recorded applied inputs and measured velocities to a NumPy (2.50)."""
    cfg, _, sig = eso_run
    g = cfg.scenario.gains.eso
    k1, k2, k3, k4 = (float(k) for k in cfg.scenario.model.coefficients())
    dt = cfg.spec.dt
    s = g.delta ** (1 - g.alpha)
    r1v, r2v, r1w, r2w = 2 * g.omega_v * s, g.omega_v**2 * s, 2 * g.omega_w * s, g.omega_w**2 * s
    v, w, u1, u2 = sig["v"], sig["omega"], sig["u1"], sig["u2"]
    vh, wh, dvh, dwh = v[0], w[0], 0.0, 0.0
    n = 3000
    out = np.zeros((n, 4))
    for k in range(n):
        out[k] = vh, wh, dvh, dwh
        fv, fw = _fal(vh - v[k], g.alpha, g.delta), _fal(wh - w[k], g.alpha, g.delta)
        vh, wh, dvh, dwh = (
            vh + dt * (k1 * u1[k] + k2 * v[k] + dvh - r1v * fv),
            wh + dt * (k3 * u2[k] + k4 * w[k] + dwh - r1w * fw),
            dvh - dt * r2v * fv,
            dwh - dt * r2w * fw,
        )
    got = np.stack([sig["v_hat"], sig["w_hat"], sig["Dv_hat"], sig["Dw_hat"]], 1)[:n]
    np.testing.assert_allclose(got, out, rtol=0, atol=1e-9)
