"""What a worst-case search and a Sobol study show: their figures and their report sections.

Built from the files a study writes (worst.csv, worst_history.csv, sobol.csv and the
manifest), so that the command line, `nwmr report` and a notebook show the same:

- `worst_figure`: per scheme, the worst objective found so far against the simulations run,
  for the search and for random sampling of the box (the comparison the search must win);
- `sobol_figure`: per metric, the first-order and total Sobol indices of every drawn key,
  grouped by scheme, with their intervals;
- `report_sections`: the report's sections of a worst or Sobol folder (`report.build` shows
  them), given the report's own table renderer.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

KINDS = ("worst", "sobol")


def kind(man: dict | None) -> str | None:
    """ "worst" or "sobol" for the manifest of such a study, else None."""
    k = (man or {}).get("kind")
    return k if k in KINDS else None


def _unit(man: dict, metric: str, scheme: str) -> str | None:
    from ..study import study_from_manifest  # deferred: the report imports this module

    return study_from_manifest({**man, "n_total": 0}).unit(metric, scheme)


def objective_label(man: dict, scheme: str) -> str:
    # deferred: jax (the report imports this module)
    from ..study import with_unit

    o = man["objective"]
    unit = _unit(man, o["metric"], scheme)
    name = f"margin of {o['label']}" if o["requirement"] else o["metric"]
    return with_unit(name, unit)


# --- figures ----------------------------------------------------------------------------


def worst_figure(table: pd.DataFrame, history: pd.DataFrame, man: dict):
    """Per scheme: the worst objective so far against simulations, search and random."""
    from .. import style  # deferred: matplotlib (the report imports this module)

    schemes = list(table.scheme)
    colors = style.scheme_colors(man["schemes"])
    cols = min(2, len(schemes))
    rows = math.ceil(len(schemes) / cols)
    margin = bool(man["objective"]["requirement"])
    init = int(man["settings"]["initial"])
    with style.context():
        fig, ax = style.figure(rows, cols, height=3.4 * rows + 0.4)
        for a in ax.flat[len(schemes) :]:
            a.set_visible(False)
        for a, s in zip(ax.flat, schemes, strict=False):
            r = table[table.scheme == s].iloc[0]
            for method, ls, lab in (("search", "-", "search (CMA-ES)"), ("random", "--", "random")):
                h = history[(history.scheme == s) & (history.method == method)]
                y = h.best.to_numpy(float)
                a.step(h.evaluations, np.where(np.isfinite(y), y, np.nan), where="post",
                       ls=ls, color=colors[s] if method == "search" else style.REFERENCE,
                       label=lab)  # fmt: skip
            a.axvline(init, color="#999999", lw=0.8, ls=":", label=f"initial batch ({init})")
            better = "lower" if margin else "higher"
            title = f"{s}: worst {r['worst']:.4g}, random sampling {r['random_worst']:.4g}"
            a.set(xlabel="simulations", ylabel=objective_label(man, s), title=title)
            for flag, x in (("diverged", "search"), ("random_diverged", "random")):
                if bool(r[flag]):
                    a.annotate(f"{x}: a diverged draw", (0.02, 0.9), xycoords="axes fraction")
            a.legend(loc="best", title=f"worse = {better}")
        fig.suptitle(
            f"worst case of {man['objective']['label']} in the drawn box\n"
            f"({Path(str(man['spec'])).stem}: {man['settings']['budget']} simulations per "
            "scheme for the search and for random sampling alike)"
        )
    return fig


def sobol_figure(indices: pd.DataFrame, man: dict, metric: str):
    """First-order (top) and total (bottom) indices of `metric`, per drawn key and scheme,
    each bar with its interval."""
    # deferred: matplotlib (the report imports this module)
    from .. import style

    d = indices[indices.metric == metric]
    schemes = [s for s in man["schemes"] if s in set(d.scheme)]
    keys = list(man["drawn"])
    colors = style.scheme_colors(man["schemes"])
    width = 0.8 / max(1, len(schemes))
    x = np.arange(len(keys))
    with style.context():
        fig, ax = style.figure(2, 1, width=max(6.0, 1.6 * len(keys) + 3), height=6.4)
        for a, idx, name in ((ax[0, 0], "S1", "first-order"), (ax[1, 0], "ST", "total")):
            for i, s in enumerate(schemes):
                r = d[d.scheme == s].set_index("key").reindex(keys)
                v = r[idx].to_numpy(float)
                lo, hi = r[f"{idx}_low"].to_numpy(float), r[f"{idx}_high"].to_numpy(float)
                err = np.vstack([np.maximum(v - lo, 0), np.maximum(hi - v, 0)])
                a.bar(x + (i - (len(schemes) - 1) / 2) * width, v, width, yerr=err, capsize=3,
                      color=colors[s], label=s)  # fmt: skip
            a.axhline(0, color="#444444", lw=0.8)
            a.set_xticks(x, keys, rotation=15 if len(keys) > 4 else 0)
            a.set(ylabel=f"{name} index {idx}", title=f"{name} Sobol indices of {metric}")
            a.legend(loc="best")
        s = man["sobol"]
        fig.suptitle(
            f"Sobol indices of {metric} ({Path(str(man['spec'])).stem})\nbase sample "
            f"{s['n_base']}, {s['runs_per_scheme']} runs per scheme, each key from its "
            f"distribution; bars: {100 * s['confidence']:g} % bootstrap intervals "
            f"({s['resamples']} resamples)"
        )
    return fig


# --- report sections ----------------------------------------------------------------------


def report_sections(out: Path, man: dict, used: set, table: Callable) -> list[str]:
    """The report's sections of a worst-case or Sobol folder (else []); `table(df, name)` is
    the report's HTML table; the CSVs shown are added to `used`."""
    k = kind(man)
    if k == "worst" and (out / "worst.csv").is_file():
        used.update({"worst.csv", "worst_history.csv"})
        return _worst_section(out, man, table)
    if k == "sobol" and (out / "sobol.csv").is_file():
        used.add("sobol.csv")
        return _sobol_section(out, man, table)
    return []


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _kv(d: dict) -> str:
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in d.items())
    return f'<table class="kv">{rows}</table>'


