"""The trust campaign: bad inputs, interrupts, damaged, foreign and full folders, plugins,
signals and environment, tried on `nwmr` as a careful user would (not run by CI).

    python tools/trust_campaign.py [--only SUBSTRING] [--json FILE] [--keep DIR]

Every case runs the installed `nwmr` (or `python -m nwmr_jax.cli`) in a subprocess on tiny
studies (kinematic plant, tens of steps) and checks what a user sees: the exit status, one
`error: ...` line naming the file where one is due, no traceback, no segmentation fault, one
`interrupted: ...` line and status 130 after SIGINT or SIGTERM, and what the folder holds
afterwards (no lock left, no two studies mixed, results that verify). Cases are grouped as
issue 11's first campaign (`first`) and issue 20's second (`second`); the summary gives the
passes per group. Full-disk cases mount a small tmpfs and need root (they are reported as
skipped otherwise). About 15 minutes on 2 shared cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KIN = ROOT / "configs" / "circle_kinematic.toml"
FO = ROOT / "configs" / "ch2_fo.toml"
NWMR = [sys.executable, "-m", "nwmr_jax.cli"]


# --- running nwmr ------------------------------------------------------------------------------


@dataclasses.dataclass
class Run:
    rc: int
    out: str
    err: str

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.err.splitlines() if ln.strip()]

    def clean(self) -> bool:
        bad = ("Traceback", "Fatal Python error", "Segmentation fault", "core dumped")
        return not any(b in self.err or b in self.out for b in bad)

    def errors(self) -> list[str]:
        """stderr without warnings and progress lines (indented: `  ch2_fo.toml as ...`)."""
        return [ln for ln in self.lines if not ln.startswith(("warning: ", "  "))]

    def one_error(self, *words: str) -> bool:
        e = self.errors()
        return (
            self.clean()
            and len(e) == 1
            and e[0].startswith("error: ")
            and all(w in e[0] for w in words)
        )

    def interrupted(self, *words: str) -> bool:
        e = [ln for ln in self.lines if not ln.startswith(("warning: ", "  "))]
        return (
            self.rc == 130
            and self.clean()
            and bool(e)
            and e[-1].startswith("interrupted: ")
            and all(w in e[-1] for w in words)
        )

    def __str__(self) -> str:
        tail = " | ".join(self.lines[-3:])
        return f"rc={self.rc} stderr: {tail[:400]}"


def env_for(extra: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "NWMR_CPU_DEVICES")}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra or {})
    return env


def nwmr(*args, env: dict | None = None, cwd=None, timeout: float = 600, stdout=None) -> Run:
    p = subprocess.run(
        [*NWMR, *map(str, args)],
        env=env_for(env),
        cwd=cwd,
        stdout=subprocess.PIPE if stdout is None else stdout,
        stderr=subprocess.PIPE,
        text=True,
        timeout=timeout,
    )
    return Run(p.returncode, p.stdout or "", p.stderr)


def interrupt(
    args, when: Callable[[subprocess.Popen, list[str]], bool], sig=signal.SIGINT, env=None,
    delay: float = 0.0, timeout: float = 600,
) -> Run:  # fmt: skip
    """Start nwmr, send `sig` once `when(proc, stderr lines so far)` holds (checked per
    stderr line and every 0.1 s), return what it did."""
    p = subprocess.Popen(
        [*NWMR, *map(str, args)], env=env_for(env), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines: list[str] = []
    import threading

    def reader():
        for line in p.stderr:
            lines.append(line)

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    t0 = time.monotonic()
    while p.poll() is None and not when(p, lines):
        if time.monotonic() - t0 > timeout:
            break
        time.sleep(0.05)
    time.sleep(delay)
    if p.poll() is None:
        p.send_signal(sig)
    out = p.stdout.read()
    p.wait(timeout=timeout)
    t.join(timeout=10)
    return Run(p.returncode, out, "".join(lines))


def exists(path: Path):
    return lambda p, lines: path.exists()


def marker(text: str):
    return lambda p, lines: any(text in ln for ln in lines)


# --- specs and fixtures -------------------------------------------------------------------------


def sweep_spec(n_draws=12, seed=3, chunk=4, extra="", schemes='["kanayama"]', horizon=0.2):
    return f"""
base = "{KIN}"
schemes = {schemes}
n_draws = {n_draws}
seed = {seed}
chunk = {chunk}
bootstrap = 0
[override]
sim = {{ dt = 0.01, horizon = {horizon}, record_every = 1 }}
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


TUNED = """
[tune]
n_draws = 2
seed = 11
objective = { pos_iae = 1.0 }
optimizer = { name = "adam", steps = 2, learning_rate = 0.05 }
[tune.gains]
kanayama = [{ key = "gains.k_x" }]
"""

TUNE = f"""base = "{KIN}"
scheme = "kanayama"
heldout_draws = 8
[override]
sim = {{ dt = 0.01, horizon = 0.3 }}
metrics = {{ t_settle = 0.1 }}
faults = []
[[gain]]
key = "gains.k_x"
[objective]
pos_ise = 1.0
[optimizer]
name = "adam"
learning_rate = 0.05
steps = 3
tol = 0.0
"""

LONG_TUNE = TUNE.replace("steps = 3", "steps = 100000")

RUN = """scheme = "kanayama"
sim = { dt = 0.01, horizon = 0.2, record_every = 1 }
metrics = { t_settle = 0.1 }
reference = { kind = "circle" }
"""

PLUGIN = """
import jax.numpy as jnp
import nwmr_jax as nw
from nwmr_jax.controllers.kinematic import KanayamaGains

def init(gains, ctx):
    return ()

def step({args}):
    v, w = ctx.limits.clip(ctx.ref.v, ctx.ref.w)
{body}
nw.register(nw.Scheme("{name}", "kinematic", KanayamaGains, init, step, "a plugin"){over})
"""
FULL = "gains, cstate, ctx"
GOOD_BODY = "    return cstate, nw.Command(v, w, v, w), {}"


