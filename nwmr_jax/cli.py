"""The `nwmr` command line.

    nwmr run CONFIG [--out DIR] [--x64] [--no-plot]   one closed-loop run, recorded
    nwmr list                                         schemes, references, models, fault kinds
    nwmr keys [--write FILE]                          every config key with default and range
    nwmr sweep SPEC [--out DIR] [--chunk N] [--resume] Monte-Carlo sweep of a spec (sweeps/)
    nwmr plot DIR                                     redraw a sweep's figures from its files
    nwmr report DIR                                   one self-contained report.html of DIR
    nwmr tune SPEC [--out DIR] [--steps N]            tune gains by autodiff (tunes/)
    nwmr bench [--out DIR] [--sizes ...]              robot-steps/s of every scheme, vs NumPy
    nwmr reproduce NAME [--out DIR] [--horizon T]     the dissertation's figures and tables
                                                      (ch2, ch3_1, ch3_2, ch3_3, ch4)

run, sweep, tune, bench, list and keys take `--plugin FILE_OR_MODULE` (repeatable): a Python
file or module registering schemes of your own, imported before the config is read; entry
points of the group `nwmr_jax.schemes` are loaded for every command (`nwmr_jax.plugins`).

On the CPU, XLA runs one device per core only if told how many: before jax is imported,
`nwmr` adds --xla_force_host_platform_device_count=<usable cores> to XLA_FLAGS, unless
XLA_FLAGS already sets it; NWMR_CPU_DEVICES=N or `--devices N` choose N instead.

A bad config prints one line, `error: <file>: <key> = <value>: <problem>; allowed: ...`,
exits with status 2 and writes nothing. Every command checks its output folder (and takes
its lock) and what it will need in memory before it compiles anything. Ctrl-C (SIGINT) or
SIGTERM prints one line saying what was kept and how to go on, and exits with status 130.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
import warnings
from pathlib import Path

EXIT_CONFIG = 2
EXIT_INTERRUPTED = 130
MAX_DEVICES = 4096

# what an interrupt keeps and how to go on: set by each command as it gets going
_ON_INTERRUPT = {"note": "nothing was written"}


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_CONFIG
    from .specs import ConfigError, NwmrWarning

    _ON_INTERRUPT["note"] = "nothing was written"
    import threading

    old_handlers = {}
    if threading.current_thread() is threading.main_thread():  # handlers live there only
        old_handlers = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning(old_show, NwmrWarning)
    try:
        set_cpu_devices(getattr(args, "devices", None))
        import matplotlib

        matplotlib.use("Agg")  # figures are files; only the CLI chooses the backend
        if getattr(args, "x64", False):
            import jax

            jax.config.update("jax_enable_x64", True)
        from .plugins import load_plugins

        load_plugins(*(getattr(args, "plugin", None) or ()))
        return args.func(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print(f"\ninterrupted: {_ON_INTERRUPT['note']}", file=sys.stderr)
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
    import threading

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


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nwmr",
        description="Fault-tolerant trajectory tracking of wheeled mobile robots, in JAX.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", help="simulate one scenario and record its trajectory")
    r.add_argument("config", help="scenario TOML file (see configs/)")
    r.add_argument("--out", metavar="DIR", help="output folder (default: results/<config name>)")
    r.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    r.add_argument("--no-plot", action="store_true", help="skip the PNG figure")
    r.add_argument(
        "--seed", type=int, help="seed of the sensor-noise streams (overrides sensors.seed)"
    )
    _plugin_arg(r)
    r.set_defaults(func=cmd_run)

    ls = sub.add_parser("list", help="list schemes, references, models and fault kinds")
    _plugin_arg(ls)
    ls.set_defaults(func=cmd_list)

    k = sub.add_parser("keys", help="print the reference of every config key (Markdown)")
    k.add_argument(
        "--write",
        "--readme",
        dest="write",
        metavar="FILE",
        help="rewrite the block between <!-- keys:begin --> and <!-- keys:end --> in FILE "
        "(docs/keys.md) instead of printing",
    )
    _plugin_arg(k)
    k.set_defaults(func=cmd_keys)

    sw = sub.add_parser("sweep", help="Monte-Carlo sweep of a spec over all devices")
    sw.add_argument("spec", help="sweep spec TOML file (see sweeps/)")
    sw.add_argument("--out", metavar="DIR", help="output folder (default: results/<spec name>)")
    sw.add_argument(
        "--chunk", type=int, metavar="N", help="draws per batch (overrides the spec's chunk)"
    )
    sw.add_argument("--resume", action="store_true", help="skip chunks already in DIR/chunks")
    sw.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    sw.add_argument("--no-plot", action="store_true", help="skip the PNG figures")
    sw.add_argument("--no-report", action="store_true", help="skip report.html")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--devices", type=int, help="CPU devices (default: one per usable core)")
    _plugin_arg(sw)
    sw.set_defaults(func=cmd_sweep)

    pl = sub.add_parser("plot", help="redraw a sweep's figures from DIR's files")
    pl.add_argument("dir", help="a sweep's output folder")
    pl.add_argument(
        "--metrics", nargs="+", metavar="M", help="metrics to plot (default: the spec's)"
    )
    pl.set_defaults(func=cmd_plot)

    rpt = sub.add_parser("report", help="write DIR/report.html: a study's files on one page")
    rpt.add_argument("dir", help="the --out folder of a sweep, tune or reproduce")
    rpt.set_defaults(func=cmd_report)

    tu = sub.add_parser(
        "tune", help="tune a scheme's gains (CMA-ES and L-BFGS on autodiff gradients)"
    )
    tu.add_argument("spec", help="tune spec TOML file (see tunes/)")
    tu.add_argument("--out", metavar="DIR", help="output folder (default: results/<spec name>)")
    tu.add_argument(
        "--steps",
        type=int,
        metavar="N",
        help="steps of the whole tune, polish included (overrides optimizer.steps)",
    )
    tu.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    tu.add_argument("--no-plot", action="store_true", help="skip the PNG figures")
    tu.add_argument("--no-report", action="store_true", help="skip report.html")
    tu.add_argument("--no-progress", action="store_true", help="no progress bar")
    tu.add_argument(
        "--devices",
        type=int,
        default=1,
        metavar="N",
        help="CPU devices to shard the draws over (default 1: a small batch's reverse pass "
        "is bound by the per-step cost, not the batch width)",
    )
    _plugin_arg(tu)
    tu.set_defaults(func=cmd_tune)

    b = sub.add_parser("bench", help="robot-steps/s per scheme, batch size, devices, dtype")
    b.add_argument(
        "--out", metavar="DIR", help="also write bench.csv, bench.json and bench.md here"
    )
    b.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        metavar="N",
        help="batch sizes (default 1 64 1024 8192 65536)",
    )
    b.add_argument(
        "--steps", type=int, default=2000, metavar="S", help="steps per rollout (default 2000)"
    )
    b.add_argument("--schemes", nargs="+", metavar="NAME", help="schemes (default: all)")
    b.add_argument("--quick", action="store_true", help="float32 and all devices only")
    b.add_argument("--devices", type=int, help="CPU devices (default: one per usable core)")
    b.add_argument(
        "--tune",
        action="store_true",
        help="instead: gradient costs and the tuners' race on the shipped tune specs",
    )
    _plugin_arg(b)
    b.set_defaults(func=cmd_bench)

    from .reproduce import TARGETS

    rp = sub.add_parser("reproduce", help="the dissertation's figures and tables")
    rp.add_argument(
        "name",
        help="what to reproduce: " + "; ".join(f"{k} ({v[2]})" for k, v in TARGETS.items()),
    )
    rp.add_argument("--out", metavar="DIR", help="output folder (default: results/<name>)")
    rp.add_argument(
        "--horizon", type=float, metavar="T", help="shorten every run to T seconds (quick look)"
    )
    rp.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    rp.add_argument("--no-report", action="store_true", help="skip report.html")
    rp.set_defaults(func=cmd_reproduce)
    return p


def _plugin_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plugin",
        action="append",
        metavar="FILE_OR_MODULE",
        help="a Python file or module that registers schemes, imported before the config is "
        "read (repeatable; entry points of the group nwmr_jax.schemes load by themselves)",
    )


def set_cpu_devices(n: int | None = None) -> None:
    """Ask XLA for `n` CPU devices (default: usable cores) unless XLA_FLAGS already does.

    Works only before jax is imported; an explicit `n` (--devices) replaces a value in
    XLA_FLAGS, NWMR_CPU_DEVICES replaces the default. A bad --devices, NWMR_CPU_DEVICES or
    XLA_FLAGS is a `ConfigError`; more devices than usable cores is a warning.
    """
    from .specs import ConfigError, warn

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


def _out_dir(arg: str | None, config: str) -> Path:
    """The command's output folder (default results/<stem>), created and checked writable."""
    from .outdir import prepare

    return prepare(Path(arg) if arg else Path("results") / Path(config).stem)


