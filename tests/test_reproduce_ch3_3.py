"""`nwmr reproduce ch3_3` (section 3.3.3) writes its table and figures; the table equals the
metrics of independent metrics-only rollouts. Short horizon (1 s): this checks the command
and its files; the scheme's numerics are checked in tests/test_fuzzy.py."""

import dataclasses

import jax
import pandas as pd
import pytest

from nwmr_jax import config
from nwmr_jax.cli import main
from nwmr_jax.reproduce.ch3_3 import SCHEMES
from nwmr_jax.shipped import config_dir
from nwmr_jax.sim import make_rollout


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch3_3") / "results"
    assert main(["reproduce", "ch3_3", "--out", str(out), "--horizon", "1.0", "--x64"]) == 0
    return out


def test_writes_table_and_figures(out):
    for name in (
        "fig3_19_case1_errors.png",
        "fig3_22_case1_paths.png",
        "fig3_24_case2_errors.png",
        "fig3_26_case2_paths.png",
        "fig3_21_eso_disturbance.png",
        "fig3_23_ifo_faults.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))
    df = pd.read_csv(out / "ch3_3_metrics.csv")
    assert list(df.scheme) == list(SCHEMES) * 2
    assert list(df.case) == ["case 1"] * 3 + ["case 2"] * 3
    assert not df.diverged.any()


def test_table_equals_a_direct_rollout(out):
    """case 2 as kanayama_pi, built from the TOML by hand and run metrics-only."""
    table = dict(config.read_toml(config_dir() / "ch3_3_case2.toml"))
    table["scheme"] = "kanayama_pi"
    table.pop("gains", None)
    cfg = config.from_table(table)
    spec = dataclasses.replace(cfg.spec, n_steps=1000)
    m, _ = jax.jit(make_rollout(spec))(cfg.scenario)
    row = pd.read_csv(out / "ch3_3_metrics.csv").iloc[5]
    assert row.scheme == "kanayama_pi" and row.case == "case 2"
    for k in ("pos_rmse", "pos_iae", "theta_e_ise", "effort"):
        assert row[k] == pytest.approx(float(m[k]), rel=1e-12), k
