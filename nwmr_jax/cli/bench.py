"""`nwmr bench`: robot-steps/s per scheme, batch size, device set and dtype (and, with --tune,
the gradient costs and the tuners' race)."""

from __future__ import annotations

from . import common

NAME = "bench"
HELP = "robot-steps/s per scheme, batch size, devices, dtype"


def add_arguments(p) -> None:
    common.add_out(p, "none: print only; with DIR, also bench.csv, bench.json and bench.md")
    p.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        metavar="N",
        help="batch sizes (default 1 64 1024 8192 65536)",
    )
    p.add_argument(
        "--n-steps",
        type=int,
        default=2000,
        metavar="N",
        help="control steps per rollout (default 2000)",
    )
    common.add_schemes(p, "schemes to measure (default: all)")
    p.add_argument("--quick", action="store_true", help="float32 and all devices only")
    common.add_devices(p)
    p.add_argument(
        "--tune",
        action="store_true",
        help="instead: gradient costs and the tuners' race on the shipped tune specs",
    )
    common.add_plugin(p)


def execute(args) -> int:
    from ..bench import main  # deferred: jax

    common.on_interrupt("nothing was written (bench writes its files at the end)")
    return main(args)
