"""Generated blocks of Markdown files: the text between `<!-- NAME:begin -->` and
`<!-- NAME:end -->`, rewritten by code (`docgen`, `nwmr keys --write`) while everything around
it is written by hand."""

from __future__ import annotations

import re
from pathlib import Path

from .specs import ConfigError, read_text

_BLOCK = re.compile(r"<!-- ([\w:.-]+):begin -->")


def markers(name: str) -> tuple[str, str]:
    """The begin and end markers of block `name`."""
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def block_names(text: str) -> list[str]:
    """The names of the generated blocks in `text`, in order."""
    return _BLOCK.findall(text)


def replace_block(text: str, name: str, content: str, source: str) -> str:
    """`text` with the block `name` holding `content`; `source` names the file in errors."""
    begin, end = markers(name)
    if text.count(begin) != 1 or text.count(end) != 1:
        raise ConfigError(f"{source}: needs exactly one {begin} ... {end} block")
    head, rest = text.split(begin)
    body, tail = rest.split(end)
    if _BLOCK.search(body):
        raise ConfigError(f"{source}: a block starts inside {begin} ... {end}")
    return f"{head}{begin}\n{content}\n{end}{tail}"


def write_block(path: str | Path, name: str, content: str) -> bool:
    """Rewrite block `name` of file `path` (atomically); True when the file changed."""
    from .results import atomic_write  # deferred: results imports pandas

    path = Path(path)
    text = read_text(path, "Markdown")
    new = replace_block(text, name, content, str(path))
    if new != text:
        atomic_write(path, lambda tmp: Path(tmp).write_text(new, encoding="utf-8"))
    return new != text
