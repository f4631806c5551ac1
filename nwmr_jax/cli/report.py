"""`nwmr report DIR`: one self-contained report.html of a study's folder."""

from __future__ import annotations

from pathlib import Path

from ..specs import ConfigError
from . import common

NAME = "report"
HELP = "write DIR/report.html: a study's files on one page"


def add_arguments(p) -> None:
    p.add_argument("dir", help="the --out folder of a sweep, tune or reproduce")
    common.add_plugin(p)


def execute(args) -> int:
    from ..report import write_report  # deferred: matplotlib, pandas

    out = Path(args.dir)
    if not out.is_dir():
        raise ConfigError(
            f"{out}: not a folder; give the --out folder of a sweep, tune or reproduce"
        )
    print(f"wrote {write_report(out)}")
    return 0
