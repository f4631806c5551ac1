"""What every `nwmr` command shares: the common flags (defined once, added where they make
sense), the CPU device count, output folders, and what an interrupt says.

This module and the command modules import no JAX at the top: XLA reads its device count
(`--devices`, `XLA_FLAGS`) when JAX starts, so `set_cpu_devices` must run before anything that
imports jax; the commands import the package's numeric modules inside their functions, after
`cli.main` has set it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from ..outdir import Lock, prepare
from ..specs import ConfigError, parse_setting, warn

EXIT_OS = 1  # an OS error: a full disk, a read-only folder, a closed or full stdout
EXIT_CONFIG = 2
EXIT_INTERRUPTED = 130
MAX_DEVICES = 4096

# what an interrupt keeps and how to go on: set by each command as it gets going
ON_INTERRUPT = {"note": "nothing was written"}


def on_interrupt(note: str) -> None:
    """What the interrupt line says from now on: what is kept and what resumes it."""
    ON_INTERRUPT["note"] = note


# --- the common flags: one definition each ---------------------------------------------------


def add_plugin(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plugin",
        action="append",
        metavar="FILE_OR_MODULE",
        help="a Python file or module that registers schemes, imported before the config is "
        "read (repeatable; entry points of the group nwmr_jax.schemes load by themselves)",
    )


def add_out(p: argparse.ArgumentParser, default: str = "results/<name of the input>") -> None:
    p.add_argument("--out", metavar="DIR", help=f"output folder (default: {default})")


def add_devices(p: argparse.ArgumentParser, default: str = "one per usable core") -> None:
    p.add_argument(
        "--devices",
        type=int,
        metavar="N",
        help=f"CPU devices to run on, one XLA device per core (default: {default})",
    )


def add_seed(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--seed", type=int, metavar="S", help=f"seed of {what} (overrides the file's)")


def add_x64(p: argparse.ArgumentParser) -> None:
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")


def add_no_progress(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_no_plot(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-plot", action="store_true", help="write no PNG figures")


def add_no_compile_cache(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="compile everything anew, neither reading nor writing the persistent "
        "compilation cache (default: on, in $XDG_CACHE_HOME/nwmr_jax; NWMR_COMPILE_CACHE=0 "
        "also turns it off, NWMR_COMPILE_CACHE=DIR moves it)",
    )


def add_no_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-report", action="store_true", help="write no report.html")


def add_set(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        dest="settings",
        help=f"set a key of the {what} (dotted, e.g. {_SET_EXAMPLES[what]}; repeatable), "
        "validated as if it were in the file and recorded in the outputs",
    )


_SET_EXAMPLES = {
    "scenario file": "gains.kinematic.k_x=3",
    "sweep spec": "override.sim.horizon=10",
    "tune spec": "n_draws=16",
}


def add_schemes(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--schemes", action=_Names, nargs="+", metavar="NAME", help=f"{what} (a,b or a b)"
    )


class _Names(argparse.Action):
    """A list of names given as `a,b`, `a b` or both (repeated flags extend it)."""

    def __call__(self, parser, namespace, values, option_string=None):
        names = list(getattr(namespace, self.dest, None) or [])
        names += [n for v in values for n in v.split(",") if n]
        setattr(namespace, self.dest, names)


def settings(args, extra: dict | None = None) -> dict:
    """The --set KEY=VALUE pairs of `args` as {key: value}, then `extra` (flags such as
    --n-draws that stand for a key); a bad pair is a ConfigError."""
    out = dict(parse_setting(s) for s in (getattr(args, "settings", None) or ()))
    for k, v in (extra or {}).items():
        if v is not None:
            out[k] = v
    return out


# --- devices and folders ---------------------------------------------------------------------


def set_cpu_devices(n: int | None = None) -> None:
    """Ask XLA for `n` CPU devices (default: usable cores) unless XLA_FLAGS already does.

    Works only before jax is imported; an explicit `n` (--devices) replaces a value in
    XLA_FLAGS, NWMR_CPU_DEVICES replaces the default. A bad --devices, NWMR_CPU_DEVICES or
    XLA_FLAGS is a `ConfigError`; more devices than usable cores is a warning.
    """
    flag = "--xla_force_host_platform_device_count"
    flags = os.environ.get("XLA_FLAGS", "")
    for token in flags.split():
        name, _, value = token.partition("=")
        if not name.startswith("--xla_") or (name == flag and not _count(value)):
            raise ConfigError(
                f"XLA_FLAGS={flags!r}: {token!r} is not an XLA flag"
                + (f" ({flag} needs an integer >= 1)" if name == flag else " (--xla_...=value)")
            )
    if n is not None and not 1 <= n <= MAX_DEVICES:
        raise ConfigError(f"--devices {n}: out of range; allowed: [1, {MAX_DEVICES}]")
    env = os.environ.get("NWMR_CPU_DEVICES")
    if env is not None and env.strip() != "" and not _count(env):
        raise ConfigError(f"NWMR_CPU_DEVICES={env!r}: must be an integer in [1, {MAX_DEVICES}]")
    if "jax" in sys.modules or (flag in flags and n is None):
        return
    cores = len(os.sched_getaffinity(0))
    if n is None:
        n = int(env) if env and env.strip() else cores
    if n > cores:
        warn(
            f"{n} CPU devices on {cores} usable core(s): XLA runs one device per core, so the "
            "extra devices only pad each batch"
        )
    kept = " ".join(f for f in flags.split() if not f.startswith(flag))
    os.environ["XLA_FLAGS"] = f"{kept} {flag}={n}".strip()


def _count(text: str) -> bool:
    """Whether `text` is a device count: an integer in [1, MAX_DEVICES]."""
    try:
        return 1 <= int(text) <= MAX_DEVICES
    except ValueError:
        return False


def out_dir(arg: str | None, source: str) -> Path:
    """The command's output folder (default results/<stem of source>), created and checked
    writable (after XLA has started: `start_backend`)."""
    start_backend()
    return prepare(Path(arg) if arg else Path("results") / Path(source).stem)


def lock(out: Path, command: str, held: bool = True):
    """The folder's lock for `command` (a context manager), or nothing when `held` is false
    (the other processes of a multi-process sweep: process 0 holds it)."""
    start_backend()
    return Lock(out, command) if held else contextlib.nullcontext()


def start_backend() -> None:
    """Start XLA's CPU client now, if jax is loaded, before a folder is made or locked.

    XLA reads XLA_FLAGS when its client starts and aborts the process on a flag it does not
    know (`Unknown flag in XLA_FLAGS`), which no handler can catch; started lazily, at the
    first compile, that abort left the folder and its `.nwmr.lock` behind."""
    if "jax" in sys.modules:
        import jax  # deferred: only when jax is loaded already (the CLI starts no jax here)

        jax.devices()


def write_report(out: Path, show: bool = True) -> Path:
    """Write `out/report.html`; print its path unless `show` is false (the caller prints
    it after its summary); return the path."""
    from ..report import write_report as write  # deferred: matplotlib, pandas

    path = write(out)
    if show:
        print(f"report: {path}")
    return path


def compile_line(compile_s: float, wall_s: float) -> str:
    """What a summary says of compiling: its time, its share of the wall time and the
    persistent compilation cache ("compile 8.4 s = 70 % of 12.0 s, cache on")."""
    from ..compile_cache import status  # deferred: nothing of jax

    share = f" = {100 * compile_s / wall_s:.0f} % of {wall_s:.1f} s" if wall_s > 0 else ""
    cache = "cache off" if status() == "off" else "cache on"
    return f"compile {compile_s:.1f} s{share}, {cache}"
