"""The figures' style: one place for colours per scheme, fonts, sizes and resolution.

A scheme's colour is its position in the study's scheme list (the spec's `schemes`, or the
runs of a reproduce figure in their order), so it keeps its colour across every figure of a
study: histogram, ECDF, scatter, paired and forest plots. Figures are created here as plain
`matplotlib.figure.Figure` objects (no pyplot state, no backend chosen on import); saving is
`results.save_figure`.
"""

from __future__ import annotations

import contextlib
import textwrap
from collections.abc import Iterable, Iterator

import matplotlib
from matplotlib.figure import Figure

# colour-blind-safe (Okabe-Ito), then matplotlib's tab10 for long scheme lists
PALETTE = (
    "#0072B2",
    "#D55E00",
    "#009E73",
    "#CC79A7",
    "#E69F00",
    "#56B4E9",
    "#000000",
    "#F0E442",
    "#8c564b",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)
REFERENCE = "#444444"  # reference trajectories, truths
FAULT = "#D55E00"  # shading of fault windows
DISTURBANCE = "#0072B2"  # shading of disturbance windows
LIMIT = "#B22222"  # saturation limits
DPI = 110
WIDTH = 11.0  # inches: a full-width figure
PANEL_HEIGHT = 3.6  # inches per row of panels
RC = {
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "figure.titlesize": 11.0,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.2,
    "savefig.dpi": DPI,
}


def color(i: int) -> str:
    """The colour of the i-th scheme of a study."""
    return PALETTE[i % len(PALETTE)]


def scheme_colors(schemes: Iterable[str]) -> dict[str, str]:
    """Scheme -> colour, by position in the study's scheme list."""
    return {s: color(i) for i, s in enumerate(schemes)}


@contextlib.contextmanager
def context() -> Iterator[None]:
    """The style's rc parameters for the figures built inside (fonts are fixed at artist
    creation, so build a figure inside this context)."""
    with matplotlib.rc_context(RC):
        yield


def figure(rows: int = 1, cols: int = 1, width: float = WIDTH, height: float | None = None):
    """A new constrained-layout Figure with a rows x cols grid of axes (always 2-D)."""
    fig = Figure(figsize=(width, height or PANEL_HEIGHT * rows), layout="constrained")
    ax = fig.subplots(rows, cols, squeeze=False)
    return fig, ax


CHAR_EM = 0.55  # the mean width of a character of the default sans font, in em (a bound)


def wrap(text: str, width_in: float, fontsize: float) -> str:
    """`text` broken into lines (at spaces, each line kept) that fit `width_in` inches at
    `fontsize` points, so that a title or label is never clipped at the canvas' edges."""
    chars = max(12, int(0.94 * width_in * 72.0 / (CHAR_EM * fontsize)))
    lines = []
    for line in text.splitlines():
        if len(line) > chars and "  (" in line:  # a title: what, then the study on its own
            what, _, study = line.partition("  (")
            lines += [textwrap.fill(what, chars), textwrap.fill(f"({study}", chars)]
        else:
            lines.append(textwrap.fill(line, chars))
    return "\n".join(lines)


def suptitle(fig: Figure, text: str) -> None:
    """The figure's title, wrapped to its width."""
    fig.suptitle(wrap(text, fig.get_figwidth(), RC["figure.titlesize"]))


def figure_with_legends(
    rows: int, cols: int, width: float, height: float, legend_height: float, shared: bool = False
) -> tuple[Figure, list, list]:
    """A constrained-layout Figure with a rows x cols grid of panels, each row with a row of
    its own below it for legends (empty axes, axis off), so that a legend never covers data:
    one legend axes under each panel, or with `shared` one under each row of panels; (fig,
    panels, legend axes), nested lists by row."""
    fig = Figure(figsize=(width, (height + legend_height) * rows), layout="constrained")
    gs = fig.add_gridspec(2 * rows, cols, height_ratios=[height, legend_height] * rows)
    panels = [[fig.add_subplot(gs[2 * r, c]) for c in range(cols)] for r in range(rows)]
    if shared:
        legends = [[fig.add_subplot(gs[2 * r + 1, :])] for r in range(rows)]
    else:
        legends = [[fig.add_subplot(gs[2 * r + 1, c]) for c in range(cols)] for r in range(rows)]
    for row in legends:
        for a in row:
            a.set_axis_off()
    return fig, panels, legends
