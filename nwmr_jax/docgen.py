"""The generated parts of the documentation, so that they cannot drift from the code.

A generated part is the text between `<!-- NAME:begin -->` and `<!-- NAME:end -->` in a
Markdown file; everything around it is written by hand. The parts:

- `docs/keys.md`, block `keys`: every config key (`config.key_reference`);
- `docs/commands.md`, one block `options:COMMAND` per `nwmr` command: its usage and every
  argument with its default and help, read from the argparse parser (a command without a
  section gets one at the end of the page, where its prose goes);
- `docs/sections.md`, block `schemes`: every registered scheme with its plant;
- `docs/api/more.md`, block `api:more`: a `:::` directive for every module of the package
  that no other API page documents (a module added later is on the site at once);
- `README.md`, block `commands`: the table of commands.

`python -m nwmr_jax.docgen [--check] [ROOT]` rewrites them in the checkout at ROOT (default:
the current folder); `--check` writes nothing and exits with status 1 when a part is stale
(what `tests/test_docs.py` asserts).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from .specs import ConfigError, read_text

KEYS_FILE = Path("docs/keys.md")
COMMANDS_FILE = Path("docs/commands.md")
SCHEMES_FILE = Path("docs/sections.md")
API_DIR = Path("docs/api")
API_MORE = API_DIR / "more.md"
_DIRECTIVE = re.compile(r"^::: (nwmr_jax(?:\.\w+)*)\s*$", re.M)
README = Path("README.md")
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
    from .results import atomic_write

    path = Path(path)
    text = _read(path)
    new = replace_block(text, name, content, str(path))
    if new != text:
        atomic_write(path, lambda tmp: Path(tmp).write_text(new, encoding="utf-8"))
    return new != text


def _commands(parser: argparse.ArgumentParser) -> dict[str, tuple[str, argparse.ArgumentParser]]:
    """name -> (one-line help, subparser) for every subcommand, in the parser's order."""
    # argparse has no public way to list subcommands; its _SubParsersAction is the one place
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help or "" for a in sub._choices_actions}
    return {name: (helps.get(name, ""), p) for name, p in sub.choices.items()}


def _arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in p._actions if not isinstance(a, argparse._HelpAction)]


def _metavar(a: argparse.Action) -> str:
    if a.nargs == 0:
        return ""
    m = a.metavar or a.dest.upper()
    if a.nargs == "+":
        return f"{m} [{m} ...]"
    if a.nargs == "*":
        return f"[{m} ...]"
    if a.nargs == "?":
        return f"[{m}]"
    return m


def _usage(name: str, p: argparse.ArgumentParser) -> str:
    parts = [f"nwmr {name}"]
    for a in _arguments(p):
        if not a.option_strings:
            parts.append(_metavar(a))
        else:
            flag = " ".join(x for x in (a.option_strings[0], _metavar(a)) if x)
            parts.append(flag if a.required else f"[{flag}]")
    return " ".join(parts)


def _cell(text: str) -> str:
    """Text safe in a Markdown table cell: no pipes, newlines or HTML (`<config name>`)."""
    return text.replace("|", "\\|").replace("\n", " ").replace("<", "&lt;")


def _sentence(text: str) -> str:
    text = _cell(text.strip())
    return text[:1].upper() + text[1:] + ("" if text.endswith(".") else ".")


def command_reference(parser: argparse.ArgumentParser) -> dict[str, str]:
    """Per command: a Markdown block of its usage and a table of every argument."""
    out = {}
    for name, (doc, p) in _commands(parser).items():
        lines = [_sentence(doc), ""] if doc else []
        lines += ["```text", _usage(name, p), "```"]
        args = _arguments(p)
        if args:
            lines += ["", "| argument | default | meaning |", "| --- | --- | --- |"]
        for a in args:
            flag = ", ".join(a.option_strings) or a.dest.upper()
            mv = _metavar(a)
            label = f"`{flag} {mv}`" if a.option_strings and mv else f"`{flag}`"
            default = (
                ""
                if a.default in (None, False, argparse.SUPPRESS) or not a.option_strings
                else f"`{a.default}`"
            )
            lines.append(f"| {label} | {default} | {_cell(a.help or '')} |")
        out[name] = "\n".join(lines)
    return out


