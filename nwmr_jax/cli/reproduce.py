"""`nwmr reproduce NAME`: the dissertation's figures and tables from the committed configs."""

from __future__ import annotations

from ..reproduce import TARGETS, check
from . import common

NAME = "reproduce"
HELP = "the dissertation's figures and tables"


def add_arguments(p) -> None:
    p.add_argument(
        "name",
        help="what to reproduce: " + "; ".join(f"{k} ({v[2]})" for k, v in TARGETS.items()),
    )
    common.add_out(p, "results/<name>")
    p.add_argument(
        "--horizon", type=float, metavar="T", help="shorten every run to T seconds (quick look)"
    )
    common.add_x64(p)
    common.add_no_compile_cache(p)
    common.add_no_plot(p)
    common.add_no_report(p)
    common.add_plugin(p)


def execute(args) -> int:
    from .. import reproduce  # deferred: the targets import jax

    check(args.name, args.horizon)
    out = common.out_dir(args.out, args.name)
    again = f"nwmr reproduce {args.name} --out {out}" + (
        f" --horizon {args.horizon:g}" if args.horizon else ""
    )
    with common.lock(out, f"nwmr reproduce {args.name}"):
        common.on_interrupt(
            f"{out} holds no finished reproduction (an earlier one was removed); run it again "
            f"with: {again}"
        )
        written = reproduce.run(args.name, out, args.horizon, plot=not args.no_plot)
        common.on_interrupt(f"the reproduction is in {out} (manifest.json); the report not")
    print(f"reproduce {args.name}: wrote " + ", ".join(str(p) for p in written))
    if not args.no_report:
        common.write_report(out)
    return 0
