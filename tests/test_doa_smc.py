"""Chapter 3.2's closed loops on the torque plant against the independent NumPy loop of
tests/numpy_doa_smc.py (float64, 1e-9), vmap against single runs, the config check that a
torque scheme needs the torque model, and `reproduce_ch3_2.run` at a 2 s horizon.

One compiled doa_smc rollout (the spec of reproduce's 2 s run: dt 1 ms, every 10th step
recorded) serves the NumPy comparison, the single runs of the vmap test and the direct
rollout the reproduced table is checked against; so the NumPy loop is compared at every 10th
step (all its internal states feed those samples)."""

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from numpy_doa_smc import closed_loop

from nwmr_jax import config
from nwmr_jax.disturbances import DisturbanceWindow, Uncertainty
from nwmr_jax.faults import FaultWindow
from nwmr_jax.references import Figure8
from nwmr_jax.robot import TorqueDrive
from nwmr_jax.schemes import SCHEMES
from nwmr_jax.sim import InitialCondition, Scenario, SimSpec, make_rollout

DT, N, EVERY = 1e-3, 2000, 10  # 2 s: every fault kind and the disturbance switch inside
FAULTS = (
    dict(t_on=0.3, t_off=0.9, v_a=0.45, w_a=0.45),  # chapter 3.2's constant loss
    dict(  # sinusoidal loss, and LoE / bias on the torques (2.27)
        t_on=0.9,
        t_off=1.4,
        v_b=0.45,
        v_freq=1.0,
        w_b=0.45,
        w_freq=1.0,
        w_phase=math.pi,
        alpha_1=0.7,
        du_2=-2.0,
    ),
    dict(t_on=1.4, v_a=0.45, v_c=-0.15, w_a=0.45, w_c=-0.15, mu_R=0.1),  # bias, wheel loss
)
DISTS = (dict(t_on=0.2, t_off=1.8, v_amp=3.0, v_freq=1.0, w_amp=2.0, w_freq=1.0, w_phase=1.5708),)
OFFSET = (0.3, -0.2, 0.25)
ETA = 0.6
NOMINAL = dict(m=69.263, I=4.729, r=0.1, h=0.3, d=0.1, tau_max=40.0)
TRUE = {**NOMINAL, "m": 69.263 + 7 * ETA, "I": 4.729 + 0.5 * ETA}


def scenario(scheme: str) -> Scenario:
    return Scenario(
        reference=Figure8(),
        model=TorqueDrive(),
        gains=SCHEMES[scheme].gains(),
        uncertainty=Uncertainty(eta=ETA),
        initial=InitialCondition(dx=OFFSET[0], dy=OFFSET[1], dtheta=OFFSET[2]),
        faults=tuple(FaultWindow(**f) for f in FAULTS),
        disturbances=tuple(DisturbanceWindow(**d) for d in DISTS),
    )


@pytest.fixture(scope="module")
def doa_recorded():
    return jax.jit(make_rollout(SimSpec("doa_smc", DT, N, record_every=EVERY), record=True))


def _compare(sig, scheme, every=EVERY):
    want = closed_loop(
        scheme,
        dict(amplitude=2.0, omega=0.25),
        N,
        DT,
        OFFSET,
        NOMINAL,
        TRUE,
        faults=FAULTS,
        dists=DISTS,
    )
    checked = 0
    for name, ref_values in want.items():
        if name not in sig:
            continue
        np.testing.assert_allclose(
            np.asarray(sig[name]), ref_values[::every], rtol=0, atol=1e-9, err_msg=name
        )
        checked += 1
    return want, checked


def test_doa_smc_matches_numpy_step_by_step(doa_recorded):
    """float64: every recorded signal (pose, velocities, torques, commands, errors, HiGO and FO
    estimates, the truths of the faults and of D) equals the NumPy loop within 1e-9 (at every
    10th step)."""
    m, sig = doa_recorded(scenario("doa_smc"))
    want, checked = _compare(sig, "doa_smc")
    assert checked == len(want) == 22
    assert not bool(m["diverged"])
    # the faults acted: the FO saw them, and the torque bias hit the truth of D_omega
    assert np.max(np.abs(want["dv_hat"][300:900])) > 0.02
    assert np.ptp(want["Dw_true"][900:1400]) > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["higo_smc", "b_smc"])
def test_baselines_match_numpy_step_by_step(scheme):
    _, sig = jax.jit(make_rollout(SimSpec(scheme, DT, N), record=True))(scenario(scheme))
    want, checked = _compare(sig, scheme, every=1)
    assert checked == (18 if scheme == "higo_smc" else 12)  # b_smc estimates nothing


def test_vmap_over_two_draws_equals_two_single_runs(doa_recorded):
    base = scenario("doa_smc")
    f0 = dataclasses.replace(base.faults[0], w_a=jnp.array([0.3, 0.45]))
    batch = dataclasses.replace(
        base,
        uncertainty=dataclasses.replace(base.uncertainty, eta=jnp.array([0.2, 0.9])),
        faults=(f0, *base.faults[1:]),
    )
    axes = jax.tree.map(lambda a: 0 if jnp.ndim(a) == 1 else None, batch)
    rollout = make_rollout(SimSpec("doa_smc", DT, N, record_every=EVERY), record=True)
    mb, sb = jax.jit(jax.vmap(rollout, in_axes=(axes,)))(batch)
    for i in range(2):
        one = jax.tree.map(lambda a, i=i: a[i] if jnp.ndim(a) == 1 else a, batch)
        m1, s1 = doa_recorded(one)
        for name in m1:
            np.testing.assert_allclose(
                np.asarray(mb[name])[i], np.asarray(m1[name]), rtol=1e-12, atol=1e-15, err_msg=name
            )
        # the batched and the single program round differently (other fusions); the high-gain
        # observer and the switching law amplify that to ~1e-11 in the torques
        for name in ("x", "y", "u1", "Dv_hat", "dw_hat"):
            np.testing.assert_allclose(
                np.asarray(sb[name])[i], np.asarray(s1[name]), rtol=1e-9, atol=1e-9, err_msg=name
            )
    assert float(mb["pos_iae"][0]) != float(mb["pos_iae"][1])


