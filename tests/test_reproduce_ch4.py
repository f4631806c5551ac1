"""`nwmr reproduce ch4` (section 4.3.2) writes Table 4.3 beside the printed values and its
figures; the table equals the metrics of independent metrics-only rollouts. Short horizon
(1 s): this checks the command and its files; the schemes are checked in test_chapter4.py."""

import dataclasses

import jax
import pandas as pd
import pytest

from nwmr_jax import config
from nwmr_jax.cli import main
from nwmr_jax.shipped import config_dir
from nwmr_jax.sim import make_rollout


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch4") / "results"
    assert main(["reproduce", "ch4", "--out", str(out), "--horizon", "1.0", "--x64"]) == 0
    return out


def test_writes_table_and_figures(out):
    for name in ("fig4_3_errors.png", "fig4_4_ido_gain.png", "fig4_5_ido_estimate.png",
                 "fig4_8_paths.png"):  # fmt: skip
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))
    df = pd.read_csv(out / "table4_3.csv")
    assert list(df.scheme) == ["GISMC", "GISMC", "ASMC", "ASMC", "SMC-IDO", "SMC-IDO"]
    assert list(df.point[:2]) == ["axle centre", "centre of mass"]
    # the printed Table 4.3, from the package data, beside both points
    assert list(df.IAE_printed[::2]) == [0.9752, 5.2156, 1.0986]
    assert list(df.IAE_rank_printed[::2]) == [1, 3, 2]
    assert df.funnel_excess_m.iloc[0] < 0  # inside the funnel
    assert not df.diverged.any()


def test_table_equals_a_direct_rollout(out):
    table = dict(config.read_toml(config_dir() / "ch4.toml"))
    table["scheme"] = "asmc"
    cfg = config.from_table(table)
    m, _ = jax.jit(make_rollout(dataclasses.replace(cfg.spec, n_steps=1000)))(cfg.scenario)
    df = pd.read_csv(out / "table4_3.csv").set_index(["key", "point"])
    for point, prefix in (("axle centre", "pos"), ("centre of mass", "com")):
        row = df.loc[("asmc", point)]
        for col in ("MSE", "IAE", "ISE"):
            key = f"{prefix}_{col.lower()}"
            assert row[col] == pytest.approx(float(m[key]), rel=1e-12), (point, col)
