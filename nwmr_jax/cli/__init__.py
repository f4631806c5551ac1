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
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import warnings

from ..specs import ConfigError, NwmrWarning
from .common import EXIT_CONFIG, EXIT_INTERRUPTED, ON_INTERRUPT, set_cpu_devices
from .registry import parser

__all__ = ["EXIT_CONFIG", "EXIT_INTERRUPTED", "main", "parser", "set_cpu_devices"]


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
            from ..compile_cache import enable

            enable(off=args.no_compile_cache)
        from ..plugins import load_plugins  # deferred: plugins import jax

        load_plugins(*(getattr(args, "plugin", None) or ()))
        return args.func(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print(f"\ninterrupted: {ON_INTERRUPT['note']}", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        for t in _REDELIVER:
            t.cancel()
        _REDELIVER.clear()
        warnings.showwarning = old_show


_REDELIVER: list = []


def _interrupt(signum, frame):
    """SIGINT and SIGTERM end a command alike: locks released, one line, exit 130.

    Python runs this handler between any two bytecodes, also inside a garbage-collector
    callback (jax has one) or a `__del__`, where the KeyboardInterrupt is printed and
    swallowed; so the signal is sent again in a second unless `main` has returned by then.
    """
    t = threading.Timer(1.0, os.kill, (os.getpid(), signum))
    t.daemon = True
    t.start()
    _REDELIVER.append(t)
    raise KeyboardInterrupt


def _show_warning(fallback, category):
    def show(message, cat, filename, lineno, file=None, line=None):
        if issubclass(cat, category):
            print(f"warning: {message}", file=sys.stderr)
        else:
            fallback(message, cat, filename, lineno, file, line)

    return show
