"""Figures and the report (issue 13): the paired figures draw stats.paired's numbers, no axis
mixes units, report.html parses and embeds every figure and the summary's values, and (where
headless Chromium is installed) the report renders without console errors.

Synthetic sweeps (no simulation) keep this file fast; one CLI sweep of 16 short draws checks
that `nwmr sweep` writes the paired figures and the report.
"""

from __future__ import annotations

import base64
import html
import html.parser
import json
import math
import re
import shutil
import subprocess
import warnings

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from nwmr_jax import metrics as met
from nwmr_jax import plots, report, stats
from nwmr_jax.results import save_figure, write_csv, write_json, write_parquet
from nwmr_jax.study import Study, study_from_manifest

SCHEMES = ["kanayama_pi", "fuzzy_ifo_smc_eso", "kanayama"]
INPUTS = {"kanayama_pi": "dc_servo", "fuzzy_ifo_smc_eso": "dc_servo", "kanayama": "kinematic"}
METRICS = ["pos_rmse", "theta_e_rmse", "pos_max", "effort"]
DRAWN = ["faults.0.w_a"]


def _draws(n: int = 300, seed: int = 3) -> pd.DataFrame:
    """A synthetic draws table: correlated metrics per scheme, some diverged draws, one
    infinite value (a metric that is infinite by definition)."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0, 0.6, n)
    base = 0.05 + 0.1 * w + 0.01 * rng.standard_normal(n)
    rows = []
    for j, s in enumerate(SCHEMES):
        noise = 0.004 * rng.standard_normal(n)
        d = pd.DataFrame(
            {
                "draw": np.arange(n),
                "scheme": s,
                "faults.0.w_a": w,
                "pos_rmse": base + 0.002 * j + noise,
                "theta_e_rmse": 2 * base + 0.003 * rng.standard_normal(n),
                "pos_max": 0.5 * base + 0.001 * j + 0.002 * rng.standard_normal(n),
                "effort": (600.0 if INPUTS[s] == "dc_servo" else 3.0) * (1 + w),
                "diverged": rng.uniform(size=n) < 0.02 * j,
            }
        )
        rows.append(d)
    df = pd.concat(rows, ignore_index=True)
    df.loc[5, "pos_max"] = np.inf
    return df


STUDY = Study("synthetic", 300, 20.0, tuple(SCHEMES), INPUTS, 5.0)


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    """A sweep folder as `nwmr sweep` leaves it, built from the synthetic draws."""
    out = tmp_path_factory.mktemp("sweep")
    df = _draws()
    write_parquet(df, out / "draws.parquet")
    write_csv(stats.summary(df, SCHEMES, DRAWN, 100), out / "summary.csv")
    write_csv(stats.paired(df, SCHEMES, DRAWN, 100), out / "paired.csv")
    write_csv(stats.sensitivity(df, SCHEMES, DRAWN), out / "sensitivity.csv")
    man = {
        "spec": "sweeps/synthetic.toml",
        "spec_table": {"schemes": SCHEMES, "n_draws": 300},
        "base": "configs/none.toml",
        "schemes": SCHEMES,
        "draws": [{"key": "faults.0.w_a", "dist": "uniform", "low": 0.0, "high": 0.6}],
        "n_total": 300,
        "seed": 1,
        "dt": 0.001,
        "n_steps": 20000,
        "dtype": "float32",
        "versions": {"nwmr_jax": "0", "jax": "x"},
        "devices": ["cpu:0", "cpu:1"],
        "platform": "cpu",
        "wall_s": 12.5,
        "robot_steps_per_s": 12345678,
        "inputs": INPUTS,
        "t_settle": 5.0,
        "plots": {"metrics": METRICS, "bins": 30},
    }
    write_json(man, out / "manifest.json")
    detection = pd.DataFrame(
        {"scheme": SCHEMES, "threshold": 0.01, "delay_p50": [0.125, 0.25, 0.5]}
    )
    write_csv(detection, out / "detection.csv")
    sens = pd.read_csv(out / "sensitivity.csv")
    pair = pd.read_csv(out / "paired.csv")
    study = study_from_manifest(man)
    for name, fig in plots.sweep_figures(df, pair, sens, study, METRICS, 30):
        save_figure(fig, out / name)
    report.write_report(out)
    return out


# --- paired statistics and the paired figure ---------------------------------------------


def test_paired_differences_against_numpy():
    df = _draws()
    for a, b in (("kanayama_pi", "kanayama"), ("fuzzy_ifo_smc_eso", "kanayama")):
        A = df[df.scheme == a].sort_values("draw")
        B = df[df.scheme == b].sort_values("draw")
        for m in ("pos_rmse", "pos_max"):
            xa, xb = A[m].to_numpy(), B[m].to_numpy()
            keep = ~A.diverged.to_numpy() & ~B.diverged.to_numpy()
            keep &= np.isfinite(xa) & np.isfinite(xb)
            got = stats.paired_differences(df, a, b, m)
            np.testing.assert_array_equal(got, (xa - xb)[keep])  # float64: exact
            row = stats.paired(df, SCHEMES, DRAWN, 50).set_index(["scheme_a", "scheme_b", "metric"])
            r = row.loc[(a, b, m)]
            assert math.isclose(r.mean_diff, got.mean(), rel_tol=1e-12)
            assert math.isclose(r.median_diff, np.median(got), rel_tol=1e-12)


def test_paired_with_undetected_faults_in_both_schemes_warns_nothing():
    """A detection delay is inf where a fault was never detected; where both schemes missed it
    the draw is a tie, and no inf - inf is computed (it raised a RuntimeWarning)."""
    inf = math.inf
    df = pd.DataFrame(
        {
            "draw": np.tile(np.arange(4), 2),
            "scheme": ["A"] * 4 + ["B"] * 4,
            "delay": [0.1, inf, inf, 0.3, 0.2, inf, 0.5, inf],
            "diverged": False,
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = stats.paired(df, ["A", "B"], [], n_boot=50).iloc[0]
        d = stats.paired_differences(df, "A", "B", "delay")
    np.testing.assert_array_equal(d, [0.1 - 0.2])
    assert r.mean_diff == pytest.approx(-0.1) and r.median_diff == pytest.approx(-0.1)
    # draw 1 ties (both inf), draw 2 A missed (B wins), draw 3 B missed (A wins), draw 0 A wins
    assert r.win_rate_a == pytest.approx((1 + 0.5 + 0 + 1) / 4)


def test_median_ci_width_matches_the_asymptotic_normal_theory():
    """For n normal differences the median's standard error is sqrt(pi/2) sigma / sqrt(n); the
    95 % bootstrap interval must be about 2 * 1.96 of it (bootstrap noise: within 25 %)."""
    n, sigma = 4000, 0.3
    rng = np.random.default_rng(7)
    a = rng.standard_normal(n)
    df = pd.DataFrame(
        {
            "draw": np.tile(np.arange(n), 2),
            "scheme": ["A"] * n + ["B"] * n,
            "m": np.concatenate([a + sigma * rng.standard_normal(n) + 0.1, a]),
            "diverged": False,
        }
    )
    r = stats.paired(df, ["A", "B"], [], n_boot=1000).iloc[0]
    width = r.median_diff_ci_high - r.median_diff_ci_low
    theory = 2 * 1.959964 * math.sqrt(math.pi / 2) * sigma / math.sqrt(n)
    assert 0.75 * theory < width < 1.25 * theory, (width, theory)
    assert r.median_diff_ci_low < r.median_diff < r.median_diff_ci_high
    assert r.median_diff_ci_low < 0.1 < r.median_diff_ci_high


def _by_gid(fig: Figure) -> dict:
    out = {}
    for ax in fig.axes:
        for art in [*ax.lines, *ax.patches, *ax.collections, *ax.containers]:
            gid = art.get_gid() if hasattr(art, "get_gid") else None
            if gid:
                out[gid] = (ax, art)
    return out


def test_paired_figure_plots_paired_csv(sweep_dir):
    df = pd.read_parquet(sweep_dir / "draws.parquet")
    pair = pd.read_csv(sweep_dir / "paired.csv")
    for m in ("pos_rmse", "pos_max"):
        fig = plots.paired_figure(df, pair, STUDY, m)
        arts = _by_gid(fig)
        for r in pair[pair.metric == m].itertuples():
            tag = f"{r.scheme_a}|{r.scheme_b}"
            _, line = arts[f"differences:{tag}"]
            x = np.asarray(line.get_xdata(), float)
            want = stats.paired_differences(df, r.scheme_a, r.scheme_b, m)
            np.testing.assert_array_equal(np.sort(x), np.sort(want))
            assert len(x) <= r.n_both_ok
            assert math.isclose(x.mean(), r.mean_diff, rel_tol=1e-12, abs_tol=1e-15)
            assert math.isclose(np.median(x), r.median_diff, rel_tol=1e-12, abs_tol=1e-15)
            ax, mean = arts[f"mean:{tag}"]
            assert mean.get_xdata()[0] == pytest.approx(r.mean_diff, rel=1e-12)
            _, span = arts[f"mean_ci:{tag}"]
            assert isinstance(span, Rectangle)
            lo, hi = span.get_x(), span.get_x() + span.get_width()
            assert (lo, hi) == pytest.approx((r.mean_diff_ci_low, r.mean_diff_ci_high), rel=1e-9)
            _, span = arts[f"median_ci:{tag}"]
            lo, hi = span.get_x(), span.get_x() + span.get_width()
            assert (lo, hi) == pytest.approx(
                (r.median_diff_ci_low, r.median_diff_ci_high), rel=1e-9
            )
            assert arts[f"median:{tag}"][1].get_xdata()[0] == pytest.approx(r.median_diff)
            assert arts[f"zero:{tag}"][1].get_xdata()[0] == 0.0
            legends = [a.get_legend() for a in fig.axes if a.get_legend()]  # under the panels
            legend = [t.get_text() for leg in legends for t in leg.get_texts()]
            win = f"P({r.scheme_a} < {r.scheme_b}) = {r.win_rate_a:.3f} "
            assert any(x.startswith(f"win rate {win}") for x in legend), legend


def test_forest_plot_draws_every_comparable_pair(sweep_dir):
    pair = pd.read_csv(sweep_dir / "paired.csv")
    fig = plots.forest_figure(pair, STUDY, METRICS)
    arts = {c.lines[0].get_gid(): (ax, c) for ax in fig.axes for c in ax.containers}
    for r in pair[pair.metric.isin(METRICS)].itertuples():
        gid = f"forest:{r.metric}:{r.scheme_a}|{r.scheme_b}"
        if INPUTS[r.scheme_a] != INPUTS[r.scheme_b] and r.metric == "effort":
            assert gid not in arts  # V^2 s minus (m/s)^2 s is not a number to draw
            continue
        _, cont = arts[gid]
        x = cont.lines[0].get_xdata()[0]
        assert x == pytest.approx(r.mean_diff, rel=1e-12)
        segs = cont.lines[2][0].get_segments()[0]
        lo, hi = sorted(p[0] for p in segs)
        assert (lo, hi) == pytest.approx((r.mean_diff_ci_low, r.mean_diff_ci_high), rel=1e-9)


# --- honest axes ------------------------------------------------------------------------

UNIT = re.compile(r"\[([^\]]*)\]")


def _label_unit(text: str) -> str | None:
    found = UNIT.findall(text)
    return found[0] if found else None


def _schemes_on(ax) -> set[str]:
    """The schemes whose data an axis shows, from its artists' labels and gids."""
    names = set()
    for art in [*ax.lines, *ax.patches, *ax.collections, *ax.containers]:
        lab = art.get_label() if hasattr(art, "get_label") else ""
        gid = art.get_gid() if hasattr(art, "get_gid") else None
        for s in SCHEMES:
            if lab and (lab == s or lab.startswith(f"{s} (") or lab.startswith(f"{s}, rho")):
                names.add(s)
            if gid and ":" in gid:
                names.update(gid.rsplit(":", 1)[1].split("|"))
    return names


