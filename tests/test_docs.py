"""The docs cannot drift from the code: generated parts current, every command and flag
documented, the README a short front page whose links resolve, `nwmr keys --write`."""

import re
import shutil
from pathlib import Path

import pytest

from nwmr_jax import cli, config, docgen
from nwmr_jax.cli import registry as cli_registry
from nwmr_jax.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]
FIX = "run: python -m nwmr_jax.docgen"


def test_key_reference_in_docs_is_current():
    text = (ROOT / "docs/keys.md").read_text()
    block = re.search(r"<!-- keys:begin -->\n(.*)\n<!-- keys:end -->", text, re.S)
    assert block, "docs/keys.md lacks the key reference block"
    assert block.group(1) == config.key_reference(), "run: nwmr keys --write docs/keys.md"


def test_generated_parts_are_current():
    assert docgen.stale(ROOT) == [], FIX


def _sections(text: str) -> dict[str, str]:
    parts = re.split(r"^## `nwmr (\w+)`\s*$", text, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def test_every_command_and_flag_is_on_the_commands_page():
    """Read from argparse's own help text, not from docgen's walk of the parser."""
    parser = cli.parser()
    names = re.findall(r"^    (\w+)\b", parser.format_help(), flags=re.M)
    assert len(names) >= 8 and "run" in names and "reproduce" in names
    sections = _sections((ROOT / "docs/commands.md").read_text())
    assert sorted(sections) == sorted(names), FIX
    readme = (ROOT / "README.md").read_text()
    for name in names:
        helptext = cli_registry.commands()[name][1].format_help()
        # the option column of argparse's help ("  --out DIR   help"), not the help texts
        cols = re.findall(r"^  (-\S.*?)(?:\s{2,}|$)", helptext, flags=re.M)
        flags = {f for c in cols for f in re.findall(r"--[\w-]+", c)} - {"--help"}
        assert name not in ("run", "sweep", "tune") or "--out" in flags, helptext
        missing = [f for f in sorted(flags) if f"`{f}" not in sections[name]]
        assert not missing, f"nwmr {name}: {missing} not on docs/commands.md; {FIX}"
        assert f"[`nwmr {name}" in readme, f"nwmr {name} is not in README's table; {FIX}"


def test_readme_is_a_short_front_page_with_the_ci_test_command():
    raw = (ROOT / "README.md").read_bytes()
    assert len(raw) <= 12 * 1024, f"README.md is {len(raw)} bytes; move detail into docs/"
    lines = raw.decode().splitlines()
    i = lines.index("<!-- test-command -->")
    # .ci/run takes the second line after the marker (the first opens the code block)
    assert lines[i + 1] == "```sh" and lines[i + 3] == "```"
    assert (
        lines[i + 2].startswith("python3 -m pip install -e '.[test]'") and "pytest" in lines[i + 2]
    )


@pytest.mark.parametrize(
    "page", ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md"))]
)
def test_relative_links_resolve(page):
    """mkdocs --strict checks the site's links; this checks README's too, and runs in pytest."""
    path = ROOT / page
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target) or target.startswith("#"):
            continue
        file = (path.parent / target.split("#")[0]).resolve()
        assert file.exists(), f"{page}: link to {target} does not resolve"


def test_every_api_directive_names_a_module_and_every_module_is_on_a_page():
    import importlib.util

    pages = docgen.api_directives(ROOT)
    named = [name for names in pages.values() for name in names]
    assert len(named) == len(set(named)), "a module is on two API pages"
    for name in named:
        assert importlib.util.find_spec(name) is not None, f"docs/api: ::: {name} is no module"
    more = (ROOT / docgen.API_MORE).read_text()
    listed = set(named) | set(re.findall(r"^::: (\S+)$", more, flags=re.M))
    assert listed >= set(docgen.modules(ROOT)), FIX
    assert {"nwmr_jax", "nwmr_jax.sim", "nwmr_jax.observers.eso", "nwmr_jax.tuning.loop"} <= listed


def test_a_new_module_lands_on_the_more_modules_page(tmp_path):
    root = _copy_docs(tmp_path)
    for f in ("__init__.py", "sim.py", "brand_new.py", "_private.py", "tuning/__init__.py"):
        (root / "nwmr_jax" / f).parent.mkdir(parents=True, exist_ok=True)
        (root / "nwmr_jax" / f).write_text('"""A module."""\n')
    assert docgen.modules(root) == [
        "nwmr_jax",
        "nwmr_jax.brand_new",
        "nwmr_jax.sim",
        "nwmr_jax.tuning",
    ]
    assert docgen.api_more(root) == "::: nwmr_jax.brand_new"
    text = docgen.generated(root)[root / docgen.API_MORE]
    assert "<!-- api:more:begin -->\n::: nwmr_jax.brand_new\n<!-- api:more:end -->" in text
    # and on the architecture page's module table, with its docstring's first line
    arch = docgen.generated(root)[root / docgen.ARCHITECTURE]
    assert "| `nwmr_jax.brand_new` | A module |" in arch


def test_replace_block_keeps_the_text_around_it_and_refuses_bad_markers():
    text = "head\n<!-- x:begin -->\nold\n<!-- x:end -->\ntail\n"
    new = docgen.replace_block(text, "x", "new | row", "f.md")
    assert new == "head\n<!-- x:begin -->\nnew | row\n<!-- x:end -->\ntail\n"
    assert docgen.replace_block(new, "x", "new | row", "f.md") == new
    for bad, why in [
        ("no markers", "exactly one"),
        (text + text, "exactly one"),
        ("<!-- x:begin -->\n<!-- y:begin -->\n<!-- y:end -->\n<!-- x:end -->", "inside"),
    ]:
        with pytest.raises(ConfigError, match=f"f.md: .*{why}"):
            docgen.replace_block(bad, "x", "c", "f.md")


