"""`nwmr keys`: the reference of every config key, as Markdown."""

from __future__ import annotations

from ..blocks import write_block
from . import common

NAME = "keys"
HELP = "print the reference of every config key (Markdown)"


def add_arguments(p) -> None:
    p.add_argument(
        "--write",
        metavar="FILE",
        help="rewrite the block between <!-- keys:begin --> and <!-- keys:end --> in FILE "
        "(docs/keys.md) instead of printing",
    )
    common.add_plugin(p)


def execute(args) -> int:
    from ..config import key_reference  # deferred: config imports jax

    ref = key_reference()
    if not args.write:
        print(ref)
        return 0
    changed = write_block(args.write, "keys", ref)
    print(f"{'updated' if changed else 'unchanged:'} the key reference in {args.write}")
    return 0