def cmd_run(args) -> int:
    from . import config as cfgmod
    from .budget import check, recorded_bytes
    from .outdir import Lock

    cfg = cfgmod.load(args.config)
    if args.seed is not None:
        cfg = cfgmod.with_seed(cfg, args.seed)
    check(
        recorded_bytes(cfg),
        f"{args.config}: the recorded trajectory of {cfg.spec.n_steps} steps",
        "record fewer steps (sim.record_every) or a shorter sim.horizon",
    )
    out = _out_dir(args.out, args.config)
    with Lock(out, "nwmr run"):
        return _run(args, cfg, out)


RUN_FILES = ("trajectory.parquet", "metrics.json", "run.png")
TUNE_FILES = (
    "tuned.toml",
    "history.csv",
    "heldout.csv",
    "manifest.json",
    "history.png",
    "compare.png",
    "report.html",
)


def _run(args, cfg, out: Path) -> int:
    import jax
    import numpy as np

    from . import summary
    from .dtype import float_dtype
    from .outdir import remove_stale
    from .results import signals_frame, write_json, write_parquet
    from .sim import make_rollout

    remove_stale(out, RUN_FILES)  # an earlier run's files never sit beside this run's

    rollout = jax.jit(make_rollout(cfg.spec, record=True))
    t0 = time.perf_counter()
    compiled = rollout.lower(cfg.scenario).compile()
    t1 = time.perf_counter()
    m, sig = compiled(cfg.scenario)
    jax.block_until_ready(m)
    t2 = time.perf_counter()
    traj = signals_frame(sig)
    metrics = {k: np.asarray(v).item() for k, v in m.items()}
    info = {
        "config": str(args.config),
        "scheme": cfg.spec.scheme,
        "dt": cfg.spec.dt,
        "horizon": cfg.spec.horizon,
        "n_steps": cfg.spec.n_steps,
        "dtype": str(np.dtype(float_dtype())),
        "compile_s": round(t1 - t0, 3),
        "run_s": round(t2 - t1, 3),
    }
    write_parquet(traj, out / "trajectory.parquet")
    write_json({"metrics": metrics, "run": info}, out / "metrics.json")
    if not args.no_plot:
        from .plots import run_figure, run_info
        from .results import save_figure

        title = f"{cfg.spec.scheme}: {args.config} ({cfg.spec.horizon:g} s)"
        save_figure(run_figure(traj, run_info(cfg, title)), out / "run.png")
    print(summary.run_table(metrics))
    if cfg.spec.detection is not None:
        for n in cfg.spec.detection.estimates:
            print(
                f"detection {n}: first alarm {metrics[f'det_{n}_t_alarm']:.4g} s, false alarm "
                f"{bool(metrics[f'det_{n}_false_alarm'])}, detected "
                f"{bool(metrics[f'det_{n}_detected'])}, delay {metrics[f'det_{n}_delay']:.4g} s"
            )
    print(
        f"\n{cfg.spec.scheme}: {cfg.spec.n_steps} steps of {cfg.spec.dt:g} s in "
        f"{info['run_s']:.2f} s (compile {info['compile_s']:.2f} s), {info['dtype']}; "
        f"wrote {out}/"
    )
    if metrics["diverged"]:
        print("warning: the run diverged (non-finite or out-of-bounds state)", file=sys.stderr)
    return 0


