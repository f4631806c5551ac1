"""`nwmr list`: the registered schemes, references, models, plants and fault kinds."""

from __future__ import annotations

from . import common

NAME = "list"
HELP = "list schemes, references, models and fault kinds"


def add_arguments(p) -> None:
    common.add_plugin(p)


def execute(args) -> int:
    print(list_text())
    return 0


def list_text() -> str:
    """What `nwmr list` prints: each section's names in one column as wide as the longest."""
    # deferred: the registries import jax
    from ..faults import KINDS
    from ..references import REFERENCES
    from ..robot import MODELS, PLANTS
    from ..schemes import SCHEMES
    from ..tables import text_table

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
