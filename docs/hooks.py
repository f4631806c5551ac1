"""MkDocs hook: a docstring's `>>>` examples rendered as a Python session.

mkdocstrings renders docstrings as Markdown, in which a bare `>>> f(1)` line is a nested block
quote, and an indented one a code block without highlighting. This adds a Markdown
preprocessor that puts every run of lines starting at `>>> ` (up to the next blank line) in
a ```pycon fence, outside existing fences; a run indented by 4 or more spaces loses 4 of
them, the indent that made it a code block. The examples stay plain doctests in the source.
"""

from markdown.extensions import Extension
from markdown.preprocessors import Preprocessor
from mkdocs.plugins import event_priority


class _Pycon(Preprocessor):
    def run(self, lines):
        out, i, fenced = [], 0, False
        while i < len(lines):
            line = lines[i]
            if line.lstrip().startswith(("```", "~~~")):
                fenced = not fenced
            elif not fenced and line.lstrip().startswith(">>> "):
                # 4 more spaces of indent make an indented code block: the fence replaces it
                n = len(line) - len(line.lstrip())
                cut = 4 if n >= 4 else 0
                indent = " " * (n - cut)
                out.append(f"{indent}```pycon")
                while i < len(lines) and lines[i].strip():
                    row = lines[i]
                    out.append(row[cut:] if not row[:cut].strip() else row.lstrip())
                    i += 1
                out.append(f"{indent}```")
                continue
            out.append(line)
            i += 1
        return out


class PyconExtension(Extension):
    def extendMarkdown(self, md):
        # before the fenced-code preprocessor (priority 25), after normalize_whitespace (30)
        md.preprocessors.register(_Pycon(md), "nwmr_pycon", 29)


@event_priority(100)  # before mkdocstrings copies the Markdown extensions for docstrings
def on_config(config):
    config.markdown_extensions.append(PyconExtension())
    return config