class Fixtures:
    """Specs, configs and finished studies every case copies from (built once)."""

    def __init__(self, root: Path):
        self.root = root
        self.d = root / "inputs"
        self.d.mkdir(parents=True)
        self.tiny = self.write("tiny.toml", sweep_spec())
        self.tiny9 = self.write("tiny9.toml", sweep_spec(seed=9))
        self.long = self.write("long.toml", sweep_spec(n_draws=400, chunk=2))
        self.tuned = self.write("tuned.toml", sweep_spec().replace("[plots]", TUNED + "[plots]"))
        self.long_tuned = self.write(
            "long_tuned.toml",
            sweep_spec(n_draws=400, chunk=2).replace(
                "[plots]", TUNED.replace("steps = 2", "steps = 30") + "[plots]"
            ),
        )
        self.tune = self.write("tune.toml", TUNE)
        self.long_tune = self.write("long_tune.toml", LONG_TUNE)
        self.run = self.write("run.toml", RUN)
        # long enough to be interrupted 2 s in also when the compile comes from the cache
        # (60000 steps ran in 1.2 s then, 600000 in about 3 s, and the SIGTERM case found the
        # run finished)
        long_run = RUN.replace(
            "horizon = 0.2, record_every = 1", "horizon = 60000, record_every = 1000"
        )
        self.long_run = self.write("long_run.toml", long_run)
        self._sweep = self._tune = self._cmp = self._repro = None

    def write(self, name: str, text: str) -> Path:
        p = self.d / name
        p.write_text(text)
        return p

    def finished(self, kind: str) -> Path:
        """A finished study of `kind` (sweep, tune, comparison, reproduce), made once."""
        cache = self.root / "finished" / kind
        if not cache.exists():
            args = {
                "sweep": ["sweep", self.tiny, "--out", cache, "--no-progress"],
                "tune": ["tune", self.tune, "--out", cache, "--no-progress"],
                "comparison": ["sweep", self.tuned, "--out", cache, "--no-progress"],
                "reproduce": ["reproduce", "ch2", "--out", cache, "--horizon", "0.05"],
            }[kind]
            r = nwmr(*args)
            if r.rc != 0:
                raise RuntimeError(f"fixture {kind} failed: {r}")
        return cache

    def copy(self, kind: str, dst: Path) -> Path:
        shutil.copytree(self.finished(kind), dst)
        return dst


# --- the cases ----------------------------------------------------------------------------------


@dataclasses.dataclass
class Case:
    group: str  # "first" (issue 11's classes) or "second" (issue 20's)
    name: str
    fn: Callable[[Fixtures, Path], tuple[bool, str]]


CASES: list[Case] = []


def case(group: str, name: str):
    def deco(fn):
        CASES.append(Case(group, name, fn))
        return fn

    return deco


def verdict(ok: bool, run: Run | str) -> tuple[bool, str]:
    return bool(ok), str(run)


def no_lock(out: Path) -> bool:
    return not (out / ".nwmr.lock").exists()


def verifies(out: Path) -> bool:
    """Whether the sweep in `out` reads back against its manifest (SweepResult.read)."""
    code = f"from nwmr_jax.sweep import SweepResult; SweepResult.read({str(out)!r})"
    p = subprocess.run([sys.executable, "-c", code], env=env_for(), capture_output=True)
    return p.returncode == 0


# ---------- first campaign: bad inputs, interrupts, concurrent and damaged outputs ----------

BAD_CONFIGS = {
    "missing file": (None, "no such file"),
    "TOML syntax": ("scheme = \n", "toml.toml"),
    "unknown key": (RUN + "[initial]\ndxx = 1.0\n", "did you mean 'dx'"),
    "horizon inf": (RUN.replace("horizon = 0.2", "horizon = inf"), "must be finite"),
    "horizon 1e300": (RUN.replace("horizon = 0.2", "horizon = 1e300"), "more than a run can"),
    "initial.dx nan": (RUN + "[initial]\ndx = nan\n", "must be finite"),
    "unknown scheme": (RUN.replace('"kanayama"', '"kanayam"'), "kanayama"),
    "negative gain": (RUN + "[gains]\nk_x = -1.0\n", "out of range"),
    "t_off before t_on": (RUN + "[[faults]]\nt_on = 0.1\nt_off = 0.05\nmu_R = 0.1\n", "t_off"),
    "bad record_every": (RUN.replace("record_every = 1", "record_every = 7"), "record_every"),
    "horizon not a multiple": (RUN.replace("horizon = 0.2", "horizon = 0.205"), "whole number"),
    "huge horizon": (RUN.replace("horizon = 0.2", "horizon = 1e6"), "needs about"),
    "sensors.delay fraction": (RUN + "[sensors]\ndelay = 1.5\ndelay_max = 2\n", "whole number"),
    "string for a number": (RUN + '[initial]\ndx = "big"\n', "initial.dx"),
}

for _name, (_text, _word) in BAD_CONFIGS.items():

    def _bad_config(fx, tmp, text=_text, word=_word, name=_name):
        f = tmp / "toml.toml"
        if text is not None:
            f.write_text(text)
        r = nwmr("run", f, "--out", tmp / "o")
        return verdict(r.rc == 2 and r.one_error(word) and not (tmp / "o").exists(), r)

    case("first", f"run: {_name} is one line, nothing written")(_bad_config)


@case("first", "run: --out is a file")
def _(fx, tmp):
    f = tmp / "file"
    f.write_text("x")
    r = nwmr("run", fx.run, "--out", f)
    return verdict(r.rc == 2 and r.one_error("exists and is not a folder"), r)


@case("first", "run: --out under a file")
def _(fx, tmp):
    f = tmp / "file"
    f.write_text("x")
    r = nwmr("run", fx.run, "--out", f / "sub")
    return verdict(r.rc == 2 and r.one_error("cannot write there"), r)


@case("first", "run: --seed out of range")
def _(fx, tmp):
    r = nwmr("run", fx.run, "--out", tmp / "o", "--seed", "-1")
    return verdict(r.rc == 2 and r.one_error("seed = -1", "out of range"), r)


@case("first", "run: --set with a bad key")
def _(fx, tmp):
    r = nwmr("run", fx.run, "--out", tmp / "o", "--set", "initial.dxx=1")
    return verdict(r.rc == 2 and r.one_error("initial.dxx"), r)


@case("first", "run: an empty config warns and runs")
def _(fx, tmp):
    f = tmp / "empty.toml"
    f.write_text("")
    r = nwmr("run", f, "--out", tmp / "o", "--set", "sim.horizon=0.1", "--no-plot")
    return verdict(r.rc == 0 and r.clean() and "is empty" in r.err, r)


@case("first", "run: a window after the horizon warns")
def _(fx, tmp):
    f = fx.write("late.toml", RUN + "[[faults]]\nt_on = 5.0\nmu_R = 0.2\n")
    r = nwmr("run", f, "--out", tmp / "o", "--no-plot")
    return verdict(r.rc == 0 and "never acts" in r.err and r.clean(), r)


SWEEP_BAD = {
    "no [[draw]]": (sweep_spec().split("[[draw]]")[0] + "[plots]\nmetrics=['pos_rmse']\n",
                    "has no [[draw]]"),
    "uniform to inf": (sweep_spec().replace("high = 0.2", "high = inf"), "finite"),
    "override typo": (sweep_spec().replace("horizon = 0.2", "horizn = 0.2"),
                      "override.sim.horizn"),
    "weights all zero": (
        sweep_spec().replace('dist = "uniform"\nlow = -0.2\nhigh = 0.2',
                             'dist = "choice"\nvalues = [0.1, 0.2]\nweights = [0.0, 0.0]'),
        "weights",
    ),
    "normal on a positive key": (
        sweep_spec().replace('key = "initial.dy"\ndist = "uniform"\nlow = -0.2\nhigh = 0.2',
                             'key = "gains.k_x"\ndist = "normal"\nmean = 2.0\nstd = 1.0'),
        "truncnormal",
    ),
    "unknown scheme": (sweep_spec(schemes='["kanayam"]'), "kanayama"),
    "plot metric unknown": (sweep_spec().replace('["pos_rmse"]', '["pos_rmsx"]'), "pos_rmsx"),
    "draw of sim.dt": (sweep_spec().replace('key = "initial.dy"', 'key = "sim.dt"'),
                       "static structure"),
}  # fmt: skip

