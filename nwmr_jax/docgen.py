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
import ast
import re
import sys
from pathlib import Path

from .blocks import block_names, markers, replace_block
from .cli.registry import commands as cli_commands
from .config import key_reference
from .results import atomic_write
from .schemes import SCHEMES
from .specs import ConfigError, read_text

KEYS_FILE = Path("docs/keys.md")
COMMANDS_FILE = Path("docs/commands.md")
SCHEMES_FILE = Path("docs/sections.md")
ARCHITECTURE = Path("docs/architecture.md")
API_DIR = Path("docs/api")
API_MORE = API_DIR / "more.md"
_DIRECTIVE = re.compile(r"^::: (nwmr_jax(?:\.\w+)*)\s*$", re.M)
README = Path("README.md")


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


def command_reference(commands: dict[str, tuple[str, argparse.ArgumentParser]]) -> dict[str, str]:
    """Per command: a Markdown block of its usage and a table of every argument."""
    out = {}
    for name, (doc, p) in commands.items():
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


def command_table(commands: dict[str, tuple[str, argparse.ArgumentParser]]) -> str:
    """The README's table: one row per command, linked to its section, with its help."""
    lines = ["| command | what it does |", "| --- | --- |"]
    for name, (doc, p) in commands.items():
        pos = " ".join(_metavar(a) for a in _arguments(p) if not a.option_strings)
        usage = f"nwmr {name}{' ' + pos if pos else ''}"
        lines.append(f"| [`{usage}`]({COMMANDS_FILE}#nwmr-{name}) | {_cell(doc)} |")
    return "\n".join(lines)


def scheme_table() -> str:
    """Every registered scheme: name, plant, one-line description."""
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


def module_table(root: str | Path = ".") -> str:
    """Every module of the package in the checkout at `root` (its private ones too) with the
    first sentence of its docstring, read from the source (nothing is imported)."""
    pkg = Path(root) / "nwmr_jax"
    lines = ["| module | what |", "| --- | --- |"]
    for f in sorted(pkg.rglob("*.py")):
        parts = f.relative_to(pkg.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        doc = ast.get_docstring(ast.parse(_read(f, "Python"))) or ""
        first = " ".join(doc.split("\n\n")[0].split())
        first = first.split(". ")[0].rstrip(".")
        lines.append(f"| `{name}` | {_cell(first)} |")
    return "\n".join(lines)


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
    root = Path(root)
    commands = cli_commands()
    files = {}
    path = root / KEYS_FILE
    files[path] = replace_block(_read(path), "keys", key_reference(), str(path))

    path = root / COMMANDS_FILE
    text = _read(path)
    ref = command_reference(commands)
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

    path = root / ARCHITECTURE
    files[path] = replace_block(_read(path), "modules", module_table(root), str(path))

    path = root / API_MORE
    files[path] = replace_block(_read(path), "api:more", api_more(root), str(path))

    path = root / README
    files[path] = replace_block(_read(path), "commands", command_table(commands), str(path))
    return files


def _read(path: Path, kind: str = "Markdown") -> str:
    """The text of a file, or a one-line ConfigError saying why it cannot be read."""
    return read_text(path, kind)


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