def test_no_axis_mixes_units():
    df = _draws()
    pair = stats.paired(df, SCHEMES, DRAWN, 50)
    sens = stats.sensitivity(df, SCHEMES, DRAWN)
    figs = list(plots.sweep_figures(df, pair, sens, STUDY, METRICS, 20))
    checked = 0
    for name, fig in figs:
        metric = name.split("_", 1)[1][:-4] if "_" in name else None
        for ax in fig.axes:
            on = _schemes_on(ax)
            if not on:
                continue
            for m in [metric] if metric else METRICS:
                units = {met.unit(m, INPUTS[s]) for s in on}
                if name == "paired.png" and ax.get_title() != m:
                    continue
                assert len(units) == 1, (name, ax.get_title(), on, units)
                label = ax.get_xlabel() if name.startswith(("dist", "paired")) else ax.get_ylabel()
                assert _label_unit(label) == units.pop(), (name, label)
                checked += 1
    assert checked >= 12
    # effort of the kinematic scheme gets its own row of panels
    dist = dict(figs)["dist_effort.png"]
    assert len(dist.axes) == 4


def test_units_of_metrics():
    assert met.unit("pos_rmse") == "m"
    assert met.unit("theta_e_ise") == "rad^2 s"
    assert met.unit("x_e_iae") == "m s"
    assert met.unit("pos_mse") == "m^2"
    assert met.unit("effort", "dc_servo") == "V^2 s"
    assert met.unit("effort", "torque") == "N^2 m^2 s"
    assert met.unit("effort") is None
    assert met.unit("dv_delay") == "s" and met.unit("Dw_est_rms") == "rad/s^2"
    for n in met.names(com=True):
        assert n == "effort" or met.unit(n) is not None
    assert met.unit("com_ise") == "m^2 s" and "com_max" in met.SETTLED
    assert STUDY.label("pos_max") == "pos_max [m], over t >= t_settle = 5 s"


