"""Monte-Carlo sweeps: determinism over chunk sizes and devices, resume, statistics, divergence.

All sweeps here are tiny (40 draws of 100 steps, float64); every scheme compiles once per
chunk size and device set for the whole module (batch.compile_batch's executable cache).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zlib
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

from nwmr_jax import stats as st
from nwmr_jax.specs import ConfigError
from nwmr_jax.sweep import sweep_folder as run_study
from nwmr_jax.sweep_spec import load_spec as load_sweep_spec

ROOT = Path(__file__).resolve().parents[1]
KEYS = [
    "faults.0.w_a",
    "faults.0.t_on",
    "initial.dy",
    "uncertainty.mass_rel",
    "initial.dtheta",
]

SPEC = f"""
base = "{(ROOT / "configs" / "figure8_faults.toml").as_posix()}"
schemes = ["kanayama_pi", "kanayama"]
n_draws = 20
seed = 7
chunk = 64
bootstrap = 50

[override]
sim = {{ dt = 0.005, horizon = 0.5, record_every = 1 }}
metrics = {{ t_settle = 0.2 }}

[scheme_override.kanayama]
disturbances = []

[[draw]]
key = "faults.0.w_a"
dist = "uniform"
low = 0.0
high = 0.6

[[draw]]
key = "faults.0.t_on"
dist = "uniform"
low = 0.05
high = 0.3

[[draw]]
key = "initial.dy"
dist = "normal"
mean = 0.0
std = 0.2

# a 1e-4 times lighter plant makes RK4 blow up: those draws of kanayama_pi diverge
[[draw]]
key = "uncertainty.mass_rel"
dist = "choice"
values = [0.0, -0.9999]
weights = [3.0, 1.0]

[[draw]]
key = "initial.dtheta"
dist = "grid"
values = [0.0, 0.2]

