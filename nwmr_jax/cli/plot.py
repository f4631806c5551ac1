"""`nwmr plot DIR`: redraw a sweep's figures from its files."""

from __future__ import annotations

from pathlib import Path

from ..specs import ConfigError
from . import common

NAME = "plot"
HELP = "redraw a sweep's figures from DIR's files"


def add_arguments(p) -> None:
    p.add_argument("dir", help="a sweep's output folder")
    p.add_argument(
        "--metrics", nargs="+", metavar="M", help="metrics to plot (default: the spec's)"
    )
    common.add_plugin(p)


def execute(args) -> int:
    from ..figures import write_sweep_figures  # deferred: matplotlib, jax
    from ..sweep import SweepResult

    out = Path(args.dir)
    res = SweepResult.read(out)  # every file checked against the manifest's checksums
    man, draws = res.manifest, res.draws
    have = [c for c in draws.columns if c not in ("draw", "scheme", "diverged", *man["drawn"])]
    for m in args.metrics or ():
        if m not in have:
            raise ConfigError(
                f"--metrics {m}: not a metric of {out}/draws.parquet; allowed: {', '.join(have)}"
            )
    with common.lock(out, "nwmr plot"):
        common.on_interrupt(
            f"the results in {out} are untouched; some figures may be missing: run nwmr plot "
            f"{out} again"
        )
        written = write_sweep_figures(res, out, args.metrics)
    print(f"wrote {len(written)} figures to {out}/")
    return 0
