"""The `nwmr` command line: one module per command, the common flags defined once.

    nwmr run CONFIG        one closed-loop run, recorded             (cli/run.py)
    nwmr list              schemes, references, models, fault kinds  (cli/listing.py)
    nwmr keys              every config key with default and range   (cli/keys.py)
    nwmr sweep SPEC        Monte-Carlo sweep of a spec (sweeps/)     (cli/sweep.py)
    nwmr plot DIR          redraw a sweep's figures from its files   (cli/plot.py)
    nwmr report DIR        one self-contained report.html of DIR     (cli/report.py)
    nwmr tune SPEC         tune gains (tunes/)                       (cli/tune.py)
    nwmr bench             robot-steps/s of every scheme             (cli/bench.py)
    nwmr reproduce NAME    the dissertation's figures and tables     (cli/reproduce.py)
    nwmr worst SPEC        the worst case in a spec's drawn box      (cli/worst.py)

A command module has NAME, HELP, `add_arguments(parser)` and `execute(args) -> exit status`;
`registry.COMMANDS` lists them. The flags several commands share (--out, --plugin, --devices,
--seed, --set, --x64, --no-plot, --no-report, --no-progress, --schemes) are defined once in
`common` and added where they make sense.

The commands that compile (run, sweep, tune, reproduce) keep their compiled programs in the
persistent compilation cache (`nwmr_jax.compile_cache`: on by default in the user's cache
folder; `--no-compile-cache` or NWMR_COMPILE_CACHE=0 turn it off).

Every command takes `--plugin FILE_OR_MODULE` (repeatable): a Python file or module
registering schemes of your own, imported before the config is read; entry points of the
group `nwmr_jax.schemes` are loaded for every command (`nwmr_jax.plugins`).

On the CPU, XLA runs one device per core only if told how many: before jax is imported,
`nwmr` adds --xla_force_host_platform_device_count=<usable cores> to XLA_FLAGS, unless
XLA_FLAGS already sets it; NWMR_CPU_DEVICES=N or `--devices N` choose N instead.

A bad config prints one line, `error: <file>: <key> = <value>: <problem>; allowed: ...`,
exits with status 2 and writes nothing. Every command checks its output folder (and takes
its lock) and what it will need in memory before it compiles anything. Ctrl-C (SIGINT) or
SIGTERM prints one line saying what was kept and how to go on, and exits with status 130.
An OS error while writing (a full disk, a read-only folder) prints one line naming the file
and what was kept, and exits with status 1; a closed stdout (`nwmr keys | head`) ends the
command quietly.
"""

from __future__ import annotations

import errno
import gc
import os
import signal
import sys
import threading
import warnings

from ..compile_cache import enable
from ..specs import ConfigError, NwmrWarning
from .common import EXIT_CONFIG, EXIT_INTERRUPTED, EXIT_OS, ON_INTERRUPT, set_cpu_devices
from .registry import parser

__all__ = ["EXIT_CONFIG", "EXIT_INTERRUPTED", "EXIT_OS", "entry", "main", "parser"]
__all__ += ["set_cpu_devices"]


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if args.command is None:
        p.print_help()
        return EXIT_CONFIG
    ON_INTERRUPT["note"] = "nothing was written"
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():  # handlers live there only
        old_handlers = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning(old_show, NwmrWarning)
    try:
        set_cpu_devices(getattr(args, "devices", None))
        import matplotlib  # deferred: after the device count (matplotlib is heavy)

        matplotlib.use("Agg")  # figures are files; only the CLI chooses the backend
        if getattr(args, "x64", False):
            import jax  # deferred: XLA_FLAGS must be set before jax starts

            jax.config.update("jax_enable_x64", True)
        if hasattr(args, "no_compile_cache"):  # the commands that compile
            enable(off=args.no_compile_cache)
        from ..plugins import load_plugins  # deferred: plugins import jax

        load_plugins(*(getattr(args, "plugin", None) or ()))
        status = args.func(args)
        sys.stdout.flush()  # a full or closed stdout fails here, inside the one-line handlers
        return status
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print(f"\ninterrupted: {ON_INTERRUPT['note']}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        return _os_error(exc)
    finally:
        for t in _REDELIVER:  # first: a re-delivery must not meet the old handlers
            t.cancel()
        _REDELIVER.clear()
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        warnings.showwarning = old_show


_REDELIVER: list = []


def entry() -> None:
    """The `nwmr` console script (and `python -m nwmr_jax.cli`): `main`, then exit.

    After an interrupt the process ends with `os._exit`, its lock released and its output
    flushed, without Python's shutdown. The interrupt can land while XLA compiles: jaxlib's
    wait for the compile is interruptible, and the compile goes on in the CPU client's
    thread pool. Python's shutdown then freed the client in its final garbage collection
    (`~PjRtClient` destroys the devices, then joins the pool), and the compile ended in
    `PjRtLoadedExecutable::Create` on a freed device: SIGSEGV (exit -11) after the interrupt
    line. Nothing is left to clean up in Python by then: `main`'s own `with` and `finally`
    blocks have released the lock and removed the staging folders.

    Once `main` has returned, the command is done, and SIGINT and SIGTERM are ignored while
    Python shuts down (jax's exit handlers, the final garbage collection: a second or so), so
    that the process ends with the command's own status. A Python handler would not do:
    Python's finalization puts SIG_DFL back for every signal with a Python handler (not for
    an ignored one), after which jax's client is still being destroyed, and a SIGTERM there
    killed the process (exit -15: the campaign's `report: SIGTERM` and `run: SIGTERM` cases,
    the signal arriving just as the command finished). Before `main` installs its own
    handler, a signal ends the process at once with 130.
    """
    main_thread = threading.current_thread() is threading.main_thread()  # handlers live there
    if main_thread:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: _flush_and_exit(EXIT_INTERRUPTED))
    status = main()
    if main_thread:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    if status == EXIT_INTERRUPTED:
        _flush_and_exit(status)
    sys.exit(status)


