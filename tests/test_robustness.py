"""Trustworthy outputs (issue 11): output folders, interrupts, size and value guards, odd corners.

Every test here failed on the code before issue 11. The sweeps are tiny (kinematic plant,
20 steps); subprocesses are used where the behaviour is the process's (signals, devices).
"""

from __future__ import annotations

import doctest
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from nwmr_jax import config, outdir
from nwmr_jax import sweep as sw
from nwmr_jax.cli import main
from nwmr_jax.specs import ConfigError, NwmrWarning
from nwmr_jax.sweep_spec import load_spec, spec_from_table

ROOT = Path(__file__).resolve().parents[1]
KIN = (ROOT / "configs" / "circle_kinematic.toml").as_posix()
F8 = (ROOT / "configs" / "figure8_faults.toml").as_posix()


def spec_text(n_draws: int = 12, seed: int = 3, extra: str = "") -> str:
    return f"""
base = "{KIN}"
schemes = ["kanayama"]
n_draws = {n_draws}
seed = {seed}
chunk = 4
bootstrap = 0
[override]
sim = {{ dt = 0.01, horizon = 0.2, record_every = 1 }}
metrics = {{ t_settle = 0.1 }}
faults = []
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.2
high = 0.2
{extra}
[plots]
metrics = ["pos_rmse"]
"""


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("spec") / "tiny.toml", spec_text())


@pytest.fixture(scope="module")
def reference(spec_file):
    """The uninterrupted in-memory result of the tiny spec."""
    return sw.run_sweep(load_spec(spec_file), progress=False)


def err_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: "), err
    return err


# --- 1. output folders ---------------------------------------------------------------------


def test_in_memory_run_equals_the_file_based_sweep(spec_file, reference, tmp_path):
    man = sw.sweep_folder(load_spec(spec_file), tmp_path / "o", chunk=8, progress=False)
    got = sw.SweepResult.read(tmp_path / "o")
    pd.testing.assert_frame_equal(got.draws, reference.draws, check_exact=True)
    assert len(reference.draws) == 12 and man["n_total"] == 12
    assert set(man["files"]) == set(sw.DATA_FILES)
    reference.write(tmp_path / "mem", figures=False, report=False)  # the same writer
    for f in ("summary.csv", "paired.csv", "sensitivity.csv"):
        assert (tmp_path / "mem" / f).read_text() == (tmp_path / "o" / f).read_text()
    assert not (tmp_path / "o" / outdir.LOCK).exists()  # released


def test_run_docstring_example(monkeypatch):
    monkeypatch.chdir(ROOT)
    res = doctest.testmod(sw, optionflags=doctest.ELLIPSIS)
    assert res.attempted >= 3 and res.failed == 0


def test_busy_folder_exit_2_names_the_pid_and_a_dead_owner_is_detected(spec_file, tmp_path, capsys):
    out = tmp_path / "busy"
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        with outdir.Lock(out, "nwmr sweep other.toml") as lock:  # what another process holds
            lock.path.write_text(
                json.dumps({"pid": owner.pid, "host": socket.gethostname(), "command": "x"})
            )
            argv = ["sweep", str(spec_file), "--out", str(out), "--no-plot", "--no-progress"]
            assert main(argv) == 2
            assert f"PID {owner.pid}" in err_line(capsys) and not (out / "chunks").exists()
            owner.kill()
            owner.wait()
            assert main(argv) == 0
            assert f"lock of PID {owner.pid}, which is no longer running" in capsys.readouterr().err
    finally:
        owner.kill()
    assert (out / "draws.parquet").is_file() and not (out / outdir.LOCK).exists()


