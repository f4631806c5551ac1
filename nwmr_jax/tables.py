"""Plain-text and Markdown tables whose columns are as wide as their longest cell.

What `nwmr list`, `nwmr run`, `nwmr tune` and `nwmr bench` print, so that a long scheme or
key name (`fuzzy_ifo_smc_eso`, a user's own scheme) never runs into the next column.
"""

from __future__ import annotations

from collections.abc import Sequence


def _widths(header: Sequence[str] | None, rows: Sequence[Sequence[str]]) -> list[int]:
    table = ([list(header)] if header else []) + [list(r) for r in rows]
    n = len(table[0]) if table else 0
    if any(len(r) != n for r in table):
        raise ValueError(f"every row needs {n} cells")
    return [max(len(r[i]) for r in table) for i in range(n)]


def _pad(cell: str, width: int, a: str) -> str:
    return cell.rjust(width) if a == "r" else cell.ljust(width)


def text_table(
    header: Sequence[str] | None,
    rows: Sequence[Sequence[str]],
    align: str,
    indent: str = "",
    sep: str = "  ",
) -> str:
    """Rows of cells (strings) in aligned columns; `align` has one `l` or `r` per column.

    With a header, a line of dashes follows it. Trailing spaces are stripped.

    >>> print(text_table(["name", "n"], [["a", "1"], ["long_name", "10"]], "lr"))
    name        n
    -------------
    a           1
    long_name  10
    """
    ws = _widths(header, rows)
    if len(align) != len(ws):
        raise ValueError(f"align {align!r}: one 'l' or 'r' per column")

    def line(cells):
        return (
            indent + sep.join(_pad(c, w, a) for c, w, a in zip(cells, ws, align, strict=True))
        ).rstrip()

    out = []
    if header:
        out += [line(header), indent + "-" * (sum(ws) + len(sep) * (len(ws) - 1))]
    return "\n".join(out + [line(r) for r in rows])


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]], align: str) -> str:
    """A Markdown table padded so that its pipes line up in plain text too.

    >>> print(markdown_table(["scheme", "n"], [["fuzzy_ifo_smc_eso", "1"]], "lr"))
    | scheme            |   n |
    | ----------------- | --: |
    | fuzzy_ifo_smc_eso |   1 |
    """
    ws = [max(3, w) for w in _widths(header, rows)]
    if len(align) != len(ws):
        raise ValueError(f"align {align!r}: one 'l' or 'r' per column")
    rule = ["-" * w if a == "l" else "-" * (w - 1) + ":" for w, a in zip(ws, align, strict=True)]

    def line(cells):
        return (
            "| "
            + " | ".join(_pad(c, w, a) for c, w, a in zip(cells, ws, align, strict=True))
            + " |"
        )

    return "\n".join([line(header), "| " + " | ".join(rule) + " |"] + [line(r) for r in rows])