# --- the report -------------------------------------------------------------------------


class _Page(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.cells, self.stack, self.text = [], [], [], []

    def handle_starttag(self, tag, attrs):
        if tag not in ("img", "meta", "br", "hr", "input"):
            self.stack.append(tag)
        if tag == "img":
            self.imgs.append(dict(attrs))

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, (self.stack[-3:], tag)
        self.stack.pop()

    def handle_data(self, data):
        if self.stack and self.stack[-1] == "td":
            self.cells.append(data)
        self.text.append(data)


def _parse(path) -> _Page:
    p = _Page()
    p.feed(path.read_text())
    p.close()
    assert p.stack == [], p.stack  # every element closed
    return p


def test_report_of_a_sweep(sweep_dir):
    page = _parse(sweep_dir / "report.html")
    pngs = sorted(sweep_dir.glob("*.png"))
    assert {"paired.png", "paired_pos_rmse.png", "dist_effort.png"} <= {p.name for p in pngs}
    embedded = {i["alt"]: i["src"] for i in page.imgs}
    for p in pngs:
        src = embedded[p.name]
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]) == p.read_bytes()
    cells = set(page.cells)
    s = pd.read_csv(sweep_dir / "summary.csv")
    for r in s.itertuples():  # an interval is one cell: "mean [low, high]"
        assert report.interval(r.mean, r.mean_ci_low, r.mean_ci_high) in cells
        assert report.interval(r.cvar95, r.cvar95_ci_low, r.cvar95_ci_high) in cells
        for v in (r.p50, r.p95):
            assert report.fmt(float(v)) in cells
    p = pd.read_csv(sweep_dir / "paired.csv")
    for r in p.itertuples():
        if r.metric == "effort" and INPUTS[r.scheme_a] != INPUTS[r.scheme_b]:
            continue  # not comparable: left blank
        assert report.interval(r.win_rate_a, r.win_rate_ci_low, r.win_rate_ci_high) in cells
        assert report.interval(r.mean_diff, r.mean_diff_ci_low, r.mean_diff_ci_high) in cells
    assert "not comparable: V^2 s vs (m/s)^2 s + (rad/s)^2 s" in cells
    text = " ".join(page.text)
    assert "Detection" in text and {"0.125", "0.25", "0.5"} <= cells
    for fact in ("12345678", "float32", "cpu:0", "12.5", "faults.0.w_a", "V^2 s"):
        assert fact in text, fact
    assert "http://" not in (sweep_dir / "report.html").read_text().replace("http://www.w3", "")


def _sections(path) -> dict[str, str]:
    """Section title -> its HTML, from a report's <section> elements."""
    text = path.read_text()
    found = re.findall(r'<section id="([^"]+)"><h2>([^<]+)</h2>(.*?)</section>', text, re.S)
    return {html.unescape(title): body for _, title, body in found}


def test_report_has_contents_captions_and_figures_beside_their_tables(sweep_dir):
    text = (sweep_dir / "report.html").read_text()
    sections = _sections(sweep_dir / "report.html")
    titles = list(sections)
    # the headline sentences open the report (issue 18), then the study and its tables
    assert titles[:6] == [
        "Headline",
        "Study",
        "Detection",
        "Summary",
        "Paired comparison",
        "Sensitivity",
    ]
    toc = re.search(r'<nav class="toc">(.*?)</nav>', text, re.S).group(1)
    for t in titles:  # the table of contents links every section
        anchor = re.search(rf'<section id="([^"]+)"><h2>{re.escape(html.escape(t))}</h2>', text)
        assert f'href="#{anchor.group(1)}"' in toc, t
    figures = re.findall(r'<img alt="([^"]+)"[^>]*><figcaption><b>([^<]+)</b>: ([^<]+)<', text)
    assert {f for f, _, _ in figures} == {p.name for p in sweep_dir.glob("*.png")}
    for name, head, caption in figures:  # every figure says what it shows, not its name only
        assert head == name and len(caption.split()) >= 12, (name, caption)
    where = {name: t for t, body in sections.items() for name in re.findall(r'alt="([^"]+)"', body)}
    for m in METRICS:
        assert where[f"dist_{m}.png"] == "Summary"
    assert where["paired.png"] == where["paired_pos_rmse.png"] == "Paired comparison"
    paired = sections["Paired comparison"]  # the forest plot first, then one per metric
    assert paired.index('alt="paired.png"') < paired.index('alt="paired_pos_rmse.png"')
    assert paired.index("<table") < paired.index("<figure")  # the table, then its figures
    assert "drive different plants" in paired