[plots]
metrics = ["pos_rmse"]
"""


def write_spec(folder: Path, text: str = SPEC, name: str = "spec.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory) -> Path:
    return write_spec(tmp_path_factory.mktemp("spec"))


@pytest.fixture(scope="module")
def runs(spec_path, tmp_path_factory) -> dict[str, Path]:
    """The same sweep with chunk 64 (one chunk), chunk 7, and chunk 7 interrupted + resumed."""
    spec = load_sweep_spec(spec_path)
    root = tmp_path_factory.mktemp("runs")
    out = {"c64": root / "c64", "c7": root / "c7", "resumed": root / "resumed"}
    run_study(spec, out["c64"], progress=False)
    run_study(spec, out["c7"], chunk=7, progress=False)
    assert run_study(spec, out["resumed"], chunk=7, progress=False, stop_after=2) is None
    chunks = sorted((out["resumed"] / "chunks").glob("chunk_*.parquet"))
    assert len(chunks) == 2 and not (out["resumed"] / "draws.parquet").exists()
    # what a kill during an atomic write leaves behind: a temporary file, never a chunk
    (out["resumed"] / "chunks" / ".chunk_000002.parquet.x.tmp").write_bytes(b"partial")
    man = run_study(spec, out["resumed"], chunk=7, resume=True, progress=False)
    assert man["chunks_run"] == man["n_chunks"] - 2
    return out


def read(d: Path) -> pd.DataFrame:
    return pd.read_parquet(d / "draws.parquet")


def test_draws_identical_across_chunk_sizes(runs):
    a, b = read(runs["c64"]), read(runs["c7"])
    assert len(a) == 2 * 40
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    for f in ("summary.csv", "paired.csv", "sensitivity.csv"):
        assert (runs["c64"] / f).read_text() == (runs["c7"] / f).read_text()


def test_resume_equals_uninterrupted(runs):
    pd.testing.assert_frame_equal(read(runs["resumed"]), read(runs["c7"]), check_exact=True)
    for f in ("summary.csv", "paired.csv", "sensitivity.csv"):
        assert (runs["resumed"] / f).read_text() == (runs["c7"] / f).read_text()


def test_resume_refuses_a_different_sweep(runs, spec_path):
    spec = load_sweep_spec(spec_path)
    with pytest.raises(ConfigError, match="different sweep"):
        run_study(spec, runs["c7"], chunk=5, resume=True, progress=False)


def test_common_random_numbers_and_keying(runs):
    """Both schemes see the same values; the grid cells share the random draws; the values are
    jax.random keyed by fold_in(fold_in(key(seed), replicate), crc32(key path)), the standard
    random numbers drawn in float32 (whatever the dtype) and mapped to the value in float64."""
    df = read(runs["c64"])
    a = df[df.scheme == "kanayama_pi"].reset_index(drop=True)
    b = df[df.scheme == "kanayama"].reset_index(drop=True)
    pd.testing.assert_frame_equal(a[["draw", *KEYS]], b[["draw", *KEYS]], check_exact=True)
    cell0, cell1 = a[a.draw < 20], a[a.draw >= 20]
    assert (cell0["initial.dtheta"] == 0.0).all() and (cell1["initial.dtheta"] == 0.2).all()
    for k in KEYS[:4]:
        np.testing.assert_array_equal(cell0[k].to_numpy(), cell1[k].to_numpy())
    key = jax.random.key(7)
    for r in (0, 5, 19):
        kr = jax.random.fold_in(key, r)
        f32 = jax.numpy.float32
        u = jax.random.uniform(jax.random.fold_in(kr, zlib.crc32(b"faults.0.w_a")), (), f32)
        n = jax.random.normal(jax.random.fold_in(kr, zlib.crc32(b"initial.dy")), (), f32)
        assert a.loc[r, "faults.0.w_a"] == pytest.approx(0.6 * float(u), rel=1e-15)
        assert a.loc[r, "initial.dy"] == pytest.approx(0.2 * float(n), rel=1e-15)
    assert ((a["faults.0.t_on"] >= 0.05) & (a["faults.0.t_on"] < 0.3)).all()
    assert set(a["uncertainty.mass_rel"]) <= {0.0, -0.9999}


def test_summary_equals_pandas_recomputation(runs):
    df, summ = read(runs["c64"]), pd.read_csv(runs["c64"] / "summary.csv")
    metrics = [c for c in df.columns if c not in {"draw", "scheme", "diverged", *KEYS}]
    # the pooled rows, then one group per cell of the grid axis initial.dtheta
    assert len(summ) == 3 * 2 * len(metrics)
    assert summ.pooled.tolist() == [True] * 2 * len(metrics) + [False] * 4 * len(metrics)
    assert summ["initial.dtheta"].isna().sum() == 2 * len(metrics)
    assert summ.loc[~summ.pooled, "initial.dtheta"].tolist() == sorted(
        [0.0] * 2 * len(metrics) + [0.2] * 2 * len(metrics)
    )
    for row, cell in zip(summ.itertuples(), summ["initial.dtheta"], strict=True):
        d = df[df.scheme == row.scheme]
        if not row.pooled:  # a cell's rows: the statistics of that cell's draws
            d = d[d["initial.dtheta"] == cell]
        ok = d.loc[~d.diverged, row.metric].astype(float)
        assert row.n_draws == len(d) and row.n_diverged == int(d.diverged.sum())
        assert row.failure_rate == pytest.approx(d.diverged.mean(), abs=0)
        assert row.mean == pytest.approx(ok.mean(), rel=1e-12, abs=1e-300)
        assert row.std == pytest.approx(ok.std(), rel=1e-10, abs=1e-300)
        for name, q in (("p5", 0.05), ("p50", 0.5), ("p95", 0.95), ("p99", 0.99)):
            assert getattr(row, name) == pytest.approx(ok.quantile(q), rel=1e-12, abs=1e-300)
        tail = ok[ok >= ok.quantile(0.95)]
        assert row.cvar95 == pytest.approx(tail.mean(), rel=1e-12, abs=1e-300)
        assert row.mean_ci_low <= row.mean <= row.mean_ci_high
        assert row.failure_rate_ci_low <= row.failure_rate <= row.failure_rate_ci_high


def test_divergence_flagged_counted_never_nan(runs):
    df, summ = read(runs["c64"]), pd.read_csv(runs["c64"] / "summary.csv")
    light = df["uncertainty.mass_rel"] < 0
    assert light.sum() > 0
    pi = df.scheme == "kanayama_pi"
    # the 1e-4 plant diverges under the PI loop, the kinematic plant has no mass to lose
    assert df.loc[pi & light, "diverged"].all() and not df.loc[pi & ~light, "diverged"].any()
    assert not df.loc[~pi, "diverged"].any()
    rate = summ[summ.scheme == "kanayama_pi"].failure_rate
    assert (rate == light[pi].mean()).all() and rate.iloc[0] > 0
    numeric = summ.drop(columns=["initial.dtheta"]).select_dtypes("number")  # empty: pooled
    assert np.isfinite(numeric.to_numpy()).all()
    # a diverged draw's metrics are NaN, never its frozen partial sums (issue 20); every
    # value of every other draw is finite
    ok = df[~df.diverged].drop(columns=["scheme"])
    assert np.isfinite(ok.to_numpy(float)).all()
    assert df.loc[df.diverged, list(summ.metric.unique())].isna().all().all()
    pair = pd.read_csv(runs["c64"] / "paired.csv").drop(columns=["initial.dtheta"])
    assert np.isfinite(pair.select_dtypes("number").to_numpy()).all()
    sens = pd.read_csv(runs["c64"] / "sensitivity.csv")
    assert np.isfinite(sens.spearman).all()


def test_paired_and_sensitivity_recomputed(runs):
    from scipy.stats import spearmanr

    df = read(runs["c64"])
    pair = pd.read_csv(runs["c64"] / "paired.csv")
    a = df[df.scheme == "kanayama_pi"].set_index("draw")
    b = df[df.scheme == "kanayama"].set_index("draw")
    row = pair[pair.metric == "pos_rmse"].iloc[0]
    both = ~a.diverged & ~b.diverged
    lost = a.diverged & ~b.diverged  # only kanayama survived: a loss for kanayama_pi
    wins = (a.pos_rmse < b.pos_rmse)[both].sum() + 0.5 * (a.pos_rmse == b.pos_rmse)[both].sum()
    assert row.win_rate_a == pytest.approx(wins / (both.sum() + lost.sum()), rel=1e-12)
    d = (a.pos_rmse - b.pos_rmse)[both]
    assert row.mean_diff == pytest.approx(d.mean(), rel=1e-12)
    assert row.median_diff == pytest.approx(d.median(), rel=1e-12)
    assert row.mean_diff_ci_low <= row.mean_diff <= row.mean_diff_ci_high
    sens = pd.read_csv(runs["c64"] / "sensitivity.csv")
    ok = df[(df.scheme == "kanayama") & ~df.diverged]
    for p in ("initial.dy", "faults.0.w_a"):
        got = sens[(sens.scheme == "kanayama") & (sens.parameter == p) & (sens.metric == "pos_ise")]
        assert got.spearman.iloc[0] == pytest.approx(spearmanr(ok[p], ok.pos_ise)[0], rel=1e-10)


def test_bootstrap_statistics_match_direct_resampling():
    """The weighted-count bootstrap equals computing each statistic on the resampled data."""
    rng = np.random.default_rng(0)
    x = np.sort(rng.lognormal(size=257))
    counts = np.stack([np.bincount(rng.integers(0, 257, 257), minlength=257) for _ in range(5)])
    got = st._boot_stats(x, counts)
    for b in range(5):
        y = np.repeat(x, counts[b])
        assert got["mean"][b] == pytest.approx(y.mean(), rel=1e-12)
        assert got["std"][b] == pytest.approx(y.std(ddof=1), rel=1e-10)
        for name, q in st.QUANTILES.items():
            assert got[name][b] == np.quantile(y, q, method="inverted_cdf")
        assert got["cvar95"][b] == pytest.approx(y[y >= got["p95"][b]].mean(), rel=1e-12)


def test_wilson_interval_known_value():
    lo, hi = st.wilson(0, 20, 0.95)  # zero failures in 20: [0, z^2/(n + z^2)]
    assert lo == 0.0 and hi == pytest.approx(1.959964**2 / (20 + 1.959964**2), rel=1e-6)


def test_manifest(runs):
    man = json.loads((runs["c64"] / "manifest.json").read_text())
    assert man["seed"] == 7 and man["n_total"] == 40 and man["drawn"] == KEYS
    assert man["schemes"] == ["kanayama_pi", "kanayama"] and man["dtype"] == "float64"
    assert man["versions"]["jax"] == jax.__version__ and man["devices"]
    assert man["robot_steps_run"] == 40 * 2 * 100 and man["grid_shape"] == [2]


def _cli_sweep(spec: Path, out: Path, devices: int, extra=()) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    cmd = [sys.executable, "-m", "nwmr_jax.cli", "sweep", str(spec), "--out", str(out)]
    cmd += ["--x64", "--no-plot", "--no-progress", "--devices", str(devices), *extra]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def test_draws_identical_across_device_counts(runs, spec_path, tmp_path):
    """1, 2 and 4 emulated CPU devices (the count is fixed at jax import: subprocesses)."""
    procs = {n: _cli_sweep(spec_path, tmp_path / f"d{n}", n, ("--chunk", "8")) for n in (2, 4)}
    for n, p in procs.items():
        log = p.communicate(timeout=300)[0].decode()
        assert p.returncode == 0, log
        man = json.loads((tmp_path / f"d{n}" / "manifest.json").read_text())
        assert len(man["devices"]) == n and man["chunk"] == 8
        pd.testing.assert_frame_equal(read(tmp_path / f"d{n}"), read(runs["c7"]), check_exact=True)
    assert len(jax.devices()) == 1  # the in-process runs used one device


@pytest.mark.slow
def test_two_processes_with_jax_distributed(runs, spec_path, tmp_path):
    """Two processes joined by jax.distributed (CPU emulation) split the chunks; process 0
    merges them into the same draws.parquet as a single-process run."""
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    procs = []
    for pid in (0, 1):
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        env.update(
            JAX_COORDINATOR_ADDRESS=f"localhost:{port}", JAX_NUM_PROCESSES="2",
            JAX_PROCESS_ID=str(pid), JAX_PLATFORMS="cpu",
        )  # fmt: skip
        cmd = [sys.executable, "-m", "nwmr_jax.cli", "sweep", str(spec_path), "--out"]
        cmd += [str(tmp_path / "mp"), "--x64", "--no-plot", "--no-progress", "--chunk", "7"]
        procs.append(
            subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        )
    for p in procs:
        log = p.communicate(timeout=300)[0].decode()
        assert p.returncode == 0, log
    man = json.loads((tmp_path / "mp" / "manifest.json").read_text())
    assert man["process_count"] == 2
    pd.testing.assert_frame_equal(read(tmp_path / "mp"), read(runs["c7"]), check_exact=True)


def test_plot_redraws_figures_from_files(runs, capsys):
    from nwmr_jax.cli import main

    out = runs["c64"]
    for f in out.glob("*.png"):
        f.unlink()
    assert main(["plot", str(out)]) == 0
    assert sorted(f.name for f in out.glob("*.png")) == [
        "curve_pos_rmse.png",  # the grid axis initial.dtheta is a severity axis
        "dist_pos_rmse.png",
        "paired.png",
        "paired_pos_rmse.png",
        "vs_pos_rmse.png",
    ]
    assert main(["plot", str(out / "nope")]) == 2
    assert "has no manifest.json" in capsys.readouterr().err


def test_set_cpu_devices_before_jax_import():
    code = (
        "import os; from nwmr_jax.cli import set_cpu_devices; set_cpu_devices(); "
        "import jax; print(jax.device_count(), os.environ['XLA_FLAGS'])"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "NWMR_CPU_DEVICES")}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    n = len(os.sched_getaffinity(0))
    assert out.stdout.split()[0] == str(n), out.stderr
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=3"  # the user's setting wins
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.split()[0] == "3", out.stderr
    assert math.isfinite(n)