for _name, (_text, _word) in SWEEP_BAD.items():

    def _bad_sweep(fx, tmp, text=_text, word=_word):
        f = tmp / "s.toml"
        f.write_text(text)
        r = nwmr("sweep", f, "--out", tmp / "o")
        return verdict(r.rc == 2 and r.one_error(word) and not (tmp / "o").exists(), r)

    case("first", f"sweep: {_name} is one line, nothing written")(_bad_sweep)


@case("first", "sweep: 1e15 draws refused in seconds")
def _(fx, tmp):
    grid = '[[draw]]\nkey = "initial.dx"\ndist = "grid"\nlow = -0.1\nhigh = 0.1\nnum = 100000\n'
    grid += grid.replace("initial.dx", "initial.dtheta")
    f = tmp / "big.toml"
    f.write_text(sweep_spec(n_draws=100000, extra=grid))
    t0 = time.monotonic()
    r = nwmr("sweep", f, "--out", tmp / "o")
    return verdict(r.rc == 2 and r.one_error("needs about") and time.monotonic() - t0 < 60, r)


for _flags, _word in (
    (["--chunk", "0"], "--chunk 0"),
    (["--devices", "0"], "--devices 0"),
    (["--n-draws", "0"], "n_draws"),
    (["--seed", str(2**40)], "seed"),
    (["--schemes", "nope"], "nope"),
):

    def _bad_flag(fx, tmp, flags=_flags, word=_word):
        r = nwmr("sweep", fx.tiny, "--out", tmp / "o", *flags)
        return verdict(r.rc == 2 and r.one_error(word), r)

    case("first", f"sweep: {' '.join(_flags)} is one line")(_bad_flag)

for _var, _val, _word in (
    ("NWMR_CPU_DEVICES", "abc", "NWMR_CPU_DEVICES"),
    ("XLA_FLAGS", "oops", "XLA_FLAGS"),
    ("XLA_FLAGS", "--xla_force_host_platform_device_count=two", "integer"),
):

    def _bad_env(fx, tmp, var=_var, val=_val, word=_word):
        r = nwmr("sweep", fx.tiny, "--out", tmp / "o", env={var: val})
        return verdict(r.rc == 2 and r.one_error(word) and not (tmp / "o").exists(), r)

    case("first", f"sweep: {_var}={_val} is one line")(_bad_env)


@case("first", "sweep: more devices than cores is a warning")
def _(fx, tmp):
    n = len(os.sched_getaffinity(0)) + 2
    r = nwmr("sweep", fx.tiny, "--out", tmp / "o", "--no-progress", "--no-plot",
             env={"NWMR_CPU_DEVICES": str(n)})  # fmt: skip
    return verdict(r.rc == 0 and "extra devices only pad" in r.err and r.clean(), r)


@case("first", "sweep: --resume with another seed names the setting")
def _(fx, tmp):
    out = tmp / "o"
    r1 = interrupt(["sweep", fx.long, "--out", out, "--no-progress", "--no-plot"],
                   exists(out / "chunks" / "chunk_000002.parquet"))  # fmt: skip
    r = nwmr("sweep", fx.long, "--out", out, "--resume", "--seed", "4")
    ok = r1.rc == 130 and r.rc == 2 and r.one_error("seed: was 3, now 4")
    return verdict(ok and (out / "chunks" / "chunk_000000.parquet").exists(), r)


@case("first", "sweep: a busy folder names the owner's PID")
def _(fx, tmp):
    out = tmp / "o"
    out.mkdir()
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        import socket

        lock = {"pid": owner.pid, "host": socket.gethostname(), "command": "nwmr sweep x"}
        (out / ".nwmr.lock").write_text(json.dumps(lock))
        r = nwmr("sweep", fx.tiny, "--out", out)
    finally:
        owner.kill()
        owner.wait()
    return verdict(r.rc == 2 and r.one_error(f"PID {owner.pid}"), r)


@case("first", "sweep: a dead owner's lock is taken over")
def _(fx, tmp):
    out = tmp / "o"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    import socket

    lock = {"pid": dead.pid, "host": socket.gethostname(), "command": "nwmr sweep x"}
    (out / ".nwmr.lock").write_text(json.dumps(lock))
    r = nwmr("sweep", fx.tiny, "--out", out, "--no-progress", "--no-plot")
    return verdict(r.rc == 0 and "no longer running" in r.err and no_lock(out), r)


@case("first", "sweep: two sweeps at once into one folder")
def _(fx, tmp):
    out = tmp / "o"
    a = subprocess.Popen([*NWMR, "sweep", str(fx.long), "--out", str(out), "--no-progress"],
                         env=env_for(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)  # fmt: skip
    t0 = time.monotonic()
    while not (out / ".nwmr.lock").exists() and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    r = nwmr("sweep", fx.tiny, "--out", out)
    a.send_signal(signal.SIGINT)
    a.communicate(timeout=120)
    return verdict(r.rc == 2 and r.one_error("busy"), r)


@case("first", "sweep: SIGINT, then --resume equals an uninterrupted run")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["sweep", fx.long, "--out", out, "--no-progress", "--no-plot"],
                  exists(out / "chunks" / "chunk_000003.parquet"))  # fmt: skip
    ok = r.interrupted("--resume") and no_lock(out) and not (out / "draws.parquet").exists()
    r2 = nwmr("sweep", fx.long, "--out", out, "--resume", "--no-progress", "--no-plot")
    r3 = nwmr("sweep", fx.long, "--out", tmp / "fresh", "--no-progress", "--no-plot")
    code = (
        "import pandas as pd, sys; a = pd.read_parquet(sys.argv[1]); "
        "b = pd.read_parquet(sys.argv[2]); pd.testing.assert_frame_equal(a, b)"
    )
    same = subprocess.run(
        [sys.executable, "-c", code, str(out / "draws.parquet"), str(tmp / "fresh/draws.parquet")],
        env=env_for(), capture_output=True,
    ).returncode == 0  # fmt: skip
    return verdict(ok and r2.rc == 0 and r3.rc == 0 and same, f"{r} / {r2}")


@case("first", "sweep: a damaged chunk is recomputed on --resume")
def _(fx, tmp):
    out = tmp / "o"
    interrupt(["sweep", fx.long, "--out", out, "--no-progress", "--no-plot"],
              exists(out / "chunks" / "chunk_000003.parquet"))  # fmt: skip
    c = out / "chunks" / "chunk_000001.parquet"
    c.write_bytes(c.read_bytes()[:-40] + b"\0" * 40)
    r = nwmr("sweep", fx.long, "--out", out, "--resume", "--no-progress", "--no-plot")
    return verdict(r.rc == 0 and "does not match its checksum" in r.err and verifies(out), r)


@case("first", "sweep: SIGTERM is one line and exit 130")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["sweep", fx.long, "--out", out, "--no-progress", "--no-plot"],
                  exists(out / "chunks" / "chunk_000002.parquet"), signal.SIGTERM)  # fmt: skip
    return verdict(r.interrupted("--resume") and no_lock(out), r)