def test_a_folder_never_mixes_two_runs(spec_file, tmp_path, capsys):
    out = tmp_path / "mixed"
    sw.sweep_folder(load_spec(spec_file), out, progress=False)
    old = pd.read_parquet(out / "draws.parquet")
    (out / "dist_pos_rmse.png").write_bytes(b"an old figure")
    other = write(tmp_path / "other.toml", spec_text(n_draws=16, seed=9))
    assert sw.sweep_folder(load_spec(other), out, progress=False, stop_after=1) is None  # "killed"
    left = sorted(p.name for p in out.iterdir())
    assert left == ["chunks"], left  # the earlier run's results and figures are gone
    assert main(["plot", str(out)]) == 2 and "has no manifest.json" in err_line(capsys)
    sw.sweep_folder(load_spec(other), out, progress=False, resume=True)
    assert len(pd.read_parquet(out / "draws.parquet")) == 16
    old.to_parquet(out / "draws.parquet")  # one run's draws beside another's manifest
    assert main(["plot", str(out)]) == 2
    assert "draws.parquet is not the file manifest.json was written with" in err_line(capsys)


def test_damaged_chunk_is_recomputed_on_resume(spec_file, reference, tmp_path):
    spec, out = load_spec(spec_file), tmp_path / "damaged"
    assert sw.sweep_folder(spec, out, progress=False, stop_after=2) is None
    state = json.loads((out / "chunks" / "sweep.json").read_text())
    assert sorted(state["checksums"]) == ["0", "1"]
    chunk = out / "chunks" / "chunk_000001.parquet"
    chunk.write_bytes(chunk.read_bytes()[:-40] + b"\0" * 40)
    with pytest.warns(NwmrWarning, match="chunk_000001.parquet: does not match its checksum"):
        man = sw.sweep_folder(spec, out, progress=False, resume=True)
    assert man["chunks_run"] == 2  # the damaged chunk 1 and the missing chunk 2
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "draws.parquet"), reference.draws, check_exact=True
    )


def test_resume_refusal_names_the_setting_that_differs(spec_file, tmp_path):
    out = tmp_path / "r"
    sw.sweep_folder(load_spec(spec_file), out, progress=False, stop_after=1)
    other = write(tmp_path / "seed.toml", spec_text(seed=4))
    with pytest.raises(ConfigError, match=r"spec\.seed: was 3, now 4"):
        sw.sweep_folder(load_spec(other), out, progress=False, resume=True)
    with pytest.raises(ConfigError, match=r"chunk: was 4, now 8"):
        sw.sweep_folder(load_spec(spec_file), out, chunk=8, progress=False, resume=True)
    assert (out / "chunks" / "chunk_000000.parquet").is_file()  # nothing was removed


@pytest.mark.parametrize(
    "argv",
    [
        ["run", KIN],
        ["sweep", "SPEC"],
        ["tune", str(ROOT / "tunes" / "kanayama_pi.toml")],
        ["bench", "--sizes", "1", "--quick"],
        ["reproduce", "ch2"],
    ],
)
def test_out_that_is_a_file_is_refused_before_computing(argv, spec_file, tmp_path, capsys):
    f = write(tmp_path / "a_file", "x")
    argv = [str(spec_file) if a == "SPEC" else a for a in argv]
    t0 = time.perf_counter()
    assert main([*argv, "--out", str(f)]) == 2
    assert f"--out {f}: exists and is not a folder" in err_line(capsys)
    assert main([*argv, "--out", str(f / "sub")]) == 2
    assert "cannot write there" in err_line(capsys)
    assert time.perf_counter() - t0 < 60  # well before a bench or a reproduce would end


# --- 2. interrupts ---------------------------------------------------------------------------