def test_nwmr_keys_write_rewrites_any_file_with_markers(tmp_path, capsys):
    page = tmp_path / "page.md"
    page.write_text("# Keys\n\n<!-- keys:begin -->\nstale\n<!-- keys:end -->\n\nafter\n")
    assert cli.main(["keys", "--write", str(page)]) == 0
    text = page.read_text()
    assert text.startswith("# Keys\n\n<!-- keys:begin -->\n| key | default |")
    assert text.endswith(f"{config.key_reference()}\n<!-- keys:end -->\n\nafter\n")
    assert cli.main(["keys", "--write", str(page)]) == 0
    assert page.read_text() == text and "unchanged" in capsys.readouterr().out

    plain = tmp_path / "plain.md"
    plain.write_text("no markers\n")
    assert cli.main(["keys", "--write", str(plain)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(plain) in err[0] and "<!-- keys:begin -->" in err[0]
    assert plain.read_text() == "no markers\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["page.md", "plain.md"]


@pytest.mark.parametrize(
    "make, why",
    [
        (lambda p: None, "no such file"),
        (lambda p: p.mkdir(), "is a directory, not a Markdown file"),
        (lambda p: p.write_bytes(b"\xff\xfe<!-- keys:begin -->\x80"), "not valid Markdown"),
    ],
)
def test_nwmr_keys_write_names_a_file_it_cannot_read(tmp_path, capsys, make, why):
    target = tmp_path / "keys.md"
    make(target)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert cli.main(["keys", "--write", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {target}: {why}" + (" (not UTF-8 text)" if "valid" in why else "")]
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def _copy_docs(tmp_path):
    files = [
        "README.md",
        "docs/keys.md",
        "docs/commands.md",
        "docs/sections.md",
        "docs/architecture.md",
    ]
    for f in files + [str(p.relative_to(ROOT)) for p in (ROOT / "docs/api").glob("*.md")]:
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / f, tmp_path / f)
    return tmp_path


def test_docgen_adds_a_section_for_a_new_command_and_refuses_a_stale_one(tmp_path, capsys):
    root = _copy_docs(tmp_path)
    page = root / "docs/commands.md"
    text = page.read_text()
    cut = re.sub(r"## `nwmr plot`.*?(?=## `nwmr tune`)", "", text, flags=re.S)
    page.write_text(cut)
    assert docgen.main([str(root)]) == 0
    new = page.read_text()
    assert new.startswith(cut.split("<!-- options:run:begin -->")[0])
    plot = new.split("## `nwmr plot`\n\n", 1)[1]
    assert plot.startswith("<!-- options:plot:begin -->\nRedraw a sweep's figures")
    assert "| `--metrics M [M ...]` |" in plot and plot.endswith("<!-- options:plot:end -->\n")

    gone = new.replace("`nwmr plot`", "`nwmr plotted`").replace("options:plot:", "options:x:")
    page.write_text(gone)
    (root / "docs/keys.md").write_text("<!-- keys:begin -->\nstale\n<!-- keys:end -->\n")
    with pytest.raises(ConfigError, match=r"commands.md: has an options block for unknown"):
        docgen.generated(root)
    assert docgen.main([str(root)]) == 2 and "['x']" in capsys.readouterr().err
    assert page.read_text() == gone and "stale" in (root / "docs/keys.md").read_text()


def test_docgen_check_reports_then_fixes_a_stale_part(tmp_path, capsys):
    root = _copy_docs(tmp_path)
    page = root / "docs/commands.md"
    fresh = page.read_text()
    page.write_text(fresh.replace("| `--resume` |", "| `--resumed` |"))
    assert docgen.main(["--check", str(root)]) == 1
    assert "commands.md" in capsys.readouterr().err
    assert docgen.main([str(root)]) == 0
    assert page.read_text() == fresh and docgen.main(["--check", str(root)]) == 0


def test_the_docs_hook_fences_doctest_examples():
    pytest.importorskip("mkdocs", reason="the docs extra is not installed")
    import importlib.util

    spec = importlib.util.spec_from_file_location("hooks", ROOT / "docs/hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    lines = ["Text.", "", ">>> f(1)", "2", "", "```python", ">>> kept", "```", "  >>> g()", "  3"]
    out = hooks._Pycon(None).run(lines + ["", "    >>> h(", "    ...   2)", "    4", "end"])
    assert out == ["Text.", "", "```pycon", ">>> f(1)", "2", "```", "", "```python", ">>> kept",
                   "```", "  ```pycon", "  >>> g()", "  3", "  ```", "", "```pycon",
                   ">>> h(", "...   2)", "4", "end", "```"]  # fmt: skip


def test_the_api_docs_see_every_public_name():
    """mkdocstrings reads `nwmr_jax.__all__` statically (griffe): it must be a literal list,
    or the API index renders none of the public names."""
    griffe = pytest.importorskip("griffe", reason="the docs extra is not installed")
    import nwmr_jax

    static = griffe.load("nwmr_jax", search_paths=[str(ROOT)], resolve_aliases=False).exports
    runtime = getattr(nwmr_jax, "__all__", None)
    assert sorted(map(str, static or [])) == sorted(runtime or []), (
        "write nwmr_jax.__all__ as a literal list of strings"
    )