for _what, _damage, _word in (
    ("manifest not JSON", lambda o: (o / "manifest.json").write_text("{ not"), "cannot be read"),
    ("draws from another run", None, "is not the file manifest.json was written with"),
    ("garbage parquet, matching checksum", "garbage", "draws.parquet: cannot be read"),
    ("not a sweep folder", lambda o: shutil.rmtree(o) or o.mkdir(), "has no manifest.json"),
):

    def _plot(fx, tmp, damage=_damage, word=_word):
        out = fx.copy("sweep", tmp / "o")
        if damage is None:
            other = tmp / "other"
            nwmr("sweep", fx.tiny9, "--out", other, "--no-progress", "--no-plot", "--no-report")
            shutil.copy(other / "draws.parquet", out / "draws.parquet")
        elif damage == "garbage":
            (out / "draws.parquet").write_bytes(b"PAR1 garbage")
            code = (
                "import json, sys; from nwmr_jax import outdir; from pathlib import Path; "
                "o = Path(sys.argv[1]); m = json.loads((o / 'manifest.json').read_text()); "
                "m['files']['draws.parquet'] = outdir.sha256(o / 'draws.parquet'); "
                "(o / 'manifest.json').write_text(json.dumps(m))"
            )
            subprocess.run([sys.executable, "-c", code, str(out)], env=env_for(), check=True)
        else:
            damage(out)
        r = nwmr("plot", out)
        return verdict(r.rc == 2 and r.one_error(word), r)

    case("first", f"plot: {_what} is one line")(_plot)


for _arg, _word in (("missing.md", "no such file"), (".", "is a directory"),
                    ("bin.md", "not UTF-8")):  # fmt: skip

    def _keys(fx, tmp, arg=_arg, word=_word):
        (tmp / "bin.md").write_bytes(b"\xff\xfe\x00binary")
        r = nwmr("keys", "--write", tmp / arg)
        return verdict(r.rc == 2 and r.one_error(word), r)

    case("first", f"keys --write {_arg} is one line")(_keys)


@case("first", "tune: --steps 0 is one line")
def _(fx, tmp):
    r = nwmr("tune", fx.tune, "--out", tmp / "o", "--steps", "0")
    return verdict(r.rc == 2 and r.one_error("--steps 0"), r)


@case("first", "tune: an unknown gain is one line")
def _(fx, tmp):
    f = fx.write("badgain.toml", TUNE.replace('key = "gains.k_x"', 'key = "gains.k_q"'))
    r = nwmr("tune", f, "--out", tmp / "o")
    return verdict(r.rc == 2 and r.one_error("gains.k_q"), r)


@case("first", "tune: SIGTERM keeps the best gains, loadable")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["tune", fx.long_tune, "--out", out, "--no-progress", "--no-plot"],
                  exists(out / "history.csv"), signal.SIGTERM, delay=0.5)  # fmt: skip
    check = nwmr("run", out / "tuned.toml", "--out", tmp / "r", "--no-plot",
                 "--set", "sim.horizon=0.2")  # fmt: skip
    return verdict(r.interrupted("tuned.toml") and no_lock(out) and check.rc == 0, r)


@case("first", "tune: SIGINT is one line and exit 130")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["tune", fx.long_tune, "--out", out, "--no-progress", "--no-plot"],
                  exists(out / "history.csv"), signal.SIGINT, delay=0.3)  # fmt: skip
    return verdict(r.interrupted() and no_lock(out), r)


for _args, _word in (
    (["ch9"], "unknown target"),
    (["ch2", "--horizon", "-1"], "--horizon"),
    (["ch2", "--horizon", "inf"], "--horizon inf"),
    (["ch2", "--horizon", "nan"], "--horizon nan"),
    (["ch2", "--horizon", "0.0005"], "shorter than one recorded sample"),
):

    def _repro(fx, tmp, args=_args, word=_word):
        r = nwmr("reproduce", *args, "--out", tmp / "o")
        return verdict(r.rc == 2 and r.one_error(word) and not (tmp / "o").exists(), r)

    case("first", f"reproduce {' '.join(_args)} is one line, nothing written")(_repro)


@case("first", "bench: --out a file is refused before running")
def _(fx, tmp):
    f = tmp / "f"
    f.write_text("x")
    t0 = time.monotonic()
    r = nwmr("bench", "--sizes", "1", "--quick", "--out", f)
    return verdict(r.rc == 2 and r.one_error("not a folder") and time.monotonic() - t0 < 60, r)


@case("first", "bench: --sizes too big is one line")
def _(fx, tmp):
    r = nwmr("bench", "--sizes", "2000000000", "--quick")
    return verdict(r.rc == 2 and r.one_error("needs about"), r)


@case("first", "run: SIGINT is one line and exit 130")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["run", fx.long_run, "--out", out, "--no-plot"], exists(out / ".nwmr.lock"),
                  signal.SIGINT, delay=2.0)  # fmt: skip
    return verdict(r.interrupted() and no_lock(out), r)


# ---------- second campaign: the newer features (issue 20) ----------