def test_report_of_a_tune_and_a_reproduce_folder(tmp_path):
    tune = tmp_path / "tune"
    hist = pd.DataFrame({"step": [0, 1, 2], "objective": [0.9, 0.75, 0.7125], "accepted": True})
    held = pd.DataFrame({"gains": ["start", "tuned"], "pos_iae": [0.719, 0.636]})
    write_csv(hist, tune / "history.csv")
    write_csv(held, tune / "heldout.csv")
    cost = {"forward_equivalents": 47.5, "candidates": 40, "gradients": 3, "wall_s": 12.0,
            "gradient_cost_x_forward": 2.5, "budget": 50.0, "steps": 100,
            "phases": {"cmaes": {"candidates": 40, "gradients": 0, "forward_equivalents": 40.0,
                                 "rows": 6},
                       "polish": {"candidates": 0, "gradients": 3, "forward_equivalents": 7.5,
                                  "rows": 3}}}  # fmt: skip
    write_json(
        {"spec": "tunes/x.toml", "scheme": "gismc", "gains": [{"key": "gains.k1", "final": 2.5}],
         "objective": {"pos_iae": 1.0}, "dtype": "float64", "wall_s": 64.0, "cost": cost,
         "rejected_candidates": 2, "stop_reason": "auto chose cmaes + polish (x); cmaes: budget",
         "auto": {"method": "cmaes", "polish": 0.2, "advantage": 0.66,
                  "reason": "cmaes + polish (4 gains)"}},
        tune / "manifest.json",
    )  # fmt: skip
    page = _parse(report.write_report(tune))
    text = " ".join(page.text)
    assert "History" in text and "Held-out draws" in text and "gains.k1" in text
    assert {"0.7125", "0.636", "2.5", "float64"} <= set(page.cells) | set(page.text)
    # the cost block: each phase, the total (the sum of the phases), the caps, auto's choice
    assert {"cmaes", "polish", "total", "47.5", "7.5", "9"} <= set(page.cells), page.cells
    assert "cmaes + polish (4 gains)" in set(page.cells) | set(page.text)
    assert any("2 rejected" in t for t in page.text)
    # heldout.csv as a tune writes it: the change in % as the printed summary has it; a
    # polish step's missing CMA-ES mean is blank, not nan
    held = pd.DataFrame({"horizon_s": [15.0], "quantity": ["objective"], "n_draws": [256],
                         "start_mean": [0.0961], "tuned_mean": [0.0701], "change": [-0.2705],
                         "mean_diff": [-0.026], "mean_diff_ci_low": [-0.027],
                         "mean_diff_ci_high": [-0.0252], "win_rate": [1.0],
                         "win_rate_ci_low": [1.0], "win_rate_ci_high": [1.0],
                         "start_diverged": [0], "tuned_diverged": [0]})  # fmt: skip
    write_csv(held, tune / "heldout.csv")
    hist["phase"], hist["mean"] = ["cmaes", "cmaes", "polish"], [0.95, 0.8, np.nan]
    write_csv(hist, tune / "history.csv")
    page = _parse(report.write_report(tune))
    assert {"-27.1 %", "-0.026 [-0.027, -0.0252]", "0 / 0"} <= set(page.cells)
    assert "nan" not in page.cells
    rep = tmp_path / "rep"
    write_csv(
        pd.DataFrame({"scheme": ["B-SMC"], "IAE": [0.3042], "IAE_printed": [0.31]}), rep / "t.csv"
    )
    fig = Figure()
    fig.subplots().plot([0, 1], [0, 1])
    save_figure(fig, rep / "fig3_1.png")
    page = _parse(report.write_report(rep))
    assert {"0.31", "0.3042", report.fmt(0.3042 / 0.31)} <= set(page.cells)  # ours / printed
    assert [i["alt"] for i in page.imgs] == ["fig3_1.png"]


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@pytest.mark.skipif(_chromium() is None, reason="headless Chromium is not installed")
def test_report_renders_in_headless_chromium(sweep_dir, tmp_path):
    """Load the report with its table-sorting script, click a column head, and screenshot."""
    page = sweep_dir / "report.html"
    probe = tmp_path / "probe.html"  # the report plus a click on the first sortable head
    probe.write_text(
        page.read_text().replace(
            "</body>",
            '<script>document.querySelector("table.sortable th").click();'
            'console.log("probe-ok");</script></body>',
        )
    )
    shot = tmp_path / "report.png"
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
           "--v=0", f"--screenshot={shot}", "--window-size=1200,2400", probe.as_uri()]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    log = res.stdout + res.stderr
    assert shot.is_file() and shot.stat().st_size > 10000, log[-2000:]
    assert "probe-ok" in log, log[-2000:]
    assert "Uncaught" not in log and ":ERROR:CONSOLE" not in log, log[-2000:]
    keep = pytest.importorskip("os").environ.get("NWMR_REPORT_SCREENSHOT")
    if keep:
        shutil.copy(shot, keep)


# --- the command line -------------------------------------------------------------------


def test_summary_and_paired_tables_fit_their_names(sweep_dir, capsys):
    from nwmr_jax.summary import paired_table as _paired_table
    from nwmr_jax.summary import sweep_table as _summary_table

    for table in (_summary_table(sweep_dir, METRICS), _paired_table(sweep_dir, METRICS)):
        lines = [x for x in table.splitlines() if x and not x.startswith(("-", "paired", "note"))]
        lines = [x for x in lines if not x.startswith("  ")]  # the note's continuation
        head = lines[0]
        col = head.index("metric")
        for line in lines[1:]:
            assert line[col - 2 : col] == "  ", line  # the name column never runs into the next
            assert line[col:].split()[0] in METRICS, line
    pt = _paired_table(sweep_dir, METRICS)
    assert re.search(r"^kanayama_pi - kanayama +effort +not comparable", pt, re.M)
    assert "not comparable: V^2 s vs (m/s)^2 s + (rad/s)^2 s" in pt
    note = pt.split("\nnote: ", 1)[1].replace("\n  ", " ")  # kanayama drives another plant
    assert note.startswith("the schemes drive different plants (kanayama_pi: dc_servo inputs;")