def _cli(*args: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["PYTHONPATH"] = str(ROOT)
    cmd = [sys.executable, "-m", "nwmr_jax.cli", *args, "--x64", "--no-progress"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    t0 = time.monotonic()
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout
        time.sleep(0.02)


def test_sigint_during_sweep_then_resume_equals_uninterrupted(tmp_path):
    spec = write(tmp_path / "long.toml", spec_text(n_draws=400).replace("chunk = 4", "chunk = 2"))
    out = tmp_path / "o"
    p = _cli("sweep", str(spec), "--out", str(out), "--no-plot", "--devices", "1")
    _wait_for(out / "chunks" / "chunk_000003.parquet", p)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("interrupted: ")
    assert f"--out {out} --resume" in err and not (out / outdir.LOCK).exists()
    assert not (out / "draws.parquet").exists()
    done = len(list((out / "chunks").glob("chunk_*.parquet")))
    assert 4 <= done < 200
    man = sw.sweep_folder(load_spec(spec), out, progress=False, resume=True)
    # a chunk cut off between its file and its checksum is recomputed too
    assert man["chunks_run"] in (200 - done, 201 - done)
    want = sw.run_sweep(load_spec(spec), progress=False, chunk=2)
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "draws.parquet"), want.draws, check_exact=True
    )


def test_sigterm_during_tune_keeps_the_best_gains(tmp_path):
    spec = write(
        tmp_path / "tune.toml",
        f"""base = "{F8}"
scheme = "kanayama_pi"
[override]
sim = {{ dt = 0.01, horizon = 0.3 }}
metrics = {{ t_settle = 0.1 }}
[[gain]]
key = "gains.kinematic.k_x"
[objective]
pos_ise = 1.0
[optimizer]
name = "adam"
learning_rate = 0.01
steps = 100000
tol = 0.0
""",
    )
    out = tmp_path / "t"
    p = _cli("tune", str(spec), "--out", str(out), "--no-plot")
    _wait_for(out / "history.csv", p)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted: the best gains so far" in err
    cfg = config.load(out / "tuned.toml")  # loads as a config
    hist = pd.read_csv(out / "history.csv")
    best = hist[hist.accepted].objective.idxmin()
    assert cfg.scenario.gains.kinematic.k_x == pytest.approx(hist.loc[best, "gains.kinematic.k_x"])


