"""Sweeps with sensor noise and detection: the noise of a draw is keyed by its global draw
index, so it is identical across chunk sizes and 1 / 2 / 4 devices and equals a single run
with sensors.draw = d; detection.csv, the ROC / delay figures and the summary line.
Tiny sweeps (24 draws of 200 steps, float64).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

from nwmr_jax import cli
from nwmr_jax.sim import make_rollout
from nwmr_jax.specs import ConfigError
from nwmr_jax.sweep import sweep_folder as run_study
from nwmr_jax.sweep_spec import load_spec

BASE = """
scheme = "kanayama_pi_fo"
[sim]
dt = 0.002
horizon = 0.4
[metrics]
t_settle = 0.1
[initial]
dy = 0.05
[[faults]]
t_on = 0.2
v_a = 0.2
[sensors]
std_x = 0.002
std_theta = 0.002
std_v = 0.01
[detection.dv]
threshold = 0.05
hold = 0.004
window = 0.15
t_start = 0.05
roc_low = 0.01
roc_high = 0.5
roc_n = 4
"""

SPEC = """
base = "base.toml"
schemes = ["kanayama_pi_fo", "kanayama_pi_ifo"]
n_draws = 12
seed = 5
chunk = 64
bootstrap = 0

[[draw]]
key = "faults.0.v_a"
dist = "choice"
values = [0.0, 0.1, 0.3]

[[draw]]
key = "sensors.std_scale"
dist = "grid"
values = [0.5, 2.0]