@case("second", "report: summary.csv cut to a third is refused")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    t = (out / "summary.csv").read_text()
    (out / "summary.csv").write_text(t[: len(t) // 3])
    r = nwmr("report", out)
    return verdict(r.rc == 2 and r.one_error("summary.csv is not the file"), r)


@case("second", "report: draws.parquet deleted is refused")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    (out / "draws.parquet").unlink()
    r = nwmr("report", out)
    return verdict(r.rc == 2 and r.one_error("draws.parquet is missing"), r)


@case("second", "report: truncated manifest.json is one line")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    (out / "manifest.json").write_text((out / "manifest.json").read_text()[:100])
    r = nwmr("report", out)
    return verdict(r.rc == 2 and r.one_error("manifest.json: cannot be read"), r)


@case("second", "report: a manifest that is a JSON list is one line")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    (out / "manifest.json").write_text("[1, 2]")
    r = nwmr("report", out)
    return verdict(r.rc == 2 and r.one_error("manifest.json"), r)


@case("second", "report: a stray unreadable CSV is left out with a warning")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    (out / "stray.csv").write_bytes(b'a,b\n"1,2\n\xff\x00')
    r = nwmr("report", out)
    return verdict(r.rc == 0 and r.clean() and "not in the report: stray.csv" in r.err, r)


@case("second", "report: a stray unreadable CSV in a folder without manifest is one line")
def _(fx, tmp):
    out = tmp / "o"
    out.mkdir()
    (out / "table.csv").write_bytes(b'a,b\n"1,2\n\xff\x00')
    r = nwmr("report", out)
    return verdict(r.rc in (0, 2) and r.clean() and len(r.errors()) <= 1, r)


@case("second", "report: a PNG with a non-UTF-8 name")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    shutil.copy(out / "dist_pos_rmse.png", out / os.fsdecode(b"dist_\xff.png"))
    r = nwmr("report", out)
    return verdict(r.rc == 0 and r.clean(), r)


@case("second", "report: from another directory keeps the base scenario")
def _(fx, tmp):
    spec_dir = tmp / "w" / "spec"
    spec_dir.mkdir(parents=True)
    shutil.copy(KIN, spec_dir / "kin.toml")
    (spec_dir / "s.toml").write_text(sweep_spec().replace(f'"{KIN}"', '"kin.toml"'))
    r0 = nwmr("sweep", "spec/s.toml", "--out", "out", "--no-progress", "--no-report",
              cwd=tmp / "w")  # fmt: skip
    r = nwmr("report", tmp / "w" / "out", cwd=tmp)
    html = (tmp / "w" / "out" / "report.html").read_text(errors="replace") if r.rc == 0 else ""
    return verdict(r0.rc == 0 and r.rc == 0 and "base scenario (kin.toml)" in html, r)


@case("second", "report: a missing folder is one line")
def _(fx, tmp):
    r = nwmr("report", tmp / "nope")
    return verdict(r.rc == 2 and r.one_error("not a folder"), r)


@case("second", "report: an empty folder is one line")
def _(fx, tmp):
    (tmp / "e").mkdir()
    r = nwmr("report", tmp / "e")
    return verdict(r.rc == 2 and r.one_error("has no manifest.json"), r)


@case("second", "report: a damaged tune history is refused")
def _(fx, tmp):
    out = fx.copy("tune", tmp / "o")
    (out / "history.csv").write_text("step,objective\n0,1.0\n")
    r = nwmr("report", out)
    return verdict(r.rc == 2 and r.one_error("history.csv"), r)


@case("second", "report: a damaged reproduction table is refused")
def _(fx, tmp):
    out = fx.copy("reproduce", tmp / "o")
    (out / "ch2_observers.csv").write_text("observer\nFO\n")
    r = nwmr("report", out)
    return verdict(r.rc == 2 and r.one_error("ch2_observers.csv"), r)


@case("second", "report: a tuned comparison with a damaged sub-manifest is refused")
def _(fx, tmp):
    out = fx.copy("comparison", tmp / "o")
    m = out / "tuned" / "manifest.json"
    m.write_text(m.read_text().replace('"seed"', '"Seed"', 1))
    r = nwmr("report", out)
    return verdict(r.rc == 2 and r.one_error("tuned/manifest.json"), r)


@case("second", "plot: a tuned comparison folder is one line")
def _(fx, tmp):
    out = fx.copy("comparison", tmp / "o")
    r = nwmr("plot", out)
    return verdict(r.rc == 2 and r.one_error("tuned comparison"), r)


@case("second", "API: SweepResult.read of a damaged folder is a ConfigError")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    (out / "paired.csv").write_text("x\n")
    code = (
        "import sys; from nwmr_jax.sweep import SweepResult; from nwmr_jax.specs import "
        "ConfigError\ntry:\n    SweepResult.read(sys.argv[1])\nexcept ConfigError as e:\n"
        "    print('refused', e)"
    )
    p = subprocess.run([sys.executable, "-c", code, str(out)], env=env_for(),
                       capture_output=True, text=True)  # fmt: skip
    return verdict("refused" in p.stdout and "paired.csv" in p.stdout, p.stdout + p.stderr)


def foreign(kind_from: str, args_to, left_out: list[str]):
    """A case: a study of `kind_from` in the folder, then `args_to` (with OUT); nothing of
    the first study is left beside the new one."""

    def fn(fx, tmp):
        out = fx.copy(kind_from, tmp / "o")
        r = nwmr(*[out if a == "OUT" else a for a in args_to(fx)])
        left = [n for n in left_out if (out / n).exists()]
        return verdict(r.rc == 0 and r.clean() and not left, f"{r}; left: {left}")

    return fn


case("second", "a plain sweep into a tuned comparison's folder")(
    foreign(
        "comparison",
        lambda fx: ["sweep", fx.tiny, "--out", "OUT", "--no-progress"],
        ["comparison.csv", "tuned_gains.toml", "default", "tuned"],
    )  # fmt: skip
)
case("second", "a tuned comparison into a plain sweep's folder")(
    foreign(
        "sweep",
        lambda fx: ["sweep", fx.tuned, "--out", "OUT", "--no-progress", "--no-plot"],
        ["draws.parquet", "summary.csv", "chunks", "dist_pos_rmse.png"],
    )  # fmt: skip
)
case("second", "a tune into a sweep's folder")(
    foreign(
        "sweep",
        lambda fx: ["tune", fx.tune, "--out", "OUT", "--no-progress", "--no-plot"],
        ["draws.parquet", "summary.csv", "chunks", "dist_pos_rmse.png"],
    )  # fmt: skip
)
case("second", "a sweep into a tune's folder")(
    foreign(
        "tune",
        lambda fx: ["sweep", fx.tiny, "--out", "OUT", "--no-progress", "--no-plot"],
        ["tuned.toml", "history.csv", "heldout.csv"],
    )  # fmt: skip
)
case("second", "a run into a sweep's folder")(
    foreign(
        "sweep",
        lambda fx: ["run", fx.run, "--out", "OUT", "--no-plot"],
        ["draws.parquet", "manifest.json", "chunks"],
    )  # fmt: skip
)
case("second", "a reproduction into a sweep's folder")(
    foreign(
        "sweep",
        lambda fx: [
            "reproduce",
            "ch2",
            "--out",
            "OUT",
            "--horizon",
            "0.05",
            "--no-plot",
            "--no-report",
        ],
        ["draws.parquet", "summary.csv", "chunks"],
    )  # fmt: skip
)
case("second", "a sweep into a reproduction's folder")(
    foreign("reproduce", lambda fx: ["sweep", fx.tiny, "--out", "OUT", "--no-progress",
                                     "--no-plot"], ["ch2_observers.csv", "fig2_3_fo.png"])
)  # fmt: skip


@case("second", "an interrupted re-run of a tuned comparison leaves no old files")
def _(fx, tmp):
    out = fx.copy("comparison", tmp / "o")
    r = interrupt(["sweep", fx.long_tuned, "--out", out, "--seed", "9", "--no-progress"],
                  exists(out / "default" / "chunks" / "chunk_000010.parquet"),
                  signal.SIGINT)  # fmt: skip
    left = [n for n in ("comparison.csv", "tuned_gains.toml", "manifest.json", "tuned")
            if (out / n).exists()]  # fmt: skip
    ok = r.interrupted("does not resume") and "--resume" not in r.lines[-1] and not left
    return verdict(ok and no_lock(out), f"{r}; left {left}")


@case("second", "the interrupt line of a tuned comparison does not offer --resume")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["sweep", fx.long_tuned, "--out", out, "--no-progress"],
                  exists(out / "default" / "chunks" / "chunk_000005.parquet"),
                  signal.SIGTERM)  # fmt: skip
    return verdict(r.interrupted() and "--resume" not in r.lines[-1], r)


@case("second", "a diverged run's metrics are NaN, not 0")
def _(fx, tmp):
    out = tmp / "o"
    r = nwmr("run", fx.run, "--out", out, "--no-plot", "--set", "initial.dx=1e6")
    m = json.loads((out / "metrics.json").read_text())["metrics"] if r.rc == 0 else {}
    vals = {m.get(k) for k in ("pos_rmse", "pos_max", "effort", "pos_iae")}
    return verdict(r.rc == 0 and m.get("diverged") is True and vals == {"nan"}, r)


@case("second", "a sweep's diverged draws are NaN and counted as failures")
def _(fx, tmp):
    f = fx.write("div.toml", sweep_spec().replace(
        'key = "initial.dy"\ndist = "uniform"\nlow = -0.2\nhigh = 0.2',
        'key = "initial.dx"\ndist = "choice"\nvalues = [0.0, 1e6]'))  # fmt: skip
    out = tmp / "o"
    r = nwmr("sweep", f, "--out", out, "--no-progress")
    code = (
        "import pandas as pd, sys; d = pd.read_parquet(sys.argv[1] + '/draws.parquet'); "
        "s = pd.read_csv(sys.argv[1] + '/summary.csv'); bad = d[d.diverged]; "
        "ok = len(bad) > 0 and bad.pos_rmse.isna().all() and bad.effort.isna().all() and "
        "(s.n_diverged == len(bad)).all() and s['mean'].notna().all(); print(ok)"
    )
    p = subprocess.run([sys.executable, "-c", code, str(out)], env=env_for(),
                       capture_output=True, text=True)  # fmt: skip
    return verdict(r.rc == 0 and p.stdout.strip() == "True", f"{r} {p.stdout}{p.stderr}")


@case("second", "API: simulate of a diverged scenario gives NaN metrics, not 0")
def _(fx, tmp):
    code = (
        "import math, nwmr_jax as nw; p = nw.scenario('kanayama', {'initial.dx': 1e6, "
        "'metrics.t_settle': 0.1}); "
        "m = nw.simulate(p, horizon=0.2, dt=0.01).metrics; "
        "print(m['diverged'] and all(math.isnan(m[k]) for k in ('pos_rmse', 'effort')))"
    )
    p = subprocess.run([sys.executable, "-c", code], env=env_for(), capture_output=True,
                       text=True)  # fmt: skip
    return verdict(p.stdout.strip().endswith("True"), p.stdout + p.stderr[-300:])


@case("second", ".nwmr.lock that is a directory is one line")
def _(fx, tmp):
    out = tmp / "o"
    (out / ".nwmr.lock").mkdir(parents=True)
    r = nwmr("run", fx.run, "--out", out)
    return verdict(r.rc == 2 and r.one_error(".nwmr.lock: is a folder"), r)


@case("second", "nwmr keys | head -n 0 has no traceback")
def _(fx, tmp):
    p = subprocess.Popen([*NWMR, "keys"], env=env_for(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)  # fmt: skip
    p.stdout.close()
    err = p.stderr.read().decode(errors="replace")
    p.wait(timeout=120)
    r = Run(p.returncode, "", err)
    return verdict(r.clean() and len(r.errors()) <= 1, r)


@case("second", "nwmr list > /dev/full is one line")
def _(fx, tmp):
    with open("/dev/full", "w") as full:
        r = nwmr("list", stdout=full)
    return verdict(r.rc != 0 and r.one_error("<stdout>", "No space left"), r)


@case("second", "nwmr keys > /dev/full is one line")
def _(fx, tmp):
    with open("/dev/full", "w") as full:
        r = nwmr("keys", stdout=full)
    return verdict(r.rc != 0 and r.one_error("No space left"), r)


def _sigterm_reproduce(target: str, sig):
    def fn(fx, tmp):
        out = tmp / "o"
        r = interrupt(["reproduce", target, "--out", out, "--horizon", "0.3", "--no-report"],
                      marker("Finished jaxpr to MLIR"), sig, env={"JAX_LOG_COMPILES": "1"},
                      delay=0.5)  # fmt: skip
        r.err = "\n".join(ln for ln in r.err.splitlines() if not ln.startswith(("Finished",
                          "Compiling")))  # fmt: skip
        return verdict(r.interrupted(f"nwmr reproduce {target}") and no_lock(out), r)

    return fn


for _t in ("ch2", "ch3_1"):
    for _s in (signal.SIGTERM, signal.SIGINT):
        case("second", f"reproduce {_t}: {_s.name} while compiling is exit 130, no SIGSEGV")(
            _sigterm_reproduce(_t, _s)
        )


@case("second", "reproduce ch2: SIGTERM late in the run is exit 130")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["reproduce", "ch2", "--out", out, "--horizon", "0.3", "--no-report"],
                  marker("ch2_eso.toml"), signal.SIGTERM, delay=1.5)  # fmt: skip
    return verdict(r.interrupted() and no_lock(out), r)


@case("second", "run: SIGTERM is exit 130")
def _(fx, tmp):
    out = tmp / "o"
    r = interrupt(["run", fx.long_run, "--out", out, "--no-plot"], exists(out / ".nwmr.lock"),
                  signal.SIGTERM, delay=2.0)  # fmt: skip
    return verdict(r.interrupted("nwmr run") and no_lock(out), r)


@case("second", "bench: SIGTERM is exit 130")
def _(fx, tmp):
    r = interrupt(["bench", "--quick", "--sizes", "1", "64", "--schemes", "kanayama"],
                  lambda p, lines: True, signal.SIGTERM, delay=8.0)  # fmt: skip
    return verdict(r.interrupted() or (r.rc == 0 and r.clean()), r)


@case("second", "plot: SIGINT is exit 130, results untouched")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    r = interrupt(["plot", out], exists(out / ".nwmr.lock"), signal.SIGINT, delay=0.3)
    return verdict((r.interrupted() or r.rc == 0) and r.clean() and verifies(out), r)


@case("second", "report: SIGTERM is exit 130 or done, never half a report")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "o")
    (out / "report.html").unlink()
    r = interrupt(["report", out], lambda p, lines: True, signal.SIGTERM, delay=4.0)
    html = out / "report.html"
    whole = not html.exists() or html.read_text(errors="replace").rstrip().endswith("</html>")
    return verdict((r.interrupted() or r.rc == 0) and r.clean() and whole, r)