def cmd_list(args) -> int:
    print(_list_text())
    return 0


def _list_text() -> str:
    """What `nwmr list` prints: each section's names in one column as wide as the longest."""
    from .faults import KINDS
    from .references import REFERENCES
    from .robot import MODELS, PLANTS
    from .schemes import SCHEMES
    from .tables import text_table

    def first_line(cls):
        return cls.__doc__.splitlines()[0]

    sections = [
        ("schemes:", [[n, f"[{s.plant} plant]", s.doc] for n, s in SCHEMES.items()]),
        ("references (reference.kind):", [[n, first_line(c)] for n, c in REFERENCES.items()]),
        ("models (model.kind):", [[n, first_line(c)] for n, c in MODELS.items()]),
        ("plants:", [[n, pk.doc] for n, pk in PLANTS.items()]),
        ("fault kinds ([[faults]] keys):", [[n, doc] for n, doc in KINDS.items()]),
    ]
    out = []
    for title, rows in sections:
        out += [title, text_table(None, rows, "l" * len(rows[0]), indent="  ", sep=" ")]
    return "\n".join(out)


def cmd_keys(args) -> int:
    from .config import key_reference
    from .docgen import write_block

    ref = key_reference()
    if not args.write:
        print(ref)
        return 0
    changed = write_block(args.write, "keys", ref)
    print(f"{'updated' if changed else 'unchanged:'} the key reference in {args.write}")
    return 0