def test_bootstrap_zero_prints_no_interval(tmp_path):
    """With bootstrap = 0 no interval is computed: the printed table says so, never nan."""
    from nwmr_jax.summary import paired_table

    df = _draws(60)
    write_csv(stats.paired(df, SCHEMES, DRAWN, 0), tmp_path / "paired.csv")
    write_json({"schemes": SCHEMES, "inputs": INPUTS, "n_total": 60}, tmp_path / "manifest.json")
    table = paired_table(tmp_path, ["pos_rmse", "pos_max"])
    rows = [x for x in table.splitlines() if x.startswith(("kanayama", "fuzzy"))]
    assert len(rows) == 6 and all(x.count("(no interval)") == 2 for x in rows), table
    assert "nan" not in table


def test_sweep_cli_writes_paired_figures_and_report(tmp_path, capsys):
    from pathlib import Path

    from nwmr_jax.cli import main

    root = Path(__file__).resolve().parent.parent
    spec = tmp_path / "s.toml"
    spec.write_text(
        (root / "sweeps" / "quickstart.toml")
        .read_text()
        .replace('"../configs/', f'"{(root / "configs").as_posix()}/')
        .replace("n_draws = 2000", "n_draws = 16")
        .replace("chunk = 1024", "chunk = 16")
        .replace("sim.horizon = 20.0", "sim.horizon = 6.0")
    )
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress", "--devices", "1"]) == 0
    printed = capsys.readouterr().out
    assert "paired comparison" in printed and "kanayama_pi - kanayama" in printed
    for f in ("paired.png", "paired_pos_rmse.png", "report.html", "dist_effort.png"):
        assert (out / f).is_file(), f
    man = json.loads((out / "manifest.json").read_text())
    assert man["inputs"] == {"kanayama_pi": "dc_servo", "kanayama": "kinematic"}
    assert man["drawn_units"]["faults.0.t_on"] == "s" and man["drawn_units"]["initial.dy"] == "m"
    assert man["drawn_docs"]["faults.0.t_on"] == "time the fault starts"
    assert man["plants"] == {"kanayama_pi": "velocity", "kanayama": "kinematic"}
    summary = pd.read_csv(out / "summary.csv")  # the unit column, as the printed table has it
    assert list(summary.columns[:3]) == ["scheme", "metric", "unit"]
    for r in summary.itertuples():
        assert r.unit == met.unit(r.metric, man["inputs"][r.scheme]), r
    pair = pd.read_csv(out / "paired.csv").set_index("metric")
    assert list(pair.columns[:3]) == ["scheme_a", "scheme_b", "unit"]
    assert pair.unit["pos_rmse"] == "m" and pair.unit["theta_e_ise"] == "rad^2 s"
    assert pair.unit["effort"] == "not comparable: V^2 s vs (m/s)^2 s + (rad/s)^2 s"
    assert "note: the schemes drive different plants (kanayama_pi: velocity plant (dc_servo" in (
        printed
    )
    page = _parse(out / "report.html")
    assert len(page.imgs) == len(list(out.glob("*.png")))
    (out / "report.html").unlink()
    assert main(["report", str(out / "report.html")]) == 2  # not a folder
    assert main(["report", str(out / "chunks")]) == 2  # no manifest, CSV or PNG
    assert "has no manifest.json, CSV or PNG" in capsys.readouterr().err
    assert not (out / "chunks" / "report.html").exists()
    assert main(["report", str(out)]) == 0 and (out / "report.html").is_file()


def test_no_backend_chosen_on_import():
    """Importing the figure modules leaves the backend to the CLI (matplotlib.use there)."""
    import os
    import sys

    code = (
        "import matplotlib, nwmr_jax.plots, nwmr_jax.report, nwmr_jax.tuning.plots, "
        "nwmr_jax.reproduce.common; print(matplotlib.rcParams._get_backend_or_none())"
    )
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "None", out.stderr[-2000:]


# --- run.png ----------------------------------------------------------------------------


def _traj(n: int = 400, est: tuple[str, ...] = ("dv", "Dv")) -> pd.DataFrame:
    t = np.linspace(0.0, 20.0, n, endpoint=False)
    cols = {"t": t, "x": np.cos(t), "y": np.sin(t), "x_ref": np.cos(t), "y_ref": np.sin(t)}
    for c in ("x_e", "y_e", "theta_e", "v", "omega", "v_c", "omega_c", "v_real", "omega_real"):
        cols[c] = 0.1 * np.sin(t + len(c))
    cols["u1"], cols["u2"] = 40.0 * np.sin(t), 10.0 * np.cos(t)
    for n_ in est:
        cols[f"{n_}_true"], cols[f"{n_}_hat"] = np.sin(t), np.sin(t) + 0.01
    cols["beta_hat"] = t  # an estimate without a truth: no panel
    return pd.DataFrame(cols)