# full disks: a tmpfs of a given size, mounted only where this process may


class Tmpfs:
    def __init__(self, path: Path, size: str):
        self.path, self.size, self.ok = path, size, False

    def __enter__(self):
        self.path.mkdir(parents=True, exist_ok=True)
        if os.geteuid() == 0:
            r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={self.size}", "tmpfs",
                                str(self.path)], capture_output=True)  # fmt: skip
            self.ok = r.returncode == 0
        return self

    def __exit__(self, *exc):
        if self.ok:
            subprocess.run(["umount", "-l", str(self.path)], capture_output=True)


class Skip(Exception):
    pass


def full_disk(size: str, fill: int = 0):
    def deco(fn):
        def wrapped(fx, tmp):
            with Tmpfs(tmp / "disk", size) as t:
                if not t.ok:
                    raise Skip("no tmpfs (needs root)")
                if fill:
                    (t.path / "filler").write_bytes(b"\0" * fill)
                return fn(fx, tmp, t.path)

        return wrapped

    return deco


@case("second", "full disk: a sweep is one line naming the file, no lock left")
@full_disk("8k", 4096)
def _(fx, tmp, disk):
    out = disk / "s"
    r = nwmr("sweep", fx.tiny, "--out", out, "--no-progress")
    ok = r.rc == 1 and r.one_error(str(out), "No space left", "--resume")
    return verdict(ok and no_lock(out) and not (out / "manifest.json").exists(), r)