def cmd_sweep(args) -> int:
    from . import summary, sweep_spec
    from . import sweep as sw
    from .config import ConfigError
    from .outdir import Lock

    sw.init_distributed()
    spec = sweep_spec.load_spec(args.spec)
    if args.chunk is not None and not 1 <= args.chunk <= 2**22:
        raise ConfigError(f"--chunk {args.chunk}: out of range; allowed: [1, {2**22}]")
    sw.check_runnable(spec)
    import jax

    print(sw.plan(spec, args.chunk), flush=True)
    sw.check_sizes(spec, args.chunk)
    out = _out_dir(args.out, args.spec)
    if args.resume:
        sw.check_resume(spec, out, args.chunk)
    first = jax.process_index() == 0
    again = f"nwmr sweep {args.spec} --out {out}" + (f" --chunk {args.chunk}" if args.chunk else "")
    _ON_INTERRUPT["note"] = (
        f"finished chunks are kept in {out}/chunks; resume with: {again} --resume"
    )
    with Lock(out, f"nwmr sweep {args.spec}") if first else _nothing():
        if spec.tune is not None:  # a tuned comparison (compare.py)
            return _tuned_comparison(spec, out, args)
        man = sw.sweep(spec, out, args.chunk, args.resume, not args.no_progress)
        if man is None:
            print(f"process {jax.process_index()}: chunks written to {out}/chunks")
            return 0
        _ON_INTERRUPT["note"] = (
            f"the results are in {out}; redraw the figures with: nwmr plot {out}"
        )
        if not args.no_plot:
            _sweep_figures(out, spec.plot_metrics, spec.bins)
        if not args.no_report:
            _report(out)
    print(summary.sweep_table(out, spec.plot_metrics))
    if man.get("detection"):
        print(summary.detection_lines(out, man["detection"]))
    if len(man["schemes"]) >= 2:
        print("\n" + summary.paired_table(out, spec.plot_metrics))
    print(
        f"\n{man['n_total']} draws x {len(man['schemes'])} schemes in {man['wall_s']:.1f} s "
        f"({man['robot_steps_per_s']:.3g} robot-steps/s, compile "
        f"{sum(man['compile_s'].values()):.1f} s); wrote {out}/"
    )
    return 0


def _nothing():
    import contextlib

    return contextlib.nullcontext()


def _sweep_figures(out: Path, metrics, bins: int) -> list:
    from .plots import sweep_figures
    from .results import save_figure
    from .study import study_from_manifest
    from .sweep import SweepResult

    res = SweepResult.read(out)  # every file checked against the manifest's checksums
    study = study_from_manifest(res.manifest)
    figs = sweep_figures(res.draws, res.paired, res.sensitivity, study, list(metrics), bins)
    written = [save_figure(fig, out / name) for name, fig in figs]
    if res.manifest.get("detection"):
        written += _detection_figures(out, res.draws, res.manifest["detection"])
    return written