def _worst_section(out: Path, man: dict, table: Callable) -> list[str]:
    # deferred: jax (the report imports this module)
    from ..summary import worst_lines

    t = pd.read_csv(out / "worst.csv")
    s = man["settings"]
    parts = ["<h2>Worst-case search</h2>", f"<pre>{_e(worst_lines(out))}</pre>"]
    facts = {
        "spec": man["spec"],
        "objective": f"{man['objective']['label']} ({man['objective']['sense']})",
        "budget": f"{s['budget']} simulations per scheme, for the search and for random "
        f"sampling alike (initial batch {s['initial']}, population {s['population']}, "
        f"sigma {s['sigma']}, gradient steps {s['gradient_steps']})",
        "seed": man["seed"],
        "dtype": man["dtype"],
    }
    parts.append(_kv(facts))
    parts.append("<h3>The box</h3>")
    box = pd.DataFrame(man["box"]).astype(object)
    box["values"] = [", ".join(f"{v:g}" for v in vs) for vs in box["values"]]
    parts.append(table(box, "box"))
    parts.append("<h3>worst.csv</h3>")
    parts.append(table(t, "worst"))
    parts.append(
        "<p>Each <code>worst_&lt;scheme&gt;.toml</code> is the scenario of the worst point: "
        "<code>nwmr run worst_&lt;scheme&gt;.toml</code> replays it.</p>"
    )
    return parts


def _sobol_section(out: Path, man: dict, table: Callable) -> list[str]:
    # deferred: jax (the report imports this module)
    from ..summary import sobol_lines

    t = pd.read_csv(out / "sobol.csv")
    s = man["sobol"]
    parts = ["<h2>Sobol indices</h2>", f"<pre>{_e(sobol_lines(out))}</pre>"]
    facts = {
        "spec": man["spec"],
        "schemes": ", ".join(man["schemes"]),
        "drawn keys": ", ".join(man["drawn"]),
        "sample": f"Saltelli (SALib), base {s['n_base']}: {s['runs_per_scheme']} runs per "
        "scheme, each key drawn from its own distribution",
        "intervals": f"{100 * s['confidence']:g} %, bootstrap of {s['resamples']} resamples",
    }
    parts.append(_kv(facts))
    parts.append(table(t, "sobol"))
    return parts
