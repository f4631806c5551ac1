"""Chapter 4's schemes: gismc / smc_ido / asmc against an independent NumPy loop
(tests/numpy_chapter4.py), and Theorem 4.2 on the chapter's scenario: the centre-of-mass error
never leaves the prescribed funnel, through slip (Stage II) and the velocity fault (Stage III)."""

import dataclasses

import jax
import numpy as np
import pytest
from numpy_chapter4 import run as numpy_run

from nwmr_jax import config
from nwmr_jax.controllers.ppc import PPCParams, funnel
from nwmr_jax.shipped import config_dir
from nwmr_jax.sim import make_rollout

T_CMP = 2.0  # the NumPy comparison: a short horizon with every stage switched on early


def _table(scheme: str, horizon: float, early: bool) -> dict:
    table = dict(config.read_toml(config_dir() / "ch4.toml"))
    table["scheme"] = scheme
    table["sim"] = {**table["sim"], "horizon": horizon, "record_every": 1}
    table["metrics"] = {"t_settle": 0.5 * horizon}
    if early:  # the slip from 0.5 s, the fault from 1.2 s
        table["faults"] = [{**table["faults"][0], "t_on": 1.2}]
        table["disturbances"] = [{**table["disturbances"][0], "t_on": 0.5}]
    return table


def _numpy_params(cfg, table):
    nominal = cfg.scenario.model
    truth = nominal.perturbed(cfg.scenario.uncertainty)
    f, d = table["faults"][0], table["disturbances"][0]
    fields = ("m", "I", "r", "h", "d", "tau_max")
    P = {k: float(getattr(truth, k)) for k in fields}
    P["nominal"] = {k: float(getattr(nominal, k)) for k in fields}
    P.update(fault_on=f["t_on"], eps_v=f["v_a"], eps_w=f["w_a"], dist_on=d["t_on"])
    keys = ("v_bias", "v_amp", "v_freq", "w_bias", "w_amp", "w_freq", "slip_beta", "slip_freq")
    P["dist"] = {k: float(d.get(k, 0.0)) for k in keys}
    return P


@pytest.mark.parametrize("scheme", ["gismc", "smc_ido", "asmc"])
def test_matches_numpy_loop(scheme):
    table = _table(scheme, T_CMP, early=True)
    cfg = config.from_table(table)
    _, sig = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
    p = cfg.scenario
    r0 = table["initial"]
    x0 = (r0["dx"], r0["dy"], r0["dtheta"], 0.0, 0.0)  # figure-eight starts at the origin
    from numpy_chapter4 import figure8

    ref0 = figure8(2.0, 0.25, 0.0)
    x0 = (ref0["x"] + x0[0], ref0["y"] + x0[1], ref0["th"] + x0[2], 0.0, 0.0)
    g = p.gains
    if scheme == "gismc":
        k = {f.name: float(getattr(g.gismc, f.name)) for f in dataclasses.fields(g.gismc)}
        pp = {f.name: float(getattr(g.ppc, f.name)) for f in dataclasses.fields(g.ppc)}
    elif scheme == "smc_ido":
        k = {f.name: float(getattr(g.ismc, f.name)) for f in dataclasses.fields(g.ismc)}
        k["lam_p"], pp = 1.0, None
    else:
        k = {"kappa0": float(g.kappa0), "kappa1": 0.0, "kappa2": float(g.smc.lam),
             "lam_p": 1.0, "phi": float(g.smc.phi)}  # fmt: skip
        pp = None
    ido = (
        None
        if scheme == "asmc"
        else {f.name: float(getattr(g.ido, f.name)) for f in dataclasses.fields(g.ido)}
    )
    adapt = (
        {f.name: float(getattr(g.smc, f.name)) for f in dataclasses.fields(g.smc)}
        if scheme == "asmc"
        else None
    )
    ref = numpy_run(scheme, _numpy_params(cfg, table), {"amplitude": 2.0, "omega": 0.25}, x0,
                    T_CMP, cfg.spec.dt, pp, k, ido, adapt)  # fmt: skip
    pairs = (
        ("x", "x"),
        ("y", "y"),
        ("theta", "theta"),
        ("v", "v"),
        ("omega", "w"),
        ("u1", "u1"),
        ("u2", "u2"),
    )
    for a, b in pairs:
        # float64 over 2000 steps through the IDO's xi^3 = 1e6 gain: 1e-9 (m, rad, N m)
        np.testing.assert_allclose(np.asarray(sig[a]), ref[b], rtol=0, atol=1e-9, err_msg=a)


@pytest.fixture(scope="module")
def stages():
    """30 s of the chapter's scenario: Stage I, slip from 15 s, the fault from 25 s."""
    table = _table("gismc", 30.0, early=False)
    table["sim"]["record_every"] = 10
    cfg = config.from_table(table)
    m, sig = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
    return cfg, m, {k: np.asarray(v) for k, v in sig.items()}


def test_centre_of_mass_error_stays_in_the_funnel(stages):
    """Theorem 4.2 / (4.29): -rho < e < rho on both CoM channels at every recorded step, and
    within rho_inf + 1 mm once the funnel has shrunk (t >= 10 s), through Stages II and III."""
    cfg, m, s = stages
    d = float(cfg.scenario.model.d)
    ec = np.stack([
        s["x"] + d * np.cos(s["theta"]) - s["x_ref"] - d * np.cos(s["theta_ref"]),
        s["y"] + d * np.sin(s["theta"]) - s["y_ref"] - d * np.sin(s["theta_ref"]),
    ])  # fmt: skip
    rho = np.asarray(funnel(PPCParams(), s["t"])[0])
    assert not bool(m["diverged"])
    assert np.all(np.abs(ec) < rho)
    late = s["t"] >= 10.0
    assert np.abs(ec[:, late]).max() < PPCParams().rho_inf + 1e-3


def test_offset_zero_is_rejected():
    with pytest.raises(
        config.ConfigError, match=r"model.d = 0.0: .*allowed: \[-1, 0\) or \(0, 1\]"
    ):
        config.from_table({"scheme": "gismc", "model": {"kind": "torque", "d": 0.0}}, "cfg.toml")
