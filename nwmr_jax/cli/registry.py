"""The `nwmr` argument parser, built from the command modules (one per command).

`parser()` is the whole command line and `commands()` each command's module and subparser:
the documentation generator (`nwmr_jax.docgen`) reads them, so the docs list every flag with
its default and help as `nwmr COMMAND --help` does.
"""

from __future__ import annotations

import argparse

from .. import __version__
from . import bench, keys, listing, plot, report, reproduce, run, sweep, tune, worst

# the commands in the order `nwmr --help` lists them
COMMANDS = (run, listing, keys, sweep, plot, report, tune, bench, reproduce, worst)


class Parser(argparse.ArgumentParser):
    """An argument parser whose unknown-argument error is the subcommand's own: `nwmr sweep
    x.toml --bogus` prints `nwmr sweep`'s usage, not the top-level one."""

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            sub = self._subparsers_by_name.get(getattr(ns, "command", None), self)
            sub.error(f"unrecognized arguments: {' '.join(extra)}")
        return ns


def parser() -> Parser:
    p = Parser(
        prog="nwmr",
        description="Fault-tolerant trajectory tracking of wheeled mobile robots, in JAX.",
    )
    p.add_argument("--version", action="version", version=f"nwmr {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    p._subparsers_by_name = {}
    for mod in COMMANDS:
        c = sub.add_parser(mod.NAME, help=mod.HELP, description=_description(mod))
        mod.add_arguments(c)
        c.set_defaults(func=mod.execute)
        p._subparsers_by_name[mod.NAME] = c
    return p


def _description(mod) -> str:
    """The first paragraph of a command module's docstring, as prose."""
    return " ".join(mod.__doc__.split("\n\n")[0].split()).replace("`", "")


def commands() -> dict[str, tuple[str, argparse.ArgumentParser]]:
    """name -> (one-line help, subparser) of every command, in `nwmr --help`'s order."""
    p = parser()
    return {mod.NAME: (mod.HELP, p._subparsers_by_name[mod.NAME]) for mod in COMMANDS}
