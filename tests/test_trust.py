"""Trust, second round (issue 20): one study per folder, readers that verify, no perfect
scores for diverged runs, signals and full disks, plugins that fail early, silent cases.

Every test here fails on the code before issue 20. Sweeps are tiny (kinematic plant, 20
steps, one scheme) and share one folder per module; subprocesses only where the behaviour is
the process's (a signal, an abort of XLA).
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nwmr_jax import compare, config, outdir, results
from nwmr_jax import sweep as sw
from nwmr_jax.cli import main
from nwmr_jax.schemes import SCHEMES
from nwmr_jax.specs import ConfigError, NwmrWarning
from nwmr_jax.sweep_spec import load_spec, spec_from_table

ROOT = Path(__file__).resolve().parents[1]
KIN = ROOT / "configs" / "circle_kinematic.toml"
FO = ROOT / "configs" / "ch2_fo.toml"

SPEC = """
base = "kin.toml"
schemes = ["kanayama"]
n_draws = 12
seed = 3
chunk = 4
bootstrap = 0
[override]
sim = { dt = 0.01, horizon = 0.2, record_every = 1 }
metrics = { t_settle = 0.1 }
faults = []
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.2
high = 0.2
[plots]
metrics = ["pos_rmse"]
"""


RUN = """scheme = "kanayama"
sim = { dt = 0.01, horizon = 0.1, record_every = 1 }
metrics = { t_settle = 0.05 }
reference = { kind = "circle" }
"""


def run_config(tmp_path: Path, extra: str = "") -> Path:
    f = tmp_path / "run.toml"
    f.write_text(RUN + extra)
    return f


def one_line(capsys, prefix: str = "error: ") -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(prefix), err
    return err


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """A finished sweep (figures and report), run from its own working directory with the
    spec and its base given relative to it, as a user types them."""
    root = tmp_path_factory.mktemp("study")
    (root / "spec").mkdir()
    shutil.copy(KIN, root / "spec" / "kin.toml")
    (root / "spec" / "tiny.toml").write_text(SPEC)
    here = os.getcwd()
    os.chdir(root)
    try:
        argv = ["sweep", "spec/tiny.toml", "--out", "out", "--no-progress", "--devices", "1"]
        assert main(argv) == 0
    finally:
        os.chdir(here)
    return root / "out"


def copy_of(study: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(study, dst)
    return dst


# --- 1. readers verify before they trust a file ----------------------------------------------


def test_report_refuses_damage_in_one_line(study, tmp_path, capsys):
    out = copy_of(study, tmp_path)
    text = (out / "summary.csv").read_text()
    (out / "summary.csv").write_text(text[: len(text) // 3])  # cut to a third
    assert main(["report", str(out)]) == 2
    assert "summary.csv is not the file manifest.json was written with" in one_line(capsys)
    shutil.copy(study / "summary.csv", out / "summary.csv")
    (out / "draws.parquet").unlink()
    assert main(["report", str(out)]) == 2
    assert "draws.parquet is missing, but manifest.json lists it" in one_line(capsys)
    shutil.copy(study / "draws.parquet", out / "draws.parquet")
    (out / "manifest.json").write_text((study / "manifest.json").read_text()[:200])
    assert main(["report", str(out)]) == 2
    assert "manifest.json: cannot be read" in one_line(capsys)


def test_report_leaves_out_stray_files_and_odd_names(study, tmp_path, capsys):
    out = copy_of(study, tmp_path)
    (out / "stray.csv").write_bytes(b'a,b\n"1,2\n\xff\x00')  # unreadable, not the study's
    odd = os.fsdecode(b"dist_\xff.png")  # a figure name that is not UTF-8
    shutil.copy(out / "dist_pos_rmse.png", out / odd)
    assert main(["report", str(out)]) == 0
    err = capsys.readouterr().err
    assert "not in the report: stray.csv (manifest.json does not list them)" in err
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "dist_\ufffd.png" in html and "stray.csv" not in html


def test_report_from_another_directory_keeps_the_base_scenario(study, tmp_path, monkeypatch):
    out = copy_of(study, tmp_path)
    monkeypatch.chdir(tmp_path)  # neither spec/tiny.toml nor kin.toml resolve from here
    assert main(["report", str(out)]) == 0
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "base scenario (kin.toml)" in html and "[reference]" in html


def test_resume_warns_about_a_deleted_chunk(tmp_path):
    spec_dir = tmp_path / "spec"
    spec_dir.mkdir()
    shutil.copy(KIN, spec_dir / "kin.toml")
    (spec_dir / "tiny.toml").write_text(SPEC)
    spec, out = load_spec(spec_dir / "tiny.toml"), tmp_path / "r"
    assert sw.sweep_folder(spec, out, progress=False, stop_after=2) is None
    (out / "chunks" / "chunk_000000.parquet").unlink()
    with pytest.warns(NwmrWarning, match=r"chunk_000000.parquet: missing, though chunks/sweep"):
        man = sw.sweep_folder(spec, out, progress=False, resume=True)
    assert man["chunks_run"] == 2  # the deleted chunk 0 and the never-run chunk 2


# --- 2. one study per folder -----------------------------------------------------------------


def fake_comparison(study: Path, out: Path) -> None:
    """What a finished tuned comparison leaves (two sweep folders, its own files)."""
    for kind in ("default", "tuned"):
        shutil.copytree(study, out / kind)
    (out / "comparison.csv").write_text("kind,scheme\nscheme,kanayama\n")
    (out / "tuned_gains.toml").write_text("[scheme_override.kanayama.gains]\nk_x = 3.0\n")
    (out / "manifest.json").write_text(json.dumps({"kind": "comparison", "tuned_gains": {}}))
    (out / "mine.txt").write_text("the user's own file")


def test_a_plain_sweep_removes_a_tuned_comparison(study, tmp_path):
    out = tmp_path / "cmp"
    fake_comparison(study, out)
    (out / "default" / "notes.txt").write_text("kept: nwmr did not write it")
    spec = load_spec(study.parent / "spec" / "tiny.toml")
    with pytest.warns(NwmrWarning, match="removed what an earlier tuned comparison left there"):
        sw.sweep_folder(spec, out, progress=False)
    left = sorted(p.name for p in out.iterdir())
    assert left == sorted([*sw.DATA_FILES, "manifest.json", "chunks", "default", "mine.txt"])
    assert sorted(p.name for p in (out / "default").iterdir()) == ["notes.txt"]
    assert main(["report", str(out)]) == 0
    assert "comparison.csv" not in (out / "report.html").read_text()


def test_an_interrupted_tuned_comparison_leaves_nothing_of_the_old_one(
    study, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "cmp"
    fake_comparison(study, out)
    spec_file = study.parent / "spec" / "tuned.toml"
    tune = "[tune]\nn_draws = 2\nseed = 11\nobjective = { pos_iae = 1.0 }\n"
    tune += 'optimizer = { name = "adam", steps = 1 }\n'
    tune += '[tune.gains]\nkanayama = [{ key = "gains.k_x" }]\n'
    spec_file.write_text(SPEC.replace("[plots]", tune + "[plots]"))

    def interrupted(*a, **k):
        raise KeyboardInterrupt  # Ctrl-C while the first scheme is tuned

    monkeypatch.setattr(compare.T, "tune", interrupted)
    argv = ["sweep", str(spec_file), "--out", str(out), "--seed", "9", "--no-progress"]
    assert main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("interrupted: ") and "--resume" not in err
    assert "holds no finished tuned comparison" in err
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]


def test_every_written_name_is_in_the_one_list():
    """The files the writers name are in outdir.STUDIES (a worst-case search's and a Sobol
    study's folders are checked name by name in test_worst.py and test_sobol.py)."""
    from nwmr_jax.cli import run as run_cmd

    names = {k: set(fp.files) for k, fp in outdir.STUDIES.items()}
    assert set(sw.RESULT_FILES) <= names["sweep"]
    assert set(run_cmd.FILES) <= names["run"]


def test_a_lock_that_is_a_folder_is_one_line(tmp_path, capsys):
    out = tmp_path / "o"
    (out / outdir.LOCK).mkdir(parents=True)
    assert main(["run", str(run_config(tmp_path)), "--out", str(out)]) == 2
    assert f"{out / outdir.LOCK}: is a folder" in one_line(capsys)


# --- 3. a diverged run has no metric values ---------------------------------------------------


def test_diverged_metrics_are_nan_in_run_and_sweep(study, tmp_path, capsys):
    out = tmp_path / "run"
    cfg = run_config(tmp_path, "[initial]\ndx = 1e6\n")  # out of bounds from the start
    assert main(["run", str(cfg), "--out", str(out), "--no-plot"]) == 0
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    assert m["diverged"] is True
    assert {m[k] for k in ("pos_rmse", "pos_max", "effort", "x_e_iae")} == {"nan"}
    capsys.readouterr()
    table = spec_from_table(
        {
            **config.read_toml(study.parent / "spec" / "tiny.toml"),
            "base": str(KIN),
            "draw": [{"key": "initial.dx", "dist": "choice", "values": [0.0, 1e6]}],
        },
        "s.toml",
    )
    res = sw.run_sweep(table, progress=False)
    bad = res.draws[res.draws.diverged]
    assert 0 < len(bad) < len(res.draws)
    assert bad[["pos_rmse", "pos_max", "effort"]].isna().all().all()
    row = res.summary.set_index("metric").loc["pos_rmse"]
    assert row.n_diverged == len(bad) and row.failure_rate == len(bad) / len(res.draws)
    assert np.isfinite(row["mean"])  # over the draws that did not diverge


def test_masked_keeps_the_flag_and_the_scenario():
    from nwmr_jax.diverged import masked

    m = masked(
        {
            "pos_rmse": np.array([0.1, 0.0]),
            "det_onset": np.array([1.0, 2.0]),
            "det_dv_window": np.array([2.0, 2.0]),
            "det_dv_delay": np.array([0.3, 0.0]),
            "diverged": np.array([False, True]),
        }
    )
    assert np.isnan(m["pos_rmse"][1]) and m["pos_rmse"][0] == 0.1
    assert np.isnan(m["det_dv_delay"][1]) and m["det_onset"].tolist() == [1.0, 2.0]
    assert m["det_dv_window"].tolist() == [2.0, 2.0]


# --- 4. signals, full disks, closed pipes ------------------------------------------------------


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["PYTHONPATH"] = str(ROOT)
    return env


# `nwmr` itself (cli.entry) with an exit handler that says whether Python's shutdown ran
EXIT_PROBE = (
    "import atexit, sys; atexit.register(lambda: print('shutdown ran', file=sys.stderr)); "
    "from nwmr_jax import cli; sys.argv[0] = 'nwmr'; "
    "getattr(cli, 'entry', lambda: sys.exit(cli.main()))()"
)


def test_sigterm_during_reproduce_exits_130_not_sigsegv(tmp_path):
    """SIGTERM while XLA compiles (JAX_LOG_COMPILES marks the end of the lowering, just
    before a compile of seconds). jaxlib's wait for the compile is interruptible and the
    compile goes on in the CPU client's thread pool; before the fix Python's shutdown then
    freed the client (its final garbage collection: ~PjRtClient destroys the devices, then
    joins the pool), the compile ended in PjRtLoadedExecutable::Create on a freed device:
    SIGSEGV after the interrupt line (1 in 3 runs of this test on the code before, by
    timing). An interrupted `nwmr` ends with os._exit, so the shutdown that crashed does not
    run at all: that is checked too ('shutdown ran' would be printed), whatever the timing."""
    out = tmp_path / "r"
    argv = ["reproduce", "ch2", "--out", str(out), "--horizon", "0.05", "--no-plot"]
    env = {**_env(), "JAX_LOG_COMPILES": "1"}
    cmd = [sys.executable, "-c", EXIT_PROBE, *argv, "--no-report"]
    p = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    for line in p.stderr:
        if line.startswith("Finished jaxpr to MLIR module conversion"):  # XLA compiles now
            break
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    rest = p.stderr.read()
    p.wait(timeout=90)
    assert p.returncode == 130, (p.returncode, rest)
    assert "Traceback" not in rest and "Fatal Python error" not in rest
    assert "shutdown ran" not in rest
    last = rest.strip().splitlines()[-1]
    assert last.startswith("interrupted: ") and f"nwmr reproduce ch2 --out {out}" in last
    assert not (out / outdir.LOCK).exists() and not (out / "manifest.json").exists()


def test_a_signal_after_the_command_is_done_ends_with_its_status():
    """A SIGTERM while Python shuts down after `main` has returned is ignored, and the process
    ends with the command's status. Sent here from an exit handler. The disposition matters
    after the last Python code too: Python's signal finalization puts SIG_DFL back for every
    signal that has a Python handler, not for an ignored one, and jax's client is destroyed
    after it; before, a SIGTERM there killed the process (-15: the campaign's
    `report: SIGTERM` and `run: SIGTERM` cases, the signal arriving just as the command
    finished). So the exit handler also reports the disposition: SIG_IGN."""
    probe = (
        "import atexit, os, signal, sys, time\n"
        "def kill():\n"
        "    ign = signal.getsignal(signal.SIGTERM) is signal.SIG_IGN\n"
        "    print('SIGTERM', ign, file=sys.stderr)\n"
        "    os.kill(os.getpid(), signal.SIGTERM); time.sleep(0.3)\n"
        "atexit.register(kill)\n"
        "from nwmr_jax import cli; sys.argv[0] = 'nwmr'; cli.entry()\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", probe, "list"], env=_env(), capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, (p.returncode, p.stderr)
    assert "SIGTERM True" in p.stderr, p.stderr
    assert "kanayama" in p.stdout and "Traceback" not in p.stderr


def test_an_interrupt_in_a_gc_callback_is_sent_again_not_raised(monkeypatch):
    """jax's gc callback runs at every collection; a KeyboardInterrupt raised there was
    printed as "Exception ignored in: <function _xla_gc_callback ...>" with a traceback (seen
    on SIGTERM during `nwmr report` and `nwmr plot`) and swallowed."""
    import gc

    from nwmr_jax import cli

    sent = []
    monkeypatch.setattr(cli, "_send_again", lambda signum, delay: sent.append((signum, delay)))

    def callback(phase, info):
        cli._interrupt(signal.SIGTERM, sys._getframe())

    gc.callbacks.append(callback)
    try:
        gc.collect()
    finally:
        gc.callbacks.remove(callback)
    assert sent and set(sent) == {(signal.SIGTERM, 0.05)}  # both phases: start and stop
    with pytest.raises(KeyboardInterrupt):  # anywhere else it interrupts, as before
        cli._interrupt(signal.SIGTERM, sys._getframe())
    assert sent[-1] == (signal.SIGTERM, 1.0)


def test_unknown_xla_flag_leaves_no_folder_and_no_lock(tmp_path):
    out = tmp_path / "x"
    env = {**_env(), "XLA_FLAGS": "--xla_no_such_flag_at_all=1"}
    cmd = [sys.executable, "-m", "nwmr_jax.cli", "run", str(KIN), "--out", str(out)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "xla_no_such_flag_at_all" in p.stderr
    assert not out.exists()  # XLA aborted before the folder was made or locked


def _tmpfs(path: Path, size: str) -> bool:
    """Mount a tmpfs of `size` at `path` where this process may (root); else False."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)  # fmt: skip
    return r.returncode == 0


@pytest.fixture
def full_disk(tmp_path, monkeypatch):
    """A folder on a full disk: a tmpfs with room for the lock (one 4 KiB page) and nothing
    more, or, where no tmpfs can be mounted, a writer that fails with ENOSPC."""
    disk = tmp_path / "disk"
    if _tmpfs(disk, "8k"):
        (disk / "filler").write_bytes(b"\0" * 4096)
        yield disk
        subprocess.run(["umount", "-l", str(disk)], check=False)
        return
    real = results.atomic_write

    def full(path, write):
        if Path(path).name != outdir.LOCK and str(disk) in str(path):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, write)

    monkeypatch.setattr(results, "atomic_write", full)
    yield disk


def test_full_disk_sweep_and_tune_are_one_line(study, full_disk, capsys, monkeypatch):
    spec = study.parent / "spec" / "tiny.toml"
    out = full_disk / "s"
    argv = ["sweep", str(spec), "--out", str(out), "--no-progress", "--devices", "1"]
    assert main(argv) == 1
    err = one_line(capsys)
    assert f"{out}/chunks/sweep.json: cannot write (" in err and "disk is full" in err
    assert "--resume" in err and not (out / "manifest.json").exists()
    assert not (out / outdir.LOCK).exists()
    tune = study.parent / "tune.toml"  # not on the full disk
    tune.write_text(
        f'base = "{KIN}"\nscheme = "kanayama"\nheldout_draws = 0\n[override]\n'
        "sim = { dt = 0.01, horizon = 0.2 }\nmetrics = { t_settle = 0.1 }\nfaults = []\n"
        '[[gain]]\nkey = "gains.k_x"\n[objective]\npos_ise = 1.0\n'
        '[optimizer]\nname = "adam"\nsteps = 2\ntol = 0.0\n'
    )
    argv = ["tune", str(tune), "--out", str(full_disk / "t"), "--no-progress", "--no-plot"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[0].startswith("warning: ") and "tuned.toml" in err[0]
    assert err[1].startswith("error: ") and "none is on disk): gains.k_x = " in err[1]
    k_x = float(err[1].split("gains.k_x = ")[1].split(";")[0])
    assert math.isfinite(k_x) and k_x > 0


def test_failed_figures_leave_verified_results(study, tmp_path, capsys, monkeypatch):
    import matplotlib.figure

    def no_space(self, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", no_space)
    spec, out = study.parent / "spec" / "tiny.toml", tmp_path / "f"
    argv = ["sweep", str(spec), "--out", str(out), "--no-progress", "--devices", "1"]
    assert main(argv) == 1
    err = one_line(capsys)
    assert f"{out}/dist_pos_rmse.png: cannot write (No space left on device)" in err
    assert "verified by manifest.json" in err and f"nwmr plot {out}" in err
    assert len(sw.SweepResult.read(out).draws) == 12  # verified
    assert not list(out.glob("*.png")) and not list(out.glob(".*.tmp"))


def test_closed_or_full_stdout(monkeypatch, capsys):
    r, w = os.pipe()
    os.close(r)  # `nwmr keys | head -n 0`: the reader is gone
    monkeypatch.setattr(sys, "stdout", os.fdopen(w, "w"))
    assert main(["keys"]) == 1
    assert capsys.readouterr().err == ""  # nothing to say, and no traceback
    monkeypatch.setattr(sys, "stdout", open("/dev/full", "w"))  # noqa: SIM115
    assert main(["list"]) == 1
    assert "error: <stdout>: cannot write (No space left on device)" in one_line(capsys)


# --- 5. plugins fail when loaded, in one line ---------------------------------------------------

PLUGIN = """
import jax.numpy as jnp
import nwmr_jax as nw
from nwmr_jax.controllers.kinematic import KanayamaGains

def init(gains, ctx):
    return ()

def step({args}):
    v, w = ctx.limits.clip(ctx.ref.v, ctx.ref.w)
{body}
nw.register(nw.Scheme("{name}", "kinematic", KanayamaGains, init, step, "a plugin"))
"""
FULL = "gains, cstate, ctx"


@pytest.mark.parametrize(
    ("name", "args", "body", "message"),
    [
        ("bad_sig", FULL.replace("cstate, ", ""), "    return (), nw.Command(v, w, v, w), {}",
         "step must take (gains, cstate, ctx)"),
        ("bad_struct", FULL, "    return cstate, (v, w)",
         "step must return (cstate, Command(u1, u2, v_c, w_c), {name: estimate})"),
        ("bad_carry", FULL, "    return (v,), nw.Command(v, w, v, w), {}",
         "carry input and carry output must have the same pytree structure"),
        ("bad_float", FULL, "    v = v * (float(ctx.meas.x) > 0)\n    return cstate, "
         "nw.Command(v, w, v, w), {}", "uses a traced value as a Python value"),
        ("bad_exit", FULL, "    return 0\nimport sys\nsys.exit(3)", "calls sys.exit(3)"),
    ],
)  # fmt: skip
def test_bad_plugins_are_one_line_when_loaded(name, args, body, message, tmp_path, capsys):
    f = tmp_path / f"{name}.py"
    f.write_text(PLUGIN.format(args=args, body=body, name=name))
    before = dict(SCHEMES)
    assert main(["list", "--plugin", str(f)]) == 2
    err = one_line(capsys)
    assert err.startswith(f"error: --plugin {f}: ") and message in err, err
    if name != "bad_exit":
        assert f"scheme {name!r}" in err
    if name == "bad_float":
        assert f"at {f}:" in err  # the plugin's own line
    assert SCHEMES == before  # nothing of the broken plugin stays registered


# --- 6. silent or misleading ------------------------------------------------------------------


def test_silent_settings_warn_or_refuse(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    with pytest.warns(NwmrWarning, match=r"empty.toml: is empty: every key but those --set"):
        config.load(empty, {"sim.horizon": 10.0})
    with pytest.raises(ConfigError, match=r"sensors.ticks = 100.5: must be a whole number"):
        config.from_table({"scheme": "kanayama_pi", "sensors": {"ticks": 100.5}}, "c.toml")
    table = {"scheme": "kanayama_pi_fo", "sim": {"horizon": 2.0}, "metrics": {"t_settle": 1.0}}
    table["detection"] = {"dv": {"t_start": 5.0}}
    with pytest.warns(NwmrWarning, match=r"detection.dv.t_start = 5: not before the last sample"):
        config.from_table(table, "c.toml")
    det = {"base": str(FO), "override": {"detection": {"dv": {}}}}
    det["draw"] = [{"key": "detection.dv.threshold", "dist": "uniform", "low": 0.01, "high": 1}]
    with pytest.raises(ConfigError, match=r"the \[detection\] settings cannot be drawn; the ROC"):
        spec_from_table(det, "s.toml", ".")
    ticks = {"base": str(FO), "draw": [{"key": "sensors.ticks", "dist": "uniform", "low": 100,
                                         "high": 200}]}  # fmt: skip
    with pytest.raises(ConfigError, match=r"sensors.ticks must be a whole number of ticks"):
        spec_from_table(ticks, "s.toml", ".")


def test_reproduce_refuses_a_horizon_below_one_sample(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["reproduce", "ch2", "--out", str(out), "--horizon", "0.0005"]) == 2
    assert "--horizon 0.0005: shorter than one recorded sample of ch2_fo.toml" in one_line(capsys)
    assert not out.exists()
