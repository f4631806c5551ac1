"""What the printed Tables 3.5-3.6 and 4.3 imply (`reproduce.printed`), against a hand
computation from the CSV read with the standard library, and the numbers quoted in issue 12
(peak error at least 3.22 m for DOA-SMC, 1.45 m for B-SMC, T = 45 s)."""

import csv
from importlib import resources

import pytest

from nwmr_jax import reproduce
from nwmr_jax.reproduce import printed as reproduce_printed
from nwmr_jax.reproduce.ch3_2 import printed_tables


def _rows():
    with resources.files("nwmr_jax").joinpath("data/dissertation_tables.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_implications_equal_a_hand_computation():
    imp = reproduce_printed.implications(printed_tables())
    rows = _rows()
    assert len(imp) == len(rows) == 9
    for r, (_, got) in zip(rows, imp.iterrows(), strict=True):
        mse, mae, rmse = float(r["MSE"]), float(r["MAE"]), float(r["RMSE"])
        iae, ise = float(r["IAE"]), float(r["ISE"])
        assert (got.scheme, got.signal) == (r["scheme"], r["signal"])
        # float64 arithmetic on the same 4-5 digit numbers: equal to rounding
        assert got.rmse2_over_mse == pytest.approx(rmse * rmse / mse, rel=1e-12)
        assert got.T_from_iae == pytest.approx(iae / mae, rel=1e-12)
        assert got.T_from_ise == pytest.approx(ise / mse, rel=1e-12)
        assert got.peak_lower_bound == pytest.approx(ise / iae, rel=1e-12)
        # the exponential e0 exp(-t/tau) has IAE = e0 tau and ISE = e0^2 tau / 2
        e0, tau = got.e0_if_exponential, got.tau_if_exponential
        assert e0 * tau == pytest.approx(iae, rel=1e-12)
        assert e0 * e0 * tau / 2 == pytest.approx(ise, rel=1e-12)
        # every printed row is consistent (docs/equations.md §14): RMSE^2 = MSE to the printed
        # digits, and both ratios give the 45 s horizon
        assert got.rmse2_over_mse == pytest.approx(1.0, abs=4e-3)
        assert got.T_from_iae == pytest.approx(45.0, abs=0.1)
        assert got.T_from_ise == pytest.approx(45.0, abs=0.11)


def test_peak_bounds_quoted_in_the_issue():
    imp = reproduce_printed.implications(printed_tables()).set_index(["scheme", "signal"])
    assert imp.loc[("DOA-SMC", "euclidean"), "peak_lower_bound"] == pytest.approx(3.22, abs=5e-3)
    assert imp.loc[("B-SMC", "euclidean"), "peak_lower_bound"] == pytest.approx(1.45, abs=5e-3)


def test_open_choices_read_the_configs(tmp_path):
    """Each target's open choices name the config values the run used."""
    for target, (_, stems, _) in reproduce.TARGETS.items():
        df = reproduce_printed.open_choices(target, stems, reproduce.config_dir())
        assert set(df.config) == {f"configs/{s}.toml" for s in stems}
        assert len(df) == len(stems) * len(reproduce_printed.OPEN[target])
    df = reproduce_printed.open_choices("ch3_2", ("ch3_2",), reproduce.config_dir())
    got = dict(zip(df.choice, df.value, strict=True))
    assert got["initial pose offset"] == "dx = -0.5; dy = 1; dtheta = 1"
    assert got["sampling period"] == "0.001"
    assert got["gains"] == "defaults of 'doa_smc'"
    written = reproduce_printed.explain("ch4", ("ch4",), reproduce.config_dir(), tmp_path)
    assert [p.name for p in written] == ["printed_implications.csv", "open_choices.csv"]