@case("second", "full disk: a sweep's figures fail, its results stay verified")
@full_disk("160k")
def _(fx, tmp, disk):
    out = disk / "s"
    r = nwmr("sweep", fx.tiny, "--out", out, "--no-progress", "--no-report")
    ok = r.rc == 1 and r.one_error(".png", "No space left", "nwmr plot")
    return verdict(ok and verifies(out) and no_lock(out), r)


@case("second", "full disk: a tune prints its best gains when none fit")
@full_disk("8k", 4096)
def _(fx, tmp, disk):
    r = nwmr("tune", fx.tune, "--out", disk / "t", "--no-progress", "--no-plot")
    return verdict(r.rc == 1 and r.one_error("gains.k_x = ") and r.clean(), r)


@case("second", "full disk: a tune keeps tuned.toml when only later files fail")
@full_disk("24k", 8192)
def _(fx, tmp, disk):
    out = disk / "t"
    r = nwmr("tune", fx.tune, "--out", out, "--no-progress")
    tuned = out / "tuned.toml"
    loads = tuned.exists() and nwmr("run", tuned, "--out", tmp / "r", "--no-plot",
                                    "--set", "sim.horizon=0.2").rc == 0  # fmt: skip
    return verdict((r.rc == 1 and r.one_error("No space left") and loads) or r.rc == 0, r)


@case("second", "full disk: a reproduction is one line")
@full_disk("8k", 4096)
def _(fx, tmp, disk):
    r = nwmr("reproduce", "ch2", "--out", disk / "r", "--horizon", "0.05")
    return verdict(r.rc == 1 and r.one_error("No space left"), r)


@case("second", "full disk: a run is one line")
@full_disk("8k", 4096)
def _(fx, tmp, disk):
    r = nwmr("run", fx.run, "--out", disk / "r")
    return verdict(r.rc == 1 and r.one_error("No space left"), r)


@case("second", "full disk: a report is one line, nothing half-written")
def _(fx, tmp):
    out = fx.copy("sweep", tmp / "src")
    with Tmpfs(tmp / "disk", "512k") as t:
        if not t.ok:
            raise Skip("no tmpfs")
        dst = t.path / "o"
        shutil.copytree(out, dst)
        (dst / "report.html").unlink()
        free = shutil.disk_usage(t.path).free
        (t.path / "filler").write_bytes(b"\0" * max(free - 8192, 0))
        r = nwmr("report", dst)
        return verdict(r.rc == 1 and r.one_error("report.html", "No space left")
                       and not (dst / "report.html").exists(), r)  # fmt: skip


@case("second", "read-only disk: --out is refused before computing")
def _(fx, tmp):
    with Tmpfs(tmp / "ro", "64k") as t:
        if not t.ok:
            raise Skip("no tmpfs")
        subprocess.run(["mount", "-o", "remount,ro", str(t.path)], check=True)
        r = nwmr("sweep", fx.tiny, "--out", t.path / "o")
        return verdict(r.rc == 2 and r.one_error("cannot write there"), r)


@case("second", "full disk: bench --out is one line")
@full_disk("8k", 4096)
def _(fx, tmp, disk):
    r = nwmr("bench", "--quick", "--sizes", "1", "--schemes", "kanayama", "--n-steps", "10",
             "--out", disk / "b")  # fmt: skip
    return verdict(r.rc == 1 and r.one_error("No space left"), r)


# plugins

BAD_PLUGINS = {
    "wrong step signature": ("bad_sig", FULL.replace("cstate, ", ""),
                             "    return (), nw.Command(v, w, v, w), {}", "step must take"),
    "step returns the wrong structure": ("bad_struct", FULL, "    return cstate, (v, w)",
                                         "step must return"),
    "cstate changes structure": ("bad_carry", FULL, "    return (v,), nw.Command(v, w, v, w), {}",
                                 "same pytree structure"),
    "float() of a traced value": ("bad_float", FULL, "    v = v * float(ctx.meas.x)\n" + GOOD_BODY,
                                  "traced value"),
    "if on a traced value": ("bad_if", FULL,
                             "    if ctx.meas.x > 0:\n        v = v * 2\n" + GOOD_BODY,
                             "traced value"),
    "estimates not a dict": ("bad_est", FULL, "    return cstate, nw.Command(v, w, v, w), [v]",
                             "scheme 'bad_est'"),
}  # fmt: skip

for _what, (_name, _args, _body, _word) in BAD_PLUGINS.items():

    def _bad_plugin(fx, tmp, name=_name, args=_args, body=_body, word=_word):
        f = tmp / f"{name}.py"
        f.write_text(PLUGIN.format(args=args, body=body, name=name, over=""))
        r = nwmr("list", "--plugin", f)
        return verdict(r.rc == 2 and r.one_error(str(f), f"scheme {name!r}", word), r)

    case("second", f"plugin: {_what} is one line at load")(_bad_plugin)

OTHER_PLUGINS = {
    "sys.exit(3)": ("import sys\nsys.exit(3)\n", "sys.exit(3)"),
    "raises when imported": ("raise RuntimeError('boom')\n", "boom"),
    "registers nothing": ("x = 1\n", "registers no scheme"),
    "syntax error": ("def (:\n", "SyntaxError"),
    "registers a built-in name": (
        PLUGIN.format(args=FULL, body=GOOD_BODY, name="kanayama", over=""),
        "already registered",
    ),
}

for _what, (_text, _word) in OTHER_PLUGINS.items():

    def _other_plugin(fx, tmp, text=_text, word=_word):
        f = tmp / "plug.py"
        f.write_text(text)
        r = nwmr("list", "--plugin", f)
        return verdict(r.rc == 2 and r.one_error("--plugin", word), r)

    case("second", f"plugin: {_what} is one line")(_other_plugin)


@case("second", "plugin: a missing file is one line")
def _(fx, tmp):
    r = nwmr("list", "--plugin", tmp / "none.py")
    return verdict(r.rc == 2 and r.one_error("no such file"), r)


@case("second", "plugin: a good plugin runs in a sweep")
def _(fx, tmp):
    f = tmp / "good.py"
    f.write_text(PLUGIN.format(args=FULL, body=GOOD_BODY, name="ff_plugin", over=""))
    s = fx.write("plug_sweep.toml", sweep_spec(schemes='["kanayama", "ff_plugin"]'))
    r = nwmr("sweep", s, "--out", tmp / "o", "--plugin", f, "--no-progress", "--no-plot")
    return verdict(r.rc == 0 and r.clean() and verifies(tmp / "o"), r)


# silent or misleading


@case("second", "sensors.ticks = 100.5 is refused")
def _(fx, tmp):
    f = fx.write("ticks.toml", RUN + "[sensors]\nticks = 100.5\n")
    r = nwmr("run", f, "--out", tmp / "o")
    return verdict(r.rc == 2 and r.one_error("sensors.ticks = 100.5", "whole number"), r)