def test_torque_scheme_needs_the_torque_model():
    # without [model] a scheme gets the first model its plant accepts
    assert type(config.from_table({"scheme": "doa_smc"}).scenario.model).__name__ == "TorqueDrive"
    assert type(config.from_table({}).scenario.model).__name__ == "DCServo"
    table = {"scheme": "doa_smc", "model": {"kind": "dc_servo"}}
    with pytest.raises(config.ConfigError) as exc:
        config.from_table(table, "cfg.toml")
    assert str(exc.value) == (
        "cfg.toml: model.kind = 'dc_servo': scheme 'doa_smc' runs on the torque plant, "
        "which needs model.kind = 'torque'"
    )
    table["model"] = {"kind": "torque", "d": 0.0}
    assert config.from_table(table, "cfg.toml").scenario.model.d == 0.0
    with pytest.raises(config.ConfigError, match="model.kind = 'torque': scheme 'kanayama_pi'"):
        config.from_table({"scheme": "kanayama_pi", "model": {"kind": "torque"}}, "cfg.toml")


@pytest.fixture(scope="module")
def ch3_2_out(tmp_path_factory):
    from nwmr_jax.reproduce import ch3_2 as reproduce_ch3_2

    out = tmp_path_factory.mktemp("ch3_2") / "results"
    return out, reproduce_ch3_2.run(out, horizon=2.0)


def test_reproduce_ch3_2_writes_the_table_and_figures(ch3_2_out, doa_recorded):
    """2 s run: the files, the columns, the numbers of a direct rollout of configs/ch3_2.toml
    (doa_smc; the same values reach the table for every scheme through the same code), and
    the printed values of Tables 3.5-3.6 beside them."""
    out, written = ch3_2_out
    names = [
        "table3_5_3_6.csv",
        "fig3_11_tracking_errors.png",
        "fig3_12_torques.png",
        "fig3_13_velocities.png",
        "fig3_14_trajectories.png",
    ]
    assert [p.name for p in written] == names
    for name in names[1:]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))  # atomic writes left no temporaries
    df = pd.read_csv(out / "table3_5_3_6.csv")
    stats = ["MSE", "MAE", "RMSE", "IAE", "ISE"]
    assert list(df.columns[: 9 + 2 * len(stats)]) == [
        "reading",
        "config",
        "scheme",
        "scheme_id",
        "signal",
        "metric",
        "horizon_s",
        *stats,
        *(f"{s}_printed" for s in stats),
        "MSE_rank",
        "MSE_vs_doa",
    ]
    assert list(zip(df.reading, df.scheme, df.signal, strict=True)) == [
        (r, s, sig)
        for r in ("base", "far")
        for s in ("DOA-SMC", "B-SMC", "HiGO-SMC")
        for sig in ("direction", "euclidean")
    ]
    # orderings and ratios, recomputed by hand per reading and signal
    for (_, _), g in df.groupby(["reading", "signal"]):
        doa = g[g.scheme == "DOA-SMC"].iloc[0]
        for s in stats:
            for suffix in ("", "_printed"):
                col = f"{s}{suffix}"
                np.testing.assert_allclose(g[f"{s}_vs_doa{suffix}"], g[col] / doa[col])
                want = [1 + int((g[col] < v).sum()) for v in g[col]]
                assert g[f"{s}_rank{suffix}"].tolist() == want, (col, g[col].tolist())
    # the far reading starts 3x as far off, so its transient is larger
    far, base = df[df.reading == "far"], df[df.reading == "base"]
    assert (far.ISE.to_numpy() > base.ISE.to_numpy()).all()
    df = base
    assert (df.horizon_s == 2.0).all()
    cfg = config.load(Path(__file__).resolve().parents[1] / "configs" / "ch3_2.toml")
    assert cfg.spec == SimSpec("doa_smc", DT, 45000, record_every=EVERY)
    m, _ = doa_recorded(cfg.scenario)  # the 2 s spec: a direct rollout of the same scenario
    for _, row in df[df.scheme_id == "doa_smc"].iterrows():
        for s in stats:
            want = float(m[f"{row.metric}_{s.lower()}"])
            assert row[s] == pytest.approx(want, rel=1e-12), (row.signal, s)
    # the summary's text quotes the printed direction RMSE and IAE of DOA-SMC and B-SMC
    direction = df[df.signal == "direction"].set_index("scheme")
    assert direction.loc["DOA-SMC", ["RMSE_printed", "IAE_printed"]].tolist() == [0.2176, 1.7231]
    assert direction.loc["B-SMC", ["RMSE_printed", "IAE_printed"]].tolist() == [0.2216, 2.7377]
    # the schemes differ: the table is not one run copied three times
    assert df[df.signal == "direction"].IAE.nunique() == 3
