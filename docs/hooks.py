"""MkDocs hook: a docstring's `>>>` examples rendered as a Python session.

mkdocstrings renders docstrings as Markdown, in which a bare `>>> f(1)` line is a nested block
quote. This adds a Markdown preprocessor that wraps every run of lines starting at `>>> `
(up to the next blank line) in a ```pycon fence, outside existing fences. The examples stay
plain doctests in the source.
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
                indent = line[: len(line) - len(line.lstrip())]
                out.append(f"{indent}```pycon")
                while i < len(lines) and lines[i].strip():
                    out.append(lines[i])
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