def _detection_figures(out: Path, draws, det: dict) -> list:
    """`roc_<estimate>.png` and `delay_<estimate>.png` from detection.csv / _summary.csv."""
    import pandas as pd

    from .plots import delay_figure, roc_figure
    from .results import save_figure

    table = pd.read_csv(out / "detection.csv")
    ops = pd.read_csv(out / "detection_summary.csv")
    by = det["by"]
    written = []
    for est in dict.fromkeys(e for es in det["estimates"].values() for e in es):
        written.append(save_figure(roc_figure(table, ops, est, by), out / f"roc_{est}.png"))
        fig = delay_figure(draws, table, ops, est, by)
        written.append(save_figure(fig, out / f"delay_{est}.png"))
    return written


def _report(out: Path) -> None:
    from .report import write_report

    print(f"report: {write_report(out)}")


def cmd_plot(args) -> int:
    from .outdir import Lock
    from .sweep import SweepResult

    out = Path(args.dir)
    res = SweepResult.read(out)
    man, draws = res.manifest, res.draws
    metrics = args.metrics or man["plots"]["metrics"]
    from .config import ConfigError

    have = [c for c in draws.columns if c not in ("draw", "scheme", "diverged", *man["drawn"])]
    for m in metrics:
        if m not in have:
            raise ConfigError(f"--metrics {m}: not a metric of {out}/draws.parquet; allowed: "
                              f"{', '.join(have)}")  # fmt: skip
    with Lock(out, "nwmr plot"):
        written = _sweep_figures(out, metrics, man["plots"]["bins"])
    print(f"wrote {len(written)} figures to {out}/")
    return 0


def cmd_report(args) -> int:
    from .config import ConfigError
    from .report import write_report

    out = Path(args.dir)
    if not out.is_dir():
        raise ConfigError(
            f"{out}: not a folder; give the --out folder of a sweep, tune or reproduce"
        )
    print(f"wrote {write_report(out)}")
    return 0


def _tuned_comparison(spec, out, args) -> int:
    import jax

    from . import compare, summary

    if args.resume or jax.process_count() > 1:
        from .config import ConfigError

        raise ConfigError(
            f"{spec.source}: tune: a tuned comparison runs in one process without --resume"
        )

    def figures(folder, s):
        if not args.no_plot:
            _sweep_figures(folder, s.plot_metrics, s.bins)

    man = compare.run(spec, out, args.chunk, not args.no_progress, figures)
    for name, t in man["tunes"].items():
        print(
            f"tuned {name}: objective {t['objective_start']:.6g} -> {t['objective_tuned']:.6g} "
            f"({t['evaluations']} evaluations, {t['stop_reason']})"
        )
    for kind in ("default", "tuned"):
        print(f"\n{kind} gains:")
        print(summary.sweep_table(out / kind, spec.plot_metrics))
    print(f"\ntuned comparison in {man['wall_s']:.1f} s; wrote {out}/ (comparison.csv)")
    if not args.no_report:
        for kind in ("default", "tuned"):
            _report(out / kind)
        _report(out)
    return 0


def cmd_tune(args) -> int:
    from . import tune
    from .config import ConfigError

    spec = tune.load_spec(args.spec)
    if args.steps is not None:
        if not 1 <= args.steps <= 100000:
            raise ConfigError(f"--steps {args.steps}: out of range; allowed: [1, 100000]")
        spec = spec.with_overrides(steps=args.steps)
    import jax
    import numpy as np

    from .budget import check, device_bytes, grad_bytes
    from .dtype import float_dtype
    from .outdir import Lock

    print(
        f"{spec.source}: {len(spec.keys)} gains of {spec.config.spec.scheme}, "
        f"{spec.n_total} draw(s) x {spec.config.spec.n_steps} steps, {spec.optimizer} "
        f"up to {spec.settings.steps} steps (tol {spec.settings.tol:g} over "
        f"{spec.settings.window}), {jax.local_device_count()} {jax.default_backend()} "
        f"device(s)",
        flush=True,
    )
    check(
        grad_bytes(spec.config, spec.n_total, np.dtype(float_dtype()).itemsize),
        f"{spec.source}: the gradient through {spec.n_total} draw(s) x "
        f"{spec.config.spec.n_steps} steps",
        "use fewer draws (n_draws) or a shorter horizon (override.sim.horizon)",
        device_bytes(),
    )
    out = _out_dir(args.out, args.spec)
    with Lock(out, f"nwmr tune {args.spec}"):
        return _tune(args, tune, spec, out)