def command_table(parser: argparse.ArgumentParser) -> str:
    """The README's table: one row per command, linked to its section, with its help."""
    lines = ["| command | what it does |", "| --- | --- |"]
    for name, (doc, p) in _commands(parser).items():
        pos = " ".join(_metavar(a) for a in _arguments(p) if not a.option_strings)
        usage = f"nwmr {name}{' ' + pos if pos else ''}"
        lines.append(f"| [`{usage}`]({COMMANDS_FILE}#nwmr-{name}) | {_cell(doc)} |")
    return "\n".join(lines)


def scheme_table() -> str:
    """Every registered scheme: name, plant, one-line description."""
    from .schemes import SCHEMES

    lines = ["| scheme | plant | what |", "| --- | --- | --- |"]
    lines += [f"| `{n}` | {s.plant} | {_cell(s.doc)} |" for n, s in SCHEMES.items()]
    return "\n".join(lines)


def modules(root: str | Path = ".") -> list[str]:
    """Every public module of the package in the checkout at `root`, by its dotted name."""
    pkg = Path(root) / "nwmr_jax"
    names = []
    for f in sorted(pkg.rglob("*.py")):
        parts = f.relative_to(pkg.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if not any(p.startswith("_") for p in parts):
            names.append(".".join(parts))
    return names


def api_directives(root: str | Path = ".") -> dict[Path, list[str]]:
    """Per API page (except the generated one): the objects its `:::` directives render."""
    out = {}
    for page in sorted((Path(root) / API_DIR).glob("*.md")):
        if page.name != API_MORE.name:
            out[page] = _DIRECTIVE.findall(_read(page))
    return out


def api_more(root: str | Path = ".") -> str:
    """`:::` directives for the modules no hand-written API page documents."""
    done = {name for names in api_directives(root).values() for name in names}
    rest = [m for m in modules(root) if m not in done]
    if not rest:
        return "Every module is on one of the pages above."
    return "\n\n".join(f"::: {m}" for m in rest)


def generated(root: str | Path = ".") -> dict[Path, str]:
    """The new text of every file that has generated parts, from the checkout at `root`."""
    from .cli import _parser
    from .config import key_reference

    root = Path(root)
    parser = _parser()
    files = {}
    path = root / KEYS_FILE
    files[path] = replace_block(_read(path), "keys", key_reference(), str(path))

    path = root / COMMANDS_FILE
    text = _read(path)
    ref = command_reference(parser)
    blocks = {n.split(":", 1)[1] for n in block_names(text) if n.startswith("options:")}
    if stale := sorted(blocks - set(ref)):
        raise ConfigError(f"{path}: has an options block for unknown command(s) {stale}")
    for name in ref:
        if name not in blocks:  # a new command: a section at the end, for its prose
            begin, end = markers(f"options:{name}")
            text = f"{text.rstrip()}\n\n## `nwmr {name}`\n\n{begin}\n{end}\n"
    for name, content in ref.items():
        text = replace_block(text, f"options:{name}", content, str(path))
    files[path] = text

    path = root / SCHEMES_FILE
    files[path] = replace_block(_read(path), "schemes", scheme_table(), str(path))

    path = root / API_MORE
    files[path] = replace_block(_read(path), "api:more", api_more(root), str(path))

    path = root / README
    files[path] = replace_block(_read(path), "commands", command_table(parser), str(path))
    return files


def _read(path: Path) -> str:
    """The text of a Markdown file, or a one-line ConfigError saying why it cannot be read."""
    return read_text(path, "Markdown")


def stale(root: str | Path = ".") -> list[Path]:
    """The files whose generated parts differ from what the code generates now."""
    return [p for p, text in generated(root).items() if _read(p) != text]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m nwmr_jax.docgen", description=__doc__.split("\n")[0]
    )
    ap.add_argument("root", nargs="?", default=".", help="the checkout (default: .)")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 when stale")
    args = ap.parse_args(argv)
    try:
        if args.check:
            old = stale(args.root)
            for p in old:
                print(f"stale: {p} (run: python -m nwmr_jax.docgen)", file=sys.stderr)
            return 1 if old else 0
        from .results import atomic_write

        for path, text in generated(args.root).items():
            if _read(path) != text:
                atomic_write(path, lambda tmp, text=text: Path(tmp).write_text(text, "utf-8"))
                print(f"updated {path}")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
