"""The package's import layers: declared in docs/architecture.md ("Layers"), held here.

Every `import` of a package module is read from the source (those inside functions and under
`if TYPE_CHECKING` too, since a function-level import that closes a circle hides it rather
than removing it). Each module belongs to exactly one declared layer; no module imports from
a higher layer; and the modules form no circle (a package's `__init__` importing its own parts,
or a part importing its package's `__init__`, is by design and left out, as
`import_cycles.py` of the workplace does).

An import inside a function is kept only where it defers a heavy dependency (jax, matplotlib,
pandas, an optional extra), with a comment containing "deferred" that says so: on the import's
line, on a line of the run of import lines (blank lines allowed) above it in the function, or
on the line just above that run.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "nwmr_jax"


def package_modules(pkg: Path = PKG) -> dict[str, Path]:
    """Dotted name (without the package prefix; "" for the package) -> file."""
    out = {}
    for f in sorted(pkg.rglob("*.py")):
        parts = list(f.relative_to(pkg).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _is_pkg(mods: dict[str, Path], m: str) -> bool:
    return mods[m].name == "__init__.py"


def import_edges(pkg: Path = PKG) -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its body."""
    mods = package_modules(pkg)
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        here = ["nwmr_jax", *m.split(".")] if m else ["nwmr_jax"]
        base = here if _is_pkg(mods, m) else here[:-1]
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    b = base[: len(base) - (node.level - 1)]
                    mod = ".".join(b + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            for t in targets:
                if not (t == "nwmr_jax" or t.startswith("nwmr_jax.")):
                    continue
                t = t.removeprefix("nwmr_jax").removeprefix(".")
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t == m or t == "":
                    continue
                if (_is_pkg(mods, m) and t.startswith(m + ".")) or (
                    _is_pkg(mods, t) and m.startswith(t + ".")
                ):
                    continue  # a package's __init__ and its own parts
                edges[m].add(t)
    return edges


def declared_layers(page: Path = ROOT / "docs" / "architecture.md") -> list[tuple[str, list]]:
    """The rows of the "Layers" table: (layer name, module patterns), bottom layer first."""
    text = page.read_text()
    section = text.split("\n## Layers\n", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0].isdigit():
            rows.append((f"layer {cells[0]}", re.findall(r"`([\w.*]+)`", cells[1])))
    return rows


def layer_of(mods, layers) -> dict[str, int]:
    """Module -> index of its layer; a pattern `x.*` is package x and everything inside."""
    out: dict[str, list[int]] = {m: [] for m in mods if m}
    for i, (_, patterns) in enumerate(layers):
        for pat in patterns:
            for m in out:
                if m == pat.removesuffix(".*") or (pat.endswith(".*") and m.startswith(pat[:-1])):
                    out[m].append(i)
    bad = {m: v for m, v in out.items() if len(v) != 1}
    assert not bad, f"modules in no layer or in several (docs/architecture.md, Layers): {bad}"
    return {m: v[0] for m, v in out.items()}


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return comps


def _import_or_blank(line: str) -> bool:
    text = line.strip()
    return not text or text.startswith(("import ", "from "))


def undocumented_imports(pkg: Path = PKG) -> list[str]:
    """The imports inside functions that no "deferred" comment covers (module docstring), as
    "path:line: import"."""
    out = []
    for f in package_modules(pkg).values():
        src = f.read_text()
        lines = src.split("\n")
        noted = {
            tok.start[0]
            for tok in tokenize.generate_tokens(io.StringIO(src).readline)
            if tok.type == tokenize.COMMENT and "deferred" in tok.string
        }
        for fn in ast.walk(ast.parse(src, str(f))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for imp in ast.walk(fn):
                if not isinstance(imp, (ast.Import, ast.ImportFrom)):
                    continue
                first = imp.lineno  # the run of import lines it ends, inside `fn`
                while first - 1 > fn.lineno and _import_or_blank(lines[first - 2]):
                    first -= 1
                if noted.isdisjoint(range(first - 1, (imp.end_lineno or imp.lineno) + 1)):
                    where = f"{f.relative_to(pkg.parent)}:{imp.lineno}"
                    out.append(f"{where}: {lines[imp.lineno - 1].strip()}")
    return list(dict.fromkeys(out))  # an import in a nested function is seen once per function


@pytest.fixture(scope="module")
def graph():
    mods = package_modules()
    layers = declared_layers()
    return mods, import_edges(), layers, layer_of(mods, layers)


def test_every_module_is_in_one_declared_layer(graph):
    mods, _, layers, where = graph
    assert len(layers) >= 6
    assert set(where) == {m for m in mods if m}


def test_no_import_from_a_higher_layer(graph):
    _, edges, layers, where = graph
    up = [
        f"{a} ({layers[where[a]][0]}) imports {b} ({layers[where[b]][0]})"
        for a, targets in edges.items()
        if a
        for b in sorted(targets)
        if where[b] > where[a]
    ]
    assert not up, "\n".join(up)


def test_no_import_circle(graph):
    _, edges, _, _ = graph
    assert circles(edges) == []


def test_the_scan_sees_imports_inside_functions_and_finds_a_circle(tmp_path):
    """The test can fail: a circle closed by an import inside a function is found, and an
    import from a higher layer is reported."""
    pkg = tmp_path / "nwmr_jax"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("def f():\n    from . import high  # hidden\n")
    (pkg / "high.py").write_text("from .low import f\n")
    edges = import_edges(pkg)
    assert edges["low"] == {"high"} and edges["high"] == {"low"}
    assert circles(edges) == [["high", "low"]]
    where = layer_of(package_modules(pkg), [("base", ["low"]), ("top", ["high"])])
    assert where == {"low": 0, "high": 1}


def test_imports_inside_functions_defer_a_heavy_dependency():
    """Every import inside a function says, in a "deferred" comment, what heavy dependency it
    defers (module docstring); any other import belongs at the top of its module."""
    bad = undocumented_imports()
    assert not bad, "imports inside functions without a 'deferred' comment:\n" + "\n".join(bad)


def test_the_deferred_scan_finds_an_undocumented_import(tmp_path):
    """The test can fail: an import inside a function without a "deferred" comment is
    reported; one under such a comment, or in a run of imports below it, is not."""
    pkg = tmp_path / "nwmr_jax"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "mod.py").write_text(
        "def f():\n"
        "    # deferred: jax\n"
        "    import jax\n"
        "\n"
        "    import numpy\n"
        "    x = 1\n"
        "    import json\n"
        "    import math  # deferred: nothing\n"
    )
    assert undocumented_imports(pkg) == ["nwmr_jax/mod.py:7: import json"]