def _flush_and_exit(status: int) -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or full stream: nothing more to say
            pass
    os._exit(status)


def _os_error(exc: OSError) -> int:
    """One line for an OS error (none for a reader that left the pipe): the file, the
    reason, a way out, and what was kept (the command's interrupt note says that too)."""
    if isinstance(exc, BrokenPipeError) or exc.errno == errno.EPIPE:
        _quiet_stdout()  # the reader of stdout is gone (`nwmr keys | head`): nothing to say
        return EXIT_OS
    # every file nwmr writes names itself in its OSError (`results.atomic_write`, open());
    # one without a name comes from printing to stdout (`nwmr list > /dev/full`)
    name = exc.filename if exc.filename is not None else "<stdout>"
    if name == "<stdout>":
        _quiet_stdout()
    reason = exc.strerror or str(exc) or type(exc).__name__
    what = "cannot write" if exc.errno in _HINTS else "failed"
    kept = ON_INTERRUPT["note"]
    parts = [
        f"error: {name}: {what} ({reason})",
        "" if name == "<stdout>" else _HINTS.get(exc.errno, ""),
        "" if kept == "nothing was written" else kept,
    ]
    print("; ".join(p for p in parts if p).replace("\n", " "), file=sys.stderr)
    return EXIT_OS


_HINTS = {
    errno.ENOSPC: "the disk is full: free some space or use another --out",
    errno.EDQUOT: "the disk quota is used up: free some space or use another --out",
    errno.EROFS: "the file system is read-only: use another --out",
    errno.EFBIG: "the file is too large for this file system: use another --out",
    errno.EIO: "the device failed: use another --out",
}


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that Python's final flush of what is still buffered for
    a full or closed stdout raises nothing more at exit."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no real stdout (a test's capture)
        pass


def _interrupt(signum, frame):
    """SIGINT and SIGTERM end a command alike: locks released, one line, exit 130.

    Python runs this handler between any two bytecodes, also inside a garbage-collector
    callback (jax's `_xla_gc_callback` runs at every collection) or a `__del__`, where a
    KeyboardInterrupt would be printed as "Exception ignored in ..." with its traceback and
    swallowed. There the signal is sent again 50 ms later instead, and in any case again in
    a second unless `main` has returned by then (a finalizer this cannot see).
    """
    if _in_finalizer(frame):
        _send_again(signum, 0.05)
        return
    _send_again(signum, 1.0)
    raise KeyboardInterrupt


def _send_again(signum: int, delay: float) -> None:
    t = threading.Timer(delay, os.kill, (os.getpid(), signum))
    t.daemon = True
    t.start()
    _REDELIVER.append(t)


def _in_finalizer(frame) -> bool:
    """Whether `frame` runs in a garbage-collector callback or a `__del__` (where an
    exception is swallowed)."""
    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in callbacks or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _show_warning(fallback, category):
    def show(message, cat, filename, lineno, file=None, line=None):
        if issubclass(cat, category):
            print(f"warning: {message}", file=sys.stderr)
        else:
            fallback(message, cat, filename, lineno, file, line)

    return show