@case("second", "sensors.ticks drawn uniformly is refused")
def _(fx, tmp):
    f = fx.write("ticks_draw.toml", sweep_spec().replace(
        'key = "initial.dy"\ndist = "uniform"\nlow = -0.2\nhigh = 0.2',
        'key = "sensors.ticks"\ndist = "uniform"\nlow = 100\nhigh = 200'))  # fmt: skip
    r = nwmr("sweep", f, "--out", tmp / "o")
    return verdict(r.rc == 2 and r.one_error("sensors.ticks", "whole number"), r)


DET = f"""base = "{FO}"
schemes = ["kanayama_pi_fo"]
n_draws = 4
bootstrap = 0
[override]
sim = {{ horizon = 0.5 }}
metrics = {{ t_settle = 0.1 }}
detection = {{ dv = {{ t_start = 2.0 }} }}
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.1
high = 0.1
"""


@case("second", "detection.<est>.t_start beyond the horizon warns")
def _(fx, tmp):
    f = fx.write("det_late.toml", DET)
    r = nwmr("sweep", f, "--out", tmp / "o", "--no-progress", "--no-plot", "--no-report")
    return verdict(r.rc == 0 and "detection.dv.t_start = 2" in r.err and r.clean(), r)


@case("second", "drawing detection.dv.threshold is refused with the right message")
def _(fx, tmp):
    f = fx.write("det_draw.toml", DET.replace('key = "initial.dy"\ndist = "uniform"\nlow = -0.1',
                 'key = "detection.dv.threshold"\ndist = "uniform"\nlow = 0.01'))  # fmt: skip
    r = nwmr("sweep", f, "--out", tmp / "o")
    ok = r.rc == 2 and r.one_error("detection", "ROC") and "indices" not in r.errors()[0]
    return verdict(ok, r)


@case("second", "an unknown XLA flag leaves no folder and no lock")
def _(fx, tmp):
    out = tmp / "o"
    r = nwmr("run", fx.run, "--out", out, env={"XLA_FLAGS": "--xla_no_such_flag=1"})
    return verdict(r.rc != 0 and not out.exists(), r)


@case("second", "a chunk deleted before --resume is recomputed with a warning")
def _(fx, tmp):
    out = tmp / "o"
    interrupt(["sweep", fx.long, "--out", out, "--no-progress", "--no-plot"],
              exists(out / "chunks" / "chunk_000003.parquet"))  # fmt: skip
    (out / "chunks" / "chunk_000000.parquet").unlink()
    r = nwmr("sweep", fx.long, "--out", out, "--resume", "--no-progress", "--no-plot")
    return verdict(r.rc == 0 and "chunk_000000.parquet: missing" in r.err and verifies(out), r)


@case("second", "a sweep where every draw diverges still reports")
def _(fx, tmp):
    f = fx.write("alldiv.toml", sweep_spec().replace(
        'key = "initial.dy"\ndist = "uniform"\nlow = -0.2\nhigh = 0.2',
        'key = "initial.dx"\ndist = "uniform"\nlow = 1e5\nhigh = 1e6'))  # fmt: skip
    r = nwmr("sweep", f, "--out", tmp / "o", "--no-progress")
    return verdict(r.rc == 0 and r.clean(), r)


@case("second", "a sweep of one draw")
def _(fx, tmp):
    r = nwmr("sweep", fx.tiny, "--out", tmp / "o", "--n-draws", "1", "--no-progress")
    return verdict(r.rc == 0 and r.clean(), r)


@case("second", "a run at the largest dt")
def _(fx, tmp):
    f = fx.write("bigdt.toml", RUN.replace("dt = 0.01", "dt = 0.1"))
    r = nwmr("run", f, "--out", tmp / "o", "--no-plot")
    return verdict(r.rc == 0 and r.clean(), r)


@case("second", "dt above the largest is one line")
def _(fx, tmp):
    f = fx.write("hugedt.toml", RUN.replace("dt = 0.01", "dt = 0.2"))
    r = nwmr("run", f, "--out", tmp / "o")
    return verdict(r.rc == 2 and r.one_error("sim.dt"), r)


@case("second", "a default --out under a read-only working directory is one line")
def _(fx, tmp):
    with Tmpfs(tmp / "ro", "64k") as t:
        if not t.ok:
            raise Skip("no tmpfs")
        subprocess.run(["mount", "-o", "remount,ro", str(t.path)], check=True)
        r = nwmr("run", fx.run, cwd=t.path)
        return verdict(r.rc == 2 and r.one_error("cannot write there"), r)


@case("second", "--version and no command")
def _(fx, tmp):
    a, b = nwmr("--version"), nwmr()
    return verdict(a.rc == 0 and "nwmr" in a.out and b.rc == 2 and b.clean(), f"{a} {b}")


@case("second", "an unknown flag prints the subcommand's usage")
def _(fx, tmp):
    r = nwmr("sweep", fx.tiny, "--bogus")
    return verdict(r.rc == 2 and "nwmr sweep" in r.err and r.clean(), r)


# --- running ----------------------------------------------------------------------------------


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", help="run the cases whose name contains this text")
    p.add_argument("--json", help="write the per-case results to this JSON file")
    p.add_argument("--keep", help="work in this folder and keep it (default: a temporary one)")
    p.add_argument("--failed", metavar="JSON", help="run only the cases that failed in JSON")
    args = p.parse_args(argv)
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="nwmr-trust-"))
    root.mkdir(parents=True, exist_ok=True)
    fx = Fixtures(root / f"run-{int(time.time())}")
    results = []
    cases = [c for c in CASES if not args.only or args.only in c.name]
    if args.failed:
        failed = {r["case"] for r in json.loads(Path(args.failed).read_text())
                  if r["status"] == "FAIL"}  # fmt: skip
        cases = [c for c in cases if c.name in failed]
    for i, c in enumerate(cases):
        tmp = fx.root / f"case{i:03d}"
        tmp.mkdir()
        t0 = time.monotonic()
        try:
            ok, detail = c.fn(fx, tmp)
            status = "PASS" if ok else "FAIL"
        except Skip as exc:
            status, detail = "SKIP", str(exc)
        except Exception:  # noqa: BLE001 - a case that crashes is a failed case
            status, detail = "FAIL", traceback.format_exc(limit=3).replace("\n", " | ")
        wall = time.monotonic() - t0
        results.append({"group": c.group, "case": c.name, "status": status,
                        "detail": detail, "wall_s": round(wall, 1)})  # fmt: skip
        print(f"{status} [{c.group}] {c.name} ({wall:.0f} s)" +
              (f"\n     {detail}" if status != "PASS" else ""), flush=True)  # fmt: skip
    print()
    for g in ("first", "second"):
        rs = [r for r in results if r["group"] == g and r["status"] != "SKIP"]
        n_pass = sum(r["status"] == "PASS" for r in rs)
        skipped = sum(r["status"] == "SKIP" for r in results if r["group"] == g)
        if rs or skipped:
            print(f"{g} campaign: {n_pass} of {len(rs)} pass ({skipped} skipped)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)
    return 0 if all(r["status"] != "FAIL" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