def test_run_figure_marks_windows_limits_commands_and_estimates():
    windows = (
        (8.0, math.inf, "fault 0: w_a=0.3", "fault"),
        (10.0, 35.0, "disturbance 0", "disturbance"),
    )
    info = plots.RunInfo("demo", "dc_servo", (48.0, 48.0), windows)
    fig = plots.run_figure(_traj(), info)
    timed = [a for a in fig.axes if a.get_xlabel() == "t [s]"]
    assert len(timed) == 2 + 2 + 3 + 2  # errors, velocities, u1 u2 u_R/u_L, two estimates
    for a in timed:
        spans = {
            p.get_gid(): (p.get_x(), p.get_x() + p.get_width())
            for p in a.patches
            if (p.get_gid() or "").startswith("window:")
        }
        assert spans["window:fault 0: w_a=0.3"] == pytest.approx((8.0, 19.95))  # to the end
        assert spans["window:disturbance 0"] == pytest.approx((10.0, 19.95))
        assert {t.get_text().strip() for t in a.texts} >= {"fault 0", "disturbance 0"}
        assert _label_unit(a.get_ylabel()) is not None  # every time axis has its unit
    by_title = {a.get_title(): a for a in fig.axes}
    u1 = by_title["input u1 (after saturation)"]
    assert _label_unit(u1.get_ylabel()) == "V"
    flat = [ln for ln in u1.lines if len(set(ln.get_ydata())) == 1]
    assert sorted(ln.get_ydata()[0] for ln in flat) == [-48.0, 48.0]  # +-2 u_max
    motors = by_title["motor voltages (each clipped to u_max)"]
    assert sorted(ln.get_ydata()[0] for ln in motors.lines if len(set(ln.get_ydata())) == 1) == [
        -24.0,
        24.0,
    ]
    v = by_title["$v$: command vs realised"]
    cmd, drive, real = v.lines[:3]
    assert (
        cmd.get_linewidth() > 2 * drive.get_linewidth() and cmd.get_zorder() <= drive.get_zorder()
    )
    assert real.get_linestyle() == ":" and "real" in real.get_label()
    est = [t for t in by_title if t.startswith("estimate vs truth")]
    assert len(est) == 2  # dv and Dv; beta (no truth) gets none
    assert _label_unit(by_title[r"estimate vs truth: $D_v$"].get_ylabel()) == "m/s^2"


def test_input_limits_per_plant():
    from pathlib import Path

    from nwmr_jax import config

    root = Path(__file__).resolve().parent.parent / "configs"
    cfg = config.load(root / "figure8_faults.toml")  # kanayama_pi on the DC servo
    info = plots.run_info(cfg)
    assert info.inputs == "dc_servo"
    assert info.limits == (2 * float(cfg.scenario.model.u_max),) * 2
    assert [w[3] for w in info.windows] == ["fault", "disturbance"]
    assert info.windows[1][:2] == (10.0, 35.0)
    table = dict(config.read_toml(root / "figure8_faults.toml"), scheme="kanayama")
    table["disturbances"] = []
    kin = plots.run_info(config.from_table(table, "kinematic"))
    assert kin.inputs == "kinematic"
    assert kin.limits == (float(cfg.scenario.limits.v_max), float(cfg.scenario.limits.w_max))


# --- layout: no text outside the canvas, no legend over data (issue 21) -------------------
#
# Checked on the drawn figure (the Agg renderer at the saved dpi, after constrained layout):
# every visible, non-empty text artist's box lies inside the canvas; and no point of any data
# artist drawn inside an axes (line vertices and the segments between them, markers, scatter
# points, the outlines of unfilled patches, the boxes of bars and shaded spans) lies inside a
# legend's box. What matplotlib cannot tell (text drawn over data, a legend over an image) is
# not checked.


def _drawn(fig):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from nwmr_jax.style import DPI

    fig.set_dpi(DPI)
    FigureCanvasAgg(fig).draw()
    return fig.canvas.get_renderer()


def _texts_outside(fig, renderer) -> list[str]:
    from matplotlib.text import Text

    w, h = fig.canvas.get_width_height()
    hidden = set()  # the labels of ticks outside the view limits: an axis does not draw them
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            eps = 1e-9 * max(abs(lo), abs(hi), 1e-300)
            for tick in [*axis.get_major_ticks(), *axis.get_minor_ticks()]:
                loc = tick.get_loc()
                if loc is None or not lo - eps <= loc <= hi + eps:
                    hidden.update((id(tick.label1), id(tick.label2)))
    out = []
    for t in fig.findobj(Text):
        if not t.get_visible() or not t.get_text().strip() or id(t) in hidden:
            continue
        if t.get_clip_on() and t.get_clip_box() is not None:
            continue  # clipped to its axes: drawn only inside them
        b = t.get_window_extent(renderer)
        if b.x0 < -1 or b.y0 < -1 or b.x1 > w + 1 or b.y1 > h + 1:
            out.append(f"text {t.get_text()!r} at {b.bounds} outside the {w} x {h} canvas")
    return out


def _segment_points(xy: np.ndarray, n: int = 12) -> np.ndarray:
    """The vertices of a polyline and n points on each segment between them."""
    if len(xy) < 2:
        return xy
    s = np.linspace(0.0, 1.0, n, endpoint=False)[None, :, None]
    a, b = xy[:-1, None, :], xy[1:, None, :]
    return np.concatenate([(a + s * (b - a)).reshape(-1, 2), xy[-1:]])


def _data_points(ax, renderer):
    """(what, display points, boxes) of the data an axes draws, inside its area."""
    from matplotlib.collections import LineCollection, PathCollection, PolyCollection

    found = []
    for ln in ax.lines:
        xy = ln.get_transform().transform(np.asarray(ln.get_xydata(), float))
        if ln.get_linestyle() not in ("None", "none", "", " "):
            xy = _segment_points(xy)
        found.append((f"line {ln.get_label()!r}", xy, []))
    for p in ax.patches:
        if p.get_fill():
            found.append((f"patch {p.get_label()!r}", np.empty((0, 2)), [p.get_window_extent()]))
        else:
            path = p.get_transform().transform_path(p.get_path())
            found.append((f"outline {p.get_label()!r}", _segment_points(path.vertices), []))
    for c in ax.collections:
        if isinstance(c, PathCollection):
            xy = c.get_offset_transform().transform(np.asarray(c.get_offsets(), float))
            found.append((f"points {c.get_label()!r}", xy, []))
        elif isinstance(c, LineCollection):
            for seg in c.get_segments():
                xy = c.get_transform().transform(np.asarray(seg, float))
                found.append((f"segments {c.get_label()!r}", _segment_points(xy), []))
        elif isinstance(c, PolyCollection):
            found.append((f"area {c.get_label()!r}", np.empty((0, 2)), [c.get_window_extent()]))
    area = ax.get_window_extent(renderer)
    out = []
    for what, xy, boxes in found:
        xy = xy[np.isfinite(xy).all(axis=1)] if len(xy) else xy
        inside = (
            (xy[:, 0] >= area.x0) & (xy[:, 0] <= area.x1)
            & (xy[:, 1] >= area.y0) & (xy[:, 1] <= area.y1)
        ) if len(xy) else np.zeros(0, bool)  # fmt: skip
        clipped = [b for b in (x.intersection(x, area) for x in boxes) if b is not None]
        out.append((what, xy[inside], clipped))
    return out