[plots]
metrics = ["pos_rmse"]
"""


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("spec")
    (d / "base.toml").write_text(BASE)
    (d / "spec.toml").write_text(SPEC)
    return d / "spec.toml"


@pytest.fixture(scope="module")
def runs(spec_path, tmp_path_factory):
    spec = load_spec(spec_path)
    root = tmp_path_factory.mktemp("runs")
    run_study(spec, root / "c64", progress=False)
    run_study(spec, root / "c5", chunk=5, progress=False)
    return spec, root


def read(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "draws.parquet")


def test_noise_identical_across_chunk_sizes(runs):
    spec, root = runs
    a, b = read(root / "c64"), read(root / "c5")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert "sensors.draw" not in a.columns
    assert spec.configs["kanayama_pi_fo"].spec.sensors.noise


def test_a_sweep_draw_equals_a_single_run_with_its_draw_index(runs):
    spec, root = runs
    df = read(root / "c64")
    cfg = spec.configs["kanayama_pi_ifo"]
    rollout = jax.jit(lambda p: make_rollout(cfg.spec)(p)[0])
    for d in (0, 7, 19):
        row = df[(df.draw == d) & (df.scheme == "kanayama_pi_ifo")].iloc[0]
        p = cfg.scenario
        p = dataclasses.replace(
            p,
            sensors=dataclasses.replace(p.sensors, draw=d, std_scale=row["sensors.std_scale"]),
            faults=(dataclasses.replace(p.faults[0], v_a=row["faults.0.v_a"]),),
        )
        assert p.sensors.seed == 5
        m = rollout(p)
        for k in ("pos_rmse", "effort", "det_dv_t_alarm", "roc_dv_ta_01", "dv_est_rms"):
            np.testing.assert_allclose(float(m[k]), row[k], rtol=1e-12, err_msg=k)


def test_replicates_differ_only_in_their_noise(runs):
    spec, root = runs
    df = read(root / "c64")
    d = df[df.scheme == "kanayama_pi_fo"]
    same = d[(d["faults.0.v_a"] == 0.1) & (d["sensors.std_scale"] == 2.0)]
    assert len(same) >= 2 and same["pos_rmse"].nunique() == len(same)


def test_fault_free_draws_and_detection_table(runs):
    spec, root = runs
    df = read(root / "c64")
    assert (np.isinf(df.loc[df["faults.0.v_a"] == 0, "det_onset"])).all()
    assert (df.loc[df["faults.0.v_a"] > 0, "det_onset"] == 0.2).all()
    table = pd.read_csv(root / "c64" / "detection.csv")
    assert len(table) == 2 * 2 * 4  # schemes x noise levels x thresholds
    assert set(table["sensors.std_scale"]) == {0.5, 2.0}
    for (scheme, level), g in table.groupby(["scheme", "sensors.std_scale"]):
        assert (np.diff(g.p_fa) <= 0).all() and (np.diff(g.p_d_any) <= 0).all()
        cell = df[(df.scheme == scheme) & (df["sensors.std_scale"] == level)]
        assert (g.n_draws == 12).all() and (g.n_fault == (cell["faults.0.v_a"] > 0).sum()).all()
    ops = pd.read_csv(root / "c64" / "detection_summary.csv")
    assert len(ops) == 4 and set(ops.columns) >= {"threshold", "p_d", "delay_p95", "auc"}
    man = json.loads((root / "c64" / "manifest.json").read_text())
    assert man["detection"]["by"] == ["sensors.std_scale"]
    # summary.csv leaves the per-threshold alarm columns to detection.csv
    summary = pd.read_csv(root / "c64" / "summary.csv")
    assert not summary.metric.str.startswith(("roc_", "det_")).any()


def _cli_sweep(spec: Path, out: Path, devices: int) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    cmd = [sys.executable, "-m", "nwmr_jax.cli", "sweep", str(spec), "--out", str(out)]
    cmd += ["--x64", "--no-progress", "--devices", str(devices), "--chunk", "8"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def test_noise_identical_across_device_counts_and_cli_outputs(runs, spec_path, tmp_path):
    """2 and 4 emulated CPU devices (subprocesses, one scheme to keep them short); the CLI
    writes the figures and prints the operating point per scheme and noise level."""
    spec, root = runs
    one = spec_path.parent / "one_scheme.toml"
    one.write_text(SPEC.replace('"kanayama_pi_fo", "kanayama_pi_ifo"', '"kanayama_pi_ifo"'))
    want = read(root / "c64")
    want = want[want.scheme == "kanayama_pi_ifo"].reset_index(drop=True)
    procs = {n: _cli_sweep(one, tmp_path / f"d{n}", n) for n in (2, 4)}
    for n, p in procs.items():
        log = p.communicate(timeout=600)[0].decode()
        assert p.returncode == 0, log
        out = tmp_path / f"d{n}"
        assert len(json.loads((out / "manifest.json").read_text())["devices"]) == n
        pd.testing.assert_frame_equal(read(out), want, check_exact=True)
        for f in ("roc_dv.png", "delay_dv.png"):
            assert (out / f).stat().st_size > 10_000, f
        assert "detection at p_fa <= 0.01" in log
        assert "kanayama_pi_ifo [sensors.std_scale=2] dv:" in log, log


def test_noise_stream_keys_cannot_be_drawn(spec_path, tmp_path, capsys):
    text = SPEC.replace('key = "faults.0.v_a"', 'key = "sensors.draw"')
    (tmp_path / "base.toml").write_text(BASE)
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ConfigError, match="sensors.draw.*set by the sweep"):
        load_spec(tmp_path / "bad.toml")
    assert cli.main(["sweep", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_a_sweep_without_draws_gives_replicates_that_differ_in_their_noise(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    (tmp_path / "s.toml").write_text('base = "base.toml"\nn_draws = 4\nbootstrap = 0\n')
    spec = load_spec(tmp_path / "s.toml")
    assert spec.keys == () and spec.configs["kanayama_pi_fo"].spec.sensors.noise
    run_study(spec, tmp_path / "o", progress=False)
    df = read(tmp_path / "o")
    assert df["pos_rmse"].nunique() == 4 and df["effort"].nunique() == 4
    # the same replicate of the same sweep seed is the same noise: draw 2 of a 3-draw sweep
    (tmp_path / "s3.toml").write_text('base = "base.toml"\nn_draws = 3\nbootstrap = 0\n')
    run_study(load_spec(tmp_path / "s3.toml"), tmp_path / "o3", progress=False)
    d3 = read(tmp_path / "o3")
    pd.testing.assert_frame_equal(d3, df.iloc[:3], check_exact=True)
