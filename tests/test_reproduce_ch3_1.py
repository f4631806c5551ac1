"""`reproduce_ch3_1.run` (section 3.1.3) writes its table and figures; the table equals the
metrics of an independent metrics-only rollout. Short horizon (8.2 s, just past case 2's
fault onset at 8 s): this checks the target and its files; the schemes' numerics are checked
in tests/test_mfc.py."""

import dataclasses

import jax
import pandas as pd
import pytest

from nwmr_jax import config
from nwmr_jax.reproduce.ch3_1 import SCHEMES, STEMS, has_fault, run
from nwmr_jax.shipped import config_dir
from nwmr_jax.sim import make_rollout

H = 8.2


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch3_1") / "results"
    written = run(out, H)
    assert sorted(p.name for p in written) == sorted(p.name for p in out.iterdir())
    return out


def test_writes_table_and_figures(out):
    for name in (
        "fig3_4_case1_errors.png",
        "fig3_5_case1_paths.png",
        "fig3_6_case2_errors.png",
        "fig3_8_fault_estimates.png",
        "fig3_9_case2_paths.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))  # atomic writes left no temporaries
    df = pd.read_csv(out / "ch3_1_metrics.csv")
    assert list(df.scheme) == list(SCHEMES) * 2
    assert list(df.case) == ["case 1"] * 3 + ["case 2"] * 3
    assert not df.diverged.any()
    # delays only where there is a fault and an observer (case 2, mfc_ipid): detected within
    # the 0.2 s after the onset; empty for case 1 and for the observer-free schemes
    assert 0.0 < df.dv_delay_s[3] < 0.2 and 0.0 < df.dw_delay_s[3] < 0.2
    assert df.drop(index=3)[["dv_delay_s", "dw_delay_s"]].isna().all().all()


def test_case_structures_and_faults():
    """Both cases have the same pytree structure (one compilation per scheme); only case 2
    has a fault."""
    cfgs = [config.load(config_dir() / f"{s}.toml") for s in STEMS]
    trees = [jax.tree.structure(c.scenario) for c in cfgs]
    assert trees[0] == trees[1]
    assert [has_fault(c.scenario) for c in cfgs] == [False, True]


def test_table_equals_a_direct_rollout(out):
    """case 2 as mfc_ipid, built from the TOML by hand and run metrics-only."""
    cfg = config.load(config_dir() / "ch3_1_case2.toml")
    assert cfg.spec.scheme == "mfc_ipid"
    spec = dataclasses.replace(cfg.spec, n_steps=round(H / cfg.spec.dt))
    m, _ = jax.jit(make_rollout(spec))(cfg.scenario)
    row = pd.read_csv(out / "ch3_1_metrics.csv").iloc[3]
    assert row.scheme == "mfc_ipid" and row.case == "case 2"
    for sig in ("pos", "theta_e"):
        for k in ("mse", "mae", "rmse", "iae", "ise", "max"):
            assert row[f"{sig}_{k}"] == pytest.approx(float(m[f"{sig}_{k}"]), rel=1e-12)
    assert row.effort == pytest.approx(float(m["effort"]), rel=1e-12)
    for n in ("dv", "dw"):
        assert row[f"{n}_delay_s"] == pytest.approx(float(m[f"{n}_delay"]), rel=1e-12)