def _legends_over_data(fig, renderer) -> list[str]:
    legends = [*fig.legends, *(a.get_legend() for a in fig.axes if a.get_legend())]
    out = []
    for leg in legends:
        box = leg.get_window_extent(renderer).padded(-1.0)
        for ax in fig.axes:
            for what, xy, boxes in _data_points(ax, renderer):
                inside = (
                    (xy[:, 0] > box.x0) & (xy[:, 0] < box.x1)
                    & (xy[:, 1] > box.y0) & (xy[:, 1] < box.y1)
                ) if len(xy) else np.zeros(0, bool)  # fmt: skip
                over = [b for b in boxes if b.intersection(b, box) is not None]
                over = [b for b in over if b.intersection(b, box).width > 1]
                over = [b for b in over if b.intersection(b, box).height > 1]
                if inside.any() or over:
                    title = ax.get_title().splitlines()[0] if ax.get_title() else "an axes"
                    out.append(f"the legend covers {what} in {title!r}")
    return out


def layout_defects(fig) -> list[str]:
    """What is wrong with the layout of `fig`, one line each (empty: nothing matplotlib can
    see)."""
    renderer = _drawn(fig)
    return _texts_outside(fig, renderer) + _legends_over_data(fig, renderer)


def test_layout_check_finds_clipped_text_and_covered_data():
    """The check itself: a title wider than its figure and a legend over a line are found,
    the same figure laid out well is clean."""
    from nwmr_jax import style

    with style.context():
        fig, ax = style.figure(1, 1, width=3.0, height=2.5)
        a = ax[0, 0]
        a.plot([0, 1], [1, 1], label="flat at the top")
        a.plot([0, 1], [0, 0.5], label="low")
        a.legend(loc="upper center")
        fig.suptitle("a title that is much wider than this small figure can hold, both ends")
    found = layout_defects(fig)
    assert any(f.startswith("text 'a title") for f in found), found
    assert any("covers line 'flat at the top'" in f for f in found), found
    assert not any("covers line 'low'" in f for f in found), found
    with style.context():
        fig, ax = style.figure(1, 1, width=4.0, height=3.5)
        a = ax[0, 0]
        a.plot([0, 1], [1, 1], label="flat at the top")
        a.bar([0.5], [0.4], width=0.2, label="a bar")
        a.legend(loc="upper left", bbox_to_anchor=(0.0, -0.25))
        fig.suptitle("short")
    assert layout_defects(fig) == []
    with style.context():
        fig, ax = style.figure(1, 1, width=3.0, height=2.5)
        ax[0, 0].bar([0.5], [1.0], width=0.9, label="a bar")
        ax[0, 0].legend(loc="center")
    assert any("the legend covers patch" in f for f in layout_defects(fig))


QUICKSTART = ["kanayama_pi", "kanayama"]  # the quick start's schemes: two plants
DOCS = {"faults.0.w_a": "Delta_omega: constant fraction a of omega (2.7)"}


def _result(schemes, draws, manifest, detection=None, detection_summary=None, n_boot=50):
    """A SweepResult of synthetic draws, as `run_sweep` returns one."""
    from nwmr_jax.sweep import SweepResult

    drawn = manifest["drawn"]
    study = study_from_manifest(manifest)
    return SweepResult(
        draws,
        stats.summary(draws, schemes, drawn, n_boot),
        stats.paired(draws, schemes, drawn, n_boot),
        stats.sensitivity(draws, schemes, drawn),
        manifest | {"schemes": schemes, "inputs": {s: study.inputs[s] for s in schemes}},
        detection,
        detection_summary,
    )


def _manifest(**extra) -> dict:
    return {
        "spec": "sweeps/synthetic.toml",
        "schemes": SCHEMES,
        "drawn": DRAWN,
        "n_total": 300,
        "dt": 0.001,
        "n_steps": 20000,
        "inputs": INPUTS,
        "t_settle": 5.0,
        "drawn_units": {"faults.0.w_a": ""},
        "drawn_docs": DOCS,
        "plants": {
            "kanayama_pi": "velocity",
            "fuzzy_ifo_smc_eso": "velocity",
            "kanayama": "kinematic",
        },  # fmt: skip
        "plots": {"metrics": METRICS, "bins": 30},
    } | extra


DETECTION_SCHEMES = ["kanayama_pi_fo", "kanayama_pi_ifo"]
THRESHOLDS = tuple(np.geomspace(0.005, 0.5, 12))


def _detection_draws(n: int = 120, seed: int = 4) -> pd.DataFrame:
    """Draws of a detection sweep: a grid of noise levels, a third of the draws fault-free,
    the first alarm before and after the onset per threshold from a peak of the noise and of
    the fault's estimate (so the large thresholds never false-alarm: p_fa = 0 on the log
    axis)."""
    rng = np.random.default_rng(seed)
    rows = []
    for j, s in enumerate(DETECTION_SCHEMES):
        for i, scale in enumerate((0.5, 1.0, 2.0)):
            a = rng.choice([0.0, 0.05, 0.1, 0.2], n)
            onset = np.where(a > 0, rng.uniform(4.0, 10.0, n), np.inf)
            noise = 0.01 * scale * rng.exponential(1.0, n)
            signal = a * (1.0 + 0.5 * j) + noise
            d = {"draw": i * n + np.arange(n), "scheme": s, "faults.0.v_a": a,
                 "sensors.std_scale": scale,
                 "pos_rmse": 0.03 + 0.01 * a + 0.001 * rng.standard_normal(n),
                 "theta_e_rmse": 0.03 + 0.002 * rng.standard_normal(n),
                 "diverged": False, "det_onset": onset, "det_dv_window": 2.0}  # fmt: skip
            for k, c in enumerate(THRESHOLDS):
                d[f"roc_dv_tb_{k:02d}"] = np.where(noise > c, 1.0, np.inf)
                delay = 0.05 + 0.02 * c / np.maximum(signal, 1e-9) * rng.exponential(1.0, n)
                d[f"roc_dv_ta_{k:02d}"] = np.where((a > 0) & (signal > c), onset + delay, np.inf)
            rows.append(pd.DataFrame(d))
    return pd.concat(rows, ignore_index=True)


