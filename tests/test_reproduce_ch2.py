"""`nwmr reproduce ch2` writes the section-2.3 figures and ch2_observers.csv; bad arguments
give one error line, exit status 2, and write nothing. Short horizon (0.6 s): this checks the
command and its files; the observers' numbers are checked in tests/test_observers_*.py."""

import numpy as np
import pandas as pd
import pytest

from nwmr_jax.cli import main


@pytest.fixture(scope="module")
def ch2_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch2") / "results"
    assert main(["reproduce", "ch2", "--out", str(out), "--horizon", "0.6", "--x64"]) == 0
    return out


def test_writes_figures_and_table(ch2_out):
    for name in (
        "fig2_3_fo.png",
        "fig2_4_ifo.png",
        "fig2_5_eso_disturbance.png",
        "fig2_6_eso_velocity.png",
    ):
        head = (ch2_out / name).read_bytes()[:8]
        assert head == b"\x89PNG\r\n\x1a\n"
    assert not list(ch2_out.glob(".*.tmp"))  # atomic writes left no temporaries
    df = pd.read_csv(ch2_out / "ch2_observers.csv")
    assert list(df.observer.unique()) == ["FO", "FO naive init", "IFO", "ESO"]
    fo = df[(df.observer == "FO naive init") & (df.signal == "dw")].iloc[0]
    # naive zeta(0) = 0 gives F_hat(0) = l2 theta_e(0) = 20 * 0.2: the initial peak is that
    assert fo.peak_error_first_s == pytest.approx(4.0, rel=1e-6)
    ifo = df[(df.observer == "IFO") & (df.signal == "dw")].iloc[0]
    assert ifo.peak_error_first_s < 0.1 * fo.peak_error_first_s
    # no fault within 0.6 s: never detected
    assert np.isinf(df[df.signal == "dv"].detection_delay_s).all()
    # fault estimates also against what they estimate, the command minus the realised
    # velocity (its numerics: tests/test_realised_velocity.py); no fault yet, so the errors
    # against the fault alone are the estimates themselves and differ from these
    faults = df[df.signal.isin(["dv", "dw"])]
    assert (faults.truth == "fault alone").all()
    assert np.isfinite(faults.peak_error_first_s_vs_lumped).all()
    assert (faults.peak_error_first_s_vs_lumped != faults.peak_error_first_s).all()
    assert df[df.signal == "Dv"].peak_error_first_s_vs_lumped.isna().all()


@pytest.mark.parametrize(
    "argv",
    [["reproduce", "ch9"], ["reproduce", "ch2", "--horizon", "-1"]],
)
def test_bad_argument_is_one_line_exit_2_nothing_written(tmp_path, capsys, argv):
    out = tmp_path / "never"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert not out.exists()