# --- 3. size and value guards ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"sim": {"horizon": math.inf}}, "sim.horizon = inf: must be finite"),
        ({"sim": {"horizon": 1e300}}, "is more than a run can index (2147483647)"),
        ({"initial": {"dx": math.inf}}, "initial.dx = inf: must be finite"),
        ({"faults": [{"t_on": 1.0, "du_1": -math.inf}]}, "faults.0.du_1 = -inf: must be finite"),
        ({"disturbances": [{"t_on": 1.0, "v_bias": 1e309}]}, "v_bias = inf: must be finite"),
        ({"faults": [{"t_on": 1.0, "t_off": math.nan}]}, "t_off = nan: must be finite"),
    ],
)
def test_non_finite_numbers_are_refused(table, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        config.from_table({"scheme": "kanayama_pi", **table}, "c.toml")


def test_inf_only_where_the_key_says_so():
    cfg = config.from_table({"faults": [{"t_on": 1.0, "t_off": math.inf, "w_a": 0.2}]}, "c")
    assert cfg.scenario.faults[0].t_off == math.inf
    for params in ({"low": 0.0, "high": math.inf}, {"low": -1e400, "high": 0.0}):
        draw = {"key": "initial.dx", "dist": "uniform", **params}
        with pytest.raises(ConfigError, match="must be a finite number"):
            spec_from_table({"base": KIN, "draw": [draw]}, "s.toml")


def test_up_front_size_refusals(tmp_path, capsys):
    run = write(tmp_path / "long.toml", 'scheme = "kanayama"\n[sim]\nhorizon = 1e6\n')
    assert main(["run", str(run), "--out", str(tmp_path / "r")]) == 2
    err = err_line(capsys)
    assert "recorded trajectory of 1000000000 steps needs about" in err
    assert "sim.record_every" in err and not (tmp_path / "r").exists()
    grid = '[[draw]]\nkey = "initial.dx"\ndist = "grid"\nlow = -0.1\nhigh = 0.1\nnum = 100000\n'
    grid += grid.replace("initial.dx", "initial.dtheta")
    big = write(tmp_path / "big.toml", spec_text(n_draws=100000, extra=grid))
    t0 = time.perf_counter()
    assert main(["sweep", str(big), "--out", str(tmp_path / "s")]) == 2
    err = err_line(capsys)
    assert "draws table of 1e+15 draws x 1 schemes needs about" in err and "fewer draws" in err
    assert time.perf_counter() - t0 < 20 and not (tmp_path / "s").exists()
    assert main(["bench", "--sizes", "2000000000", "--quick", "--out", str(tmp_path / "b")]) == 2
    assert "--sizes 2000000000 (kanayama_pi) needs about" in err_line(capsys)
    assert main(["reproduce", "ch2", "--horizon", "inf"]) == 2
    assert "--horizon inf: out of range" in err_line(capsys)


def test_chunk_that_cannot_fit_is_refused_with_a_chunk_that_can(tmp_path, monkeypatch):
    from nwmr_jax import budget

    spec = load_spec(write(tmp_path / "m.toml", spec_text(n_draws=10**6)))
    cfg = spec.configs["kanayama"]
    per = budget.batch_bytes_per_draw(cfg, 8)
    monkeypatch.setattr(budget, "device_bytes", lambda: int(per * 2**16 / budget.FRACTION) + 2)
    with pytest.raises(
        ConfigError, match=r"a chunk of 131072 draws needs about .*--chunk 65536 or less"
    ):
        sw.check_sizes(spec, chunk=2**17)
    sw.check_sizes(spec, chunk=2**16)  # fits


def spec_file_for(tmp_path: Path) -> Path:
    return write(tmp_path / "one.toml", spec_text())


@pytest.mark.parametrize(
    ("env", "argv", "message"),
    [
        ({}, ["--devices", "0"], "--devices 0: out of range; allowed: [1, 4096]"),
        ({}, ["--devices", "-3"], "--devices -3: out of range"),
        ({"NWMR_CPU_DEVICES": "abc"}, [], "NWMR_CPU_DEVICES='abc': must be an integer"),
        ({"NWMR_CPU_DEVICES": "-4"}, [], "NWMR_CPU_DEVICES='-4': must be an integer"),
        (
            {"XLA_FLAGS": "--xla_force_host_platform_device_count=two"},
            [],
            "needs an integer >= 1",
        ),
        ({"XLA_FLAGS": "oops"}, [], "XLA_FLAGS='oops': 'oops' is not an XLA flag"),
    ],
)
def test_device_settings_one_line_errors(env, argv, message, monkeypatch, tmp_path, capsys):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    spec = spec_file_for(tmp_path)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), *argv]) == 2
    assert message in err_line(capsys) and not (tmp_path / "o").exists()


def test_more_devices_than_cores_is_a_warning():
    n = len(os.sched_getaffinity(0)) + 3
    code = (
        "import warnings, sys; from nwmr_jax.cli import set_cpu_devices\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        f"    warnings.simplefilter('always'); set_cpu_devices({n})\n"
        "import jax; print(jax.device_count(), w[0].message)"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "NWMR_CPU_DEVICES")}
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.startswith(f"{n} {n} CPU devices on"), out.stderr


# --- 4. silent no-ops and odd corners ---------------------------------------------------------


def test_warnings_for_what_does_nothing(tmp_path):
    with pytest.warns(NwmrWarning, match=r"faults\.0\.t_on = 10: not before sim.horizon = 5"):
        table = {"scheme": "kanayama", "sim": {"horizon": 5.0}, "metrics": {"t_settle": 1.0}}
        config.from_table({**table, "faults": [{"t_on": 10.0}]}, "c")
    empty = write(tmp_path / "empty.toml", "")
    with pytest.warns(NwmrWarning, match="empty.toml: is empty"):
        config.load(empty)


