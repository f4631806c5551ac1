"""The `nwmr` command line.

    nwmr run CONFIG [--out DIR] [--x64] [--no-plot]   one closed-loop run, recorded
    nwmr list                                         schemes, references, models, fault kinds
    nwmr keys                                         every config key with default and range

A bad config prints one line, `error: <file>: <key> = <value>: <problem>; allowed: ...`,
exits with status 2 and writes nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

EXIT_CONFIG = 2


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_CONFIG
    if getattr(args, "x64", False):
        import jax

        jax.config.update("jax_enable_x64", True)
    from .config import ConfigError

    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nwmr",
        description="Fault-tolerant trajectory tracking of wheeled mobile robots, in JAX.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", help="simulate one scenario and record its trajectory")
    r.add_argument("config", help="scenario TOML file (see configs/)")
    r.add_argument("--out", help="output folder (default: results/<config name>)")
    r.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    r.add_argument("--no-plot", action="store_true", help="skip the PNG figure")
    r.set_defaults(func=cmd_run)

    ls = sub.add_parser("list", help="list schemes, references, models and fault kinds")
    ls.set_defaults(func=cmd_list)

    k = sub.add_parser("keys", help="print the reference of every config key (Markdown)")
    k.add_argument(
        "--readme",
        metavar="FILE",
        help="rewrite the block between <!-- keys:begin --> and <!-- keys:end -->",
    )
    k.set_defaults(func=cmd_keys)
    return p


def _out_dir(arg: str | None, config: str) -> Path:
    from .config import ConfigError

    out = Path(arg) if arg else Path("results") / Path(config).stem
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    return out


def cmd_run(args) -> int:
    import jax
    import numpy as np

    from . import config as cfgmod
    from . import metrics as met
    from .results import signals_frame, write_json, write_parquet
    from .sim import float_dtype, make_rollout

    cfg = cfgmod.load(args.config)
    out = _out_dir(args.out, args.config)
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
        from .plots import run_figure

        run_figure(traj, out / "run.png", f"{cfg.spec.scheme}: {args.config}")
    print(_metrics_table(metrics, met))
    print(
        f"\n{cfg.spec.scheme}: {cfg.spec.n_steps} steps of {cfg.spec.dt:g} s in "
        f"{info['run_s']:.2f} s (compile {info['compile_s']:.2f} s), {info['dtype']}; "
        f"wrote {out}/"
    )
    if metrics["diverged"]:
        print("warning: the run diverged (non-finite or out-of-bounds state)", file=sys.stderr)
    return 0


def _metrics_table(metrics: dict, met) -> str:
    head = f"{'signal':<8}" + "".join(f"{s:>12}" for s in met.STATS)
    rows = [head, "-" * len(head)]
    for s in met.ERROR_SIGNALS:
        rows.append(f"{s:<8}" + "".join(f"{metrics[f'{s}_{k}']:>12.5g}" for k in met.STATS))
    rows.append(f"effort = {metrics['effort']:.5g}   diverged = {bool(metrics['diverged'])}")
    return "\n".join(rows)


def cmd_list(args) -> int:
    from .faults import KINDS
    from .references import REFERENCES
    from .robot import MODELS, PLANTS
    from .schemes import SCHEMES

    print("schemes:")
    for name, s in SCHEMES.items():
        print(f"  {name:<16} [{s.plant} plant] {s.doc}")
    print("references (reference.kind):")
    for name, cls in REFERENCES.items():
        print(f"  {name:<16} {cls.__doc__.splitlines()[0]}")
    print("models (model.kind):")
    for name, cls in MODELS.items():
        print(f"  {name:<16} {cls.__doc__.splitlines()[0]}")
    print("plants:")
    for name, pk in PLANTS.items():
        print(f"  {name:<16} {pk.doc}")
    print("fault kinds ([[faults]] keys):")
    for name, doc in KINDS.items():
        print(f"  {name:<36} {doc}")
    return 0


KEYS_BEGIN, KEYS_END = "<!-- keys:begin -->", "<!-- keys:end -->"


def cmd_keys(args) -> int:
    from .config import ConfigError, key_reference

    ref = key_reference()
    if not args.readme:
        print(ref)
        return 0
    text = Path(args.readme).read_text()
    if KEYS_BEGIN not in text or KEYS_END not in text:
        raise ConfigError(f"{args.readme}: has no {KEYS_BEGIN} ... {KEYS_END} block")
    head, rest = text.split(KEYS_BEGIN, 1)
    tail = rest.split(KEYS_END, 1)[1]
    from .results import atomic_write

    atomic_write(
        args.readme,
        lambda tmp: Path(tmp).write_text(f"{head}{KEYS_BEGIN}\n{ref}\n{KEYS_END}{tail}"),
    )
    print(f"updated the key reference in {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