def _detection_result():
    by = ["sensors.std_scale"]
    df = _detection_draws()
    grids = {s: {"dv": THRESHOLDS} for s in DETECTION_SCHEMES}
    table = stats.detection(df, grids, 0.95, by)
    ops = stats.operating_points(table, 0.01, by)
    man = _manifest(
        spec="sweeps/ch2_detection.toml",
        drawn=["faults.0.v_a", "sensors.std_scale"],
        n_total=360,
        inputs=dict.fromkeys(DETECTION_SCHEMES, "dc_servo"),
        plants=dict.fromkeys(DETECTION_SCHEMES, "velocity"),
        drawn_units={"faults.0.v_a": "", "sensors.std_scale": ""},
        drawn_docs={
            "faults.0.v_a": "Delta_v: constant fraction a of v (2.7)",
            "sensors.std_scale": "multiplies every noise std",
        },  # fmt: skip
        plots={"metrics": ["pos_rmse", "theta_e_rmse"], "bins": 30},
        detection={"target_pfa": 0.01, "by": by, "estimates": {s: ["dv"] for s in grids}},
    )
    return _result(DETECTION_SCHEMES, df, man, table, ops, n_boot=0)  # bootstrap = 0


def _sweep_sets():
    df = _draws()
    return {
        "quickstart": _result(QUICKSTART, df[df.scheme.isin(QUICKSTART)], _manifest()),
        "three schemes": _result(SCHEMES, df, _manifest()),
        "detection": _detection_result(),
    }


@pytest.mark.parametrize("which", ["quickstart", "three schemes", "detection"])
def test_sweep_figures_have_no_layout_defects(which):
    """Every figure a sweep writes (figures.sweep_figure_set: what `nwmr sweep`, `nwmr plot`
    and SweepResult.figures draw) on synthetic studies shaped like the quick start (two
    schemes on two plants: effort not comparable), a three-scheme sweep and a detection sweep
    (bootstrap = 0, p_fa = 0 points): no text outside the canvas, no legend over data."""
    from nwmr_jax.figures import sweep_figure_set

    res = _sweep_sets()[which]
    figs = sweep_figure_set(res)
    names = [n for n, _ in figs]
    assert "paired.png" in names and len(names) >= 9, names
    if which == "detection":
        assert {"roc_dv.png", "delay_dv.png"} <= set(names)
        # each delay curve ends at its operating point's p_d (no pre-onset alarm counted)
        ops = res.detection_summary
        ends = [ln.get_ydata()[-1] for ln in dict(figs)["delay_dv.png"].axes[0].get_lines()]
        assert ends and len(ends) == len(ops)
        np.testing.assert_allclose(ends, ops["p_d"].to_numpy(float), rtol=0, atol=1e-12)
    found = [f"{name}: {d}" for name, fig in figs for d in layout_defects(fig)]
    assert found == [], "\n".join(found)


TUNE_SPEC = """
base = "{base}"
scheme = "kanayama_pi"
n_draws = 2
[override]
sim = {{ dt = 0.005, horizon = 1.0 }}
metrics = {{ t_settle = 0.5 }}
faults = [{{ t_on = 0.3, w_a = 0.2 }}]
disturbances = [{{ t_on = 0.5, v_amp = 1.0 }}]
[[gain]]
key = "gains.kinematic.k_x"
[[gain]]
key = "gains.kinematic.k_y"
[[gain]]
key = "gains.inner.kp_v"
[objective]
pos_ise = 1.0
theta_e_ise = 0.1
effort = 1e-5
[optimizer]
name = "cmaes"
steps = 6
polish = 0.4
[[draw]]
key = "faults.0.w_a"
dist = "uniform"
low = 0.1
high = 0.5
"""


def _tune_history(keys: list[str], terms: list[str]) -> pd.DataFrame:
    """A history.csv as a tune writes it: CMA-ES generations, then polish steps (no mean)."""
    rng = np.random.default_rng(2)
    n = 12
    j = 0.09 * np.exp(-np.arange(n) / 4) + 0.06 + 0.002 * rng.standard_normal(n)
    hist = {"step": np.arange(n), "phase": ["cmaes"] * 7 + ["polish"] * 5, "objective": j,
            "mean": np.where(np.arange(n) < 7, j * 1.2, np.nan)}  # fmt: skip
    for i, k in enumerate(keys):
        hist[k] = (1 + i) * np.exp(0.1 * i * np.arange(n) * rng.uniform(-1, 1))
    hist["accepted"] = True
    for t in terms:
        hist[f"term.{t}"] = j * rng.uniform(0.5, 2.0)
    return pd.DataFrame(hist)


@pytest.fixture(scope="module")
def tune_figs(tmp_path_factory):
    """The figures a tune writes (history.png, compare.png) on a tiny spec (2 draws, 1 s)."""
    from pathlib import Path

    from nwmr_jax import tuning as T
    from nwmr_jax.tuning.plots import tune_figures

    base = (Path(__file__).resolve().parent.parent / "configs" / "figure8_faults.toml").as_posix()
    path = tmp_path_factory.mktemp("tune") / "t.toml"
    path.write_text(TUNE_SPEC.format(base=base))
    spec = T.load_spec(path)
    hist = _tune_history(list(spec.keys), list(spec.objective))
    return dict(tune_figures(spec, spec.config, hist))


def test_tune_figures_have_no_text_outside_the_canvas(tune_figs):
    assert set(tune_figs) == {"history.png", "compare.png"}
    found = [f"{n}: {d}" for n, fig in tune_figs.items() for d in _texts_outside(fig, _drawn(fig))]
    assert found == [], "\n".join(found)


def test_tune_figures_legends_cover_no_data(tune_figs):
    found = [f"{n}: {d}" for n, fig in tune_figs.items() for d in layout_defects(fig)]
    assert found == [], "\n".join(found)
