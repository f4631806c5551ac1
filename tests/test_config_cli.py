"""Config validation (clear one-line errors, nothing written), `nwmr run` outputs, `nwmr list`."""

import json
from pathlib import Path

import pandas as pd
import pytest

from nwmr_jax import cli, config, metrics
from nwmr_jax.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]

GOOD = """
scheme = "kanayama_pi"
[sim]
dt = 0.002
horizon = 0.4
[reference]
kind = "figure8"
[initial]
dx = 0.2
[metrics]
t_settle = 0.1
[[faults]]
t_on = 0.1
w_a = 0.3
"""

FO = 'scheme = "kanayama_pi_fo"\n'
# (TOML text, the key path the message must name, a fragment of what it must say)
BAD = [
    ('schem = "kanayama"', "schem", "did you mean 'scheme'"),
    ('scheme = "kanayama_pid"', "scheme", "did you mean 'kanayama_pi'"),
    ("[sim]\ndt = 0.0", "sim.dt", "allowed: (0, 0.1]"),
    ("[sim]\ndt = -0.001", "sim.dt", "out of range"),
    ("[sim]\ndtt = 0.001", "sim.dtt", "did you mean 'dt'"),
    ("[sim]\nhorizon = 1.0005\ndt = 0.001", "sim.horizon", "whole number of sim.dt"),
    ("[sim]\nsubsteps = 1.5", "sim.substeps", "must be an integer"),
    ("[[faults]]\nalpha_1 = 1.5", "faults.0.alpha_1", "allowed: (0, 1]"),
    ("[[faults]]\nalpha_2 = 0.0", "faults.0.alpha_2", "allowed: (0, 1]"),
    ("[[faults]]\nt_on = 5.0\nt_off = 3.0", "faults.0.t_off", "greater than faults.0.t_on"),
    ("[[faults]]\nmu_R = -0.1", "faults.0.mu_R", "allowed: [0, 1]"),
    ("[faults]\nt_on = 1.0", "faults", "array of tables"),
    ("[gains.kinematic]\nk_x = -1.0", "gains.kinematic.k_x", "allowed: > 0"),
    ('[gains.kinematic]\nk_x = "big"', "gains.kinematic.k_x", "must be a number"),
    ("[gains]\nk_x = 1.0", "gains.k_x", "allowed here: inner, kinematic"),
    ('[reference]\nkind = "circel"', "reference.kind", "did you mean 'circle'"),
    ('[reference]\nkind = "circle"\namplitude = 2.0', "reference.amplitude", "unknown key"),
    ("[model]\nm = 0", "model.m", "allowed: > 0"),
    ("[metrics]\nt_settle = 50.0", "metrics.t_settle", "below sim.horizon"),
    ('scheme = "kanayama"\n[[disturbances]]\nv_amp = 1.0', "disturbances", "kinematic plant"),
    ('scheme = "kanayama"\n[[faults]]\nalpha_1 = 0.5', "faults.0", "need a plant with motors"),
    ("[uncertainty]\neta = 2.0", "uncertainty.eta", "allowed: [0, 1]"),
    # the measurement model (issue 10)
    ("[sensors]\nstd_x = -0.1", "sensors.std_x", "out of range; allowed: >= 0"),
    ("[sensors]\ndelay = 3\ndelay_max = 2", "sensors.delay", "above sensors.delay_max = 2"),
    ("[sensors]\ndelay = 1.5\ndelay_max = 2", "sensors.delay", "whole number"),
    ("[sensors]\ndelay_max = -1", "sensors.delay_max", "out of range"),
    ("[sensors]\nstd_xx = 0.1", "sensors.std_xx", "did you mean 'std_x'"),
    ("[sensors]\nticks = -5", "sensors.ticks", "out of range"),
    ("sensors = 3", "sensors", "must be a table"),
    # fault detection (issue 10)
    (FO + "[detection.dv]\nhold = -0.1", "detection.dv.hold", "out of range; allowed: >= 0"),
    (
        FO + "[detection.dv]\nroc_low = 0.5\nroc_high = 0.1",
        "detection.dv.roc_high",
        "must be above detection.dv.roc_low = 0.5",
    ),
    (FO + "[detection.dv]\nroc_low = 0.5\nroc_high = 0.5", "detection.dv.roc_high", "above"),
    (FO + "[detection.dx]\nthreshold = 0.1", "detection.dx", "allowed here: dv, dw"),
    (FO + "[detection.dv]\nthreshold = 0", "detection.dv.threshold", "allowed: > 0"),
    (FO + "[detection]\ntarget_pfa = 1.5", "detection.target_pfa", "out of range"),
    (FO + "[detection.dv]\nroc_n = 1", "detection.dv.roc_n", "out of range"),
    (FO + "[detection.dv]\nthreshhold = 1", "detection.dv.threshhold", "did you mean 'threshold'"),
    ("[detection.dv]\nthreshold = 0.1", "detection", "has no estimates to watch"),
]


@pytest.mark.parametrize("text,key,fragment", BAD, ids=[b[1] for b in BAD])
def test_bad_config_is_rejected_by_nwmr_run_and_writes_nothing(
    tmp_path, capsys, text, key, fragment
):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err  # one line, no traceback
    assert err.startswith(f"error: {path}: {key}"), err
    assert fragment in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "content,fragment",
    [(b"scheme = = 1", "not valid TOML"), (b"\xff\xfe\x00 binary", "not valid TOML")],
)
def test_not_toml_is_rejected(tmp_path, capsys, content, fragment):
    path = tmp_path / "x.toml"
    path.write_bytes(content)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {fragment}" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_missing_file_is_rejected(tmp_path, capsys):
    assert cli.main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "nope.toml: no such file" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_values_reach_the_scenario():
    cfg = config.from_table(
        {
            "scheme": "kanayama_pi",
            "gains": {"kinematic": {"k_y": 7}},
            "faults": [{"t_on": 8, "v_b": 0.25, "v_freq": 1.0}],
            "model": {"kind": "pioneer"},
        },
        "t.toml",
    )
    assert cfg.scenario.gains.kinematic.k_y == 7.0
    assert cfg.scenario.faults[0].v_b == 0.25 and cfg.scenario.faults[0].t_off == float("inf")
    assert type(cfg.scenario.model).__name__ == "Pioneer"
    assert cfg.spec.n_steps == 45000


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_configs_load(path):
    cfg = config.load(path)
    assert cfg.spec.n_steps > 0


def test_nwmr_run_writes_trajectory_metrics_and_figure(tmp_path, capsys):
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    out = tmp_path / "run"
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    traj = pd.read_parquet(out / "trajectory.parquet")
    for col in ("t x y theta x_ref y_ref theta_ref v omega u1 u2 x_e y_e theta_e").split():
        assert col in traj.columns, col
    assert len(traj) == 200 and traj.t.iloc[1] == pytest.approx(0.002)
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    for name in metrics.names():
        assert name in m
    # the table printed is the metrics written
    printed = capsys.readouterr().out
    assert f"{m['pos_rmse']:.5g}" in printed
    assert (out / "run.png").stat().st_size > 10_000


def test_every_key_has_a_doc():
    ref = config.key_reference()
    for line in ref.splitlines()[2:]:
        assert line.rstrip("| ").split("|")[-1].strip(), line


def test_list_names_every_scheme(capsys):
    from nwmr_jax.schemes import SCHEMES

    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in SCHEMES:
        assert name in out


def test_config_error_is_a_value_error():
    with pytest.raises(ConfigError, match=r"t.toml: sim.dt = 0: out of range"):
        config.from_table({"sim": {"dt": 0}}, "t.toml")