def test_default_t_settle_adapts_to_short_horizons():
    with pytest.warns(NwmrWarning, match=r"default 5 s is not below sim.horizon = 2 s; using 1"):
        cfg = config.from_table({"sim": {"horizon": 2.0}}, "c")
    assert cfg.scenario.metrics.t_settle == 1.0
    with pytest.raises(ConfigError, match="metrics.t_settle = 5.0: must be below"):
        config.from_table({"sim": {"horizon": 2.0}, "metrics": {"t_settle": 5.0}}, "c")


def test_sweep_without_draws_is_refused_in_one_line(tmp_path, capsys):
    text = spec_text().split("[[draw]]")[0] + "[plots]\nmetrics = ['pos_rmse']\n"
    spec = write(tmp_path / "nodraw.toml", text)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert "has no [[draw]]" in err_line(capsys) and not (tmp_path / "o").exists()


def test_override_errors_name_the_spec_and_the_full_key_path():
    table = {"base": KIN, "override": {"sim": {"horizn": 1.0}}}
    with pytest.raises(ConfigError, match=r"^s\.toml: override\.sim\.horizn: unknown key"):
        spec_from_table(table, "s.toml", ".")
    table = {"base": KIN, "override": {"initial": {"dx": math.inf}}}
    with pytest.raises(ConfigError, match=r"^s\.toml: override\.initial\.dx = inf: must be"):
        spec_from_table(table, "s.toml", ".")


def test_plot_on_damaged_files_is_one_line(spec_file, tmp_path, capsys):
    out = tmp_path / "p"
    sw.sweep_folder(load_spec(spec_file), out, progress=False)
    (out / "manifest.json").write_text("{ not json")
    assert main(["plot", str(out)]) == 2
    assert "manifest.json: cannot be read" in err_line(capsys)
    sw.sweep_folder(load_spec(spec_file), out, progress=False)
    man = json.loads((out / "manifest.json").read_text())
    (out / "draws.parquet").write_bytes(b"PAR1 garbage")
    man["files"]["draws.parquet"] = outdir.sha256(out / "draws.parquet")
    (out / "manifest.json").write_text(json.dumps(man))
    assert main(["plot", str(out)]) == 2
    assert "draws.parquet: cannot be read" in err_line(capsys)


def test_keys_readme_on_bad_files(tmp_path, capsys):
    (tmp_path / "bin.md").write_bytes(b"\xff\xfe\x00binary")
    for arg, msg in (("missing.md", "no such file"), (".", "is a directory"),
                     ("bin.md", "not valid Markdown (not UTF-8 text)")):  # fmt: skip
        assert main(["keys", "--write", str(tmp_path / arg)]) == 2
        assert msg in err_line(capsys)


def test_plot_metrics_can_name_observer_metrics():
    table = {
        "base": F8,
        "schemes": ["kanayama_pi_fo"],
        "plots": {"metrics": ["dv_est_rms"]},
        "override": {"sim": {"horizon": 1.0}, "metrics": {"t_settle": 0.5}},
        "draw": [{"key": "initial.dx", "dist": "uniform", "low": 0.0, "high": 0.1}],
    }
    assert spec_from_table(table, "s.toml", ".").plot_metrics == ("dv_est_rms",)
    table["schemes"] = ["kanayama_pi_fo", "kanayama_pi"]  # no estimate: no figure for it
    with pytest.raises(ConfigError, match="plots.metrics.0 = 'dv_est_rms': unknown metric"):
        spec_from_table(table, "s.toml", ".")


def test_signals_deferred_holds_a_signal_until_the_block_ends():
    """The tuned.toml + history.csv pair is written inside `results.signals_deferred`: a
    SIGTERM sent in the block is delivered after it, never between the two files."""
    import os

    from nwmr_jax.results import signals_deferred

    seen = []
    old = signal.signal(signal.SIGTERM, lambda s, f: seen.append("handled"))
    try:
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            seen.append("first file")
            seen.append("second file")
        seen.append("after")
    finally:
        signal.signal(signal.SIGTERM, old)
    assert seen == ["first file", "second file", "handled", "after"]