def _tune(args, tune, spec, out: Path) -> int:
    from . import summary
    from .outdir import remove_stale

    remove_stale(out, TUNE_FILES)  # an earlier tune's files never sit beside this tune's
    kept = {"step": None}

    def on_accept(step, best, history):
        try:
            tune.write_tuned(spec, best, history, out)
        except OSError as exc:  # keep tuning; the gains are printed instead
            gains = ", ".join(f"{k} = {best[k]:.6g}" for k in spec.keys)
            print(f"warning: cannot write {out}/tuned.toml ({exc}); best: {gains}",
                  file=sys.stderr)  # fmt: skip
            return
        kept["step"] = step
        _ON_INTERRUPT["note"] = (
            f"the best gains so far (step {step}) are in {out}/tuned.toml, the history in "
            f"{out}/history.csv; go on from them with tuned.toml as the base"
        )

    try:
        result = tune.tune(spec, progress=not args.no_progress, on_accept=on_accept)
    except Exception:
        if kept["step"] is not None:
            print(f"error: the tune failed; the best gains so far (step {kept['step']}) are "
                  f"in {out}/tuned.toml", file=sys.stderr)  # fmt: skip
        raise
    man = tune.write_outputs(spec, result, out, plot=not args.no_plot)
    print(summary.gain_table(man["gains"]))
    if man["rejected_steps"]:
        print(
            f"warning: {len(man['rejected_steps'])} step(s) rejected (non-finite objective or "
            f"gradient: a draw diverged), at {man['rejected_steps']}",
            file=sys.stderr,
        )
    print(
        f"\nobjective {man['initial_objective']:.6g} -> {man['final_objective']:.6g} "
        f"(best at step {man['best_step']}; stopped: {man['stop_reason']}) in "
        f"{man['wall_s']:.1f} s (compile {man['compile_s']:.1f} s); wrote {out}/"
    )
    print(tune.spent_line(man))
    held = man["heldout"]
    for r in held["rows"]:
        if r["quantity"] == "objective" or len(held["rows"]) <= 8:
            print(
                f"  held-out ({r['n_draws']} draws, seed {held['seed']}, {r['horizon_s']:g} s) "
                f"{r['quantity']}: {r['start_mean']:.6g} -> {r['tuned_mean']:.6g} "
                f"({100 * r['change']:+.1f} %; diff CI [{r['mean_diff_ci_low']:.3g}, "
                f"{r['mean_diff_ci_high']:.3g}]), tuned wins {100 * r['win_rate']:.0f} %"
            )
    if not args.no_report:
        _report(out)
    return 0


def cmd_bench(args) -> int:
    from .bench import main as bench_main

    _ON_INTERRUPT["note"] = "nothing was written (bench writes its files at the end)"
    return bench_main(args)


def cmd_reproduce(args) -> int:
    from . import reproduce
    from .outdir import Lock

    reproduce.check(args.name, args.horizon)
    out = _out_dir(args.out, args.name)
    again = f"nwmr reproduce {args.name} --out {out}" + (
        f" --horizon {args.horizon:g}" if args.horizon else ""
    )
    _ON_INTERRUPT["note"] = f"what was finished is in {out}; run it again with: {again}"
    with Lock(out, f"nwmr reproduce {args.name}"):
        written = reproduce.run(args.name, out, args.horizon)
    print(f"reproduce {args.name}: wrote " + ", ".join(str(p) for p in written))
    if not args.no_report:
        _report(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
