"""Robustness analysis (issue 18): statistics per grid cell, degradation curves, tolerance
margins, headline sentences, and detection counted as a reviewer counts it.

The sweeps here are test_montecarlo's (40 draws of 100 steps, float64, the same compiled
batches: batch.compile_batch's cache) with a severity, a [[curve]] with a baseline and a
requirement added; the margin estimator's coverage is checked on synthetic pass/fail draws
from a known logistic curve (pure NumPy, no simulation). Recomputations use NumPy and SciPy,
not the package's code.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import optimize
from scipy import stats as sps
from test_montecarlo import SPEC

from nwmr_jax import stats as st
from nwmr_jax.robust import headline as hl
from nwmr_jax.robust import margins as rm
from nwmr_jax.specs import ConfigError
from nwmr_jax.sweep import SweepResult, sweep_folder
from nwmr_jax.sweep_spec import load_spec

EXTRA = """
[[curve]]
key = "faults.0.w_a"
bins = 4

[[curve]]
key = "initial.dtheta"
baseline = 0.0

[[requirement]]
metric = "pos_max"
max = 0.12
p = 0.8
"""
BOUND, P_REQ, SEED, BINS = 0.12, 0.8, 7, 4


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """The two-cell sweep (initial.dtheta in {0, 0.2}) and the one-cell sweep of its cell
    dtheta = 0.2 (a grid of one value: the same random draws, the same compiled batches)."""
    root = tmp_path_factory.mktemp("robust")
    two = root / "two.toml"
    two.write_text(SPEC + EXTRA)
    one = root / "one.toml"
    one.write_text(
        SPEC.replace("values = [0.0, 0.2]", "values = [0.2]")
        + EXTRA.replace("baseline = 0.0\n", "")
    )
    out = {"two": root / "two", "one": root / "one"}
    sweep_folder(load_spec(two), out["two"], progress=False)
    sweep_folder(load_spec(one), out["one"], progress=False)
    return out


def _csv(folder, name):
    return pd.read_csv(folder / name)


# --- statistics per grid cell ------------------------------------------------------------


def test_cell_rows_equal_the_pooled_rows_of_a_one_cell_sweep(sweeps):
    for name in ("summary.csv", "paired.csv"):
        two, one = _csv(sweeps["two"], name), _csv(sweeps["one"], name)
        cell = two[~two.pooled & (two["initial.dtheta"] == 0.2)].reset_index(drop=True)
        pooled = one[one.pooled].reset_index(drop=True)
        assert len(cell) == len(pooled) > 0
        cols = [c for c in pooled.columns if c not in ("initial.dtheta", "pooled")]
        pd.testing.assert_frame_equal(cell[cols], pooled[cols], rtol=1e-9, atol=1e-15)
        assert two.pooled.iloc[: len(pooled)].all()  # pooled rows first, then each cell's


# --- degradation curves: curves.csv against NumPy ----------------------------------------


def test_curves_csv_equals_a_numpy_recomputation(sweeps):
    draws = pd.read_parquet(sweeps["two"] / "draws.parquet")
    curves = _csv(sweeps["two"], "curves.csv")
    man = json.loads((sweeps["two"] / "manifest.json").read_text())
    assert man["curve_metrics"] == ["pos_rmse", "pos_max"]
    sev = draws[draws.scheme == "kanayama_pi"].set_index("draw")["faults.0.w_a"].sort_index()
    n = len(sev)
    ranks = np.empty(n, int)
    ranks[np.lexsort((sev.index.to_numpy(), sev.to_numpy()))] = np.arange(n)
    bin_of = pd.Series(ranks * BINS // n, index=sev.index)  # equal-count bins of the ranks
    c = curves[curves.axis == "faults.0.w_a"]
    assert sorted(set(c.bin)) == list(range(BINS))
    for r in c.to_dict("records"):
        mine = bin_of[bin_of == r["bin"]].index
        d = draws[(draws.scheme == r["scheme"]) & draws.draw.isin(mine)]
        assert r["n_draws"] == len(d) == n // BINS
        assert r["lo"] == sev[mine].min() and r["hi"] == sev[mine].max()
        assert r["x"] == pytest.approx(np.median(sev[mine]), rel=1e-12)
        k = int(d.diverged.sum())
        assert r["n_diverged"] == k and r["failure_rate"] == pytest.approx(k / len(d))
        ci = sps.binomtest(k, len(d)).proportion_ci(0.95, method="wilson")
        assert r["failure_rate_ci_low"] == pytest.approx(ci.low, abs=1e-9)
        assert r["failure_rate_ci_high"] == pytest.approx(ci.high, abs=1e-9)
        x = d.loc[~d.diverged, r["metric"]].to_numpy()
        x = x[np.isfinite(x)]
        assert r["mean"] == pytest.approx(x.mean(), rel=1e-12)
        assert r["median"] == pytest.approx(np.median(x), rel=1e-12)
        p95 = np.quantile(x, 0.95)
        assert r["p95"] == pytest.approx(p95, rel=1e-12)
        assert r["cvar95"] == pytest.approx(x[x >= p95].mean(), rel=1e-12)
    # the bootstrap of a bin: the documented stream [seed, 100 + axis, bin, scheme]
    r = c[(c.scheme == "kanayama") & (c.metric == "pos_rmse") & (c.bin == 2)].iloc[0]
    d = draws[(draws.scheme == "kanayama") & draws.draw.isin(bin_of[bin_of == 2].index)]
    x = d.loc[~d.diverged, "pos_rmse"].to_numpy()
    rng = np.random.default_rng([SEED, 100, 2, 1])
    means = [x[rng.integers(0, len(x), len(x))].mean() for _ in range(int(r["n_boot"]))]
    lo, hi = np.quantile(means, [0.025, 0.975])
    assert (r["mean_ci_low"], r["mean_ci_high"]) == pytest.approx((lo, hi), rel=1e-12)


def test_grid_axis_curve_and_the_cells_against_the_baseline(sweeps):
    draws = pd.read_parquet(sweeps["two"] / "draws.parquet")
    curves = _csv(sweeps["two"], "curves.csv")
    summ = _csv(sweeps["two"], "summary.csv")
    c = curves[curves.axis == "initial.dtheta"]
    assert sorted(set(c.x)) == [0.0, 0.2] and (c.lo == c.hi).all()
    for r in c.to_dict("records"):  # a grid axis's bins are its cells
        s = summ[(summ.scheme == r["scheme"]) & (summ.metric == r["metric"]) & ~summ.pooled]
        s = s[s["initial.dtheta"] == r["x"]].iloc[0]
        assert (r["mean"], r["median"], r["failure_rate"]) == pytest.approx(
            (s["mean"], s["p50"], s["failure_rate"]), rel=1e-12
        )
    pairs = _csv(sweeps["two"], "curves_paired.csv")
    base = pairs[pairs.baseline.notna()]
    assert set(base.scheme_a) == {"kanayama_pi", "kanayama"} and (base.x == 0.2).all()
    for r in base.to_dict("records"):  # draw r of the cell against draw r of the baseline
        d = draws[draws.scheme == r["scheme_a"]].set_index("draw")
        a, b = d[d["initial.dtheta"] == 0.2], d[d["initial.dtheta"] == 0.0]
        a.index, b.index = a.index % 20, b.index % 20
        assert (a["faults.0.w_a"] == b["faults.0.w_a"].loc[a.index]).all()  # common draws
        both = ~a.diverged & ~b.diverged.loc[a.index]
        diff = (a[r["metric"]] - b[r["metric"]].loc[a.index])[both]
        assert r["n_both_ok"] == both.sum()
        assert r["mean_diff"] == pytest.approx(diff.mean(), rel=1e-10)
    scheme = pairs[pairs.baseline.isna() & (pairs.axis == "faults.0.w_a")]
    for r in scheme.to_dict("records"):  # scheme against scheme in each bin
        sel = curves[(curves.axis == "faults.0.w_a") & (curves.bin == r["bin"])]
        assert sel.lo.iloc[0] == r["lo"] and r["scheme_a"] == "kanayama_pi"


# --- tolerance margins: margins.csv against SciPy ----------------------------------------


def _scipy_margin(s, y, p, w=None):
    """The largest distinct severity where SciPy's non-increasing isotonic regression of the
    pass/fail (weights: copies per draw) is >= p, and the status."""
    w = np.ones(len(s)) if w is None else np.asarray(w, float)
    keep = w > 0
    u, inv = np.unique(s[keep], return_inverse=True)
    wu = np.bincount(inv, weights=w[keep])
    yu = np.bincount(inv, weights=(w * y)[keep]) / wu
    fit = optimize.isotonic_regression(yu, weights=wu, increasing=False).x
    k = int((fit >= p - 1e-12).sum())
    if k == len(u):
        return "holds everywhere", u[-1]
    return ("fails from the smallest severity", u[0]) if k == 0 else ("margin", u[k - 1])


def test_margins_csv_equals_a_scipy_recomputation(sweeps):
    draws = pd.read_parquet(sweeps["two"] / "draws.parquet")
    m = _csv(sweeps["two"], "margins.csv")
    rates = _csv(sweeps["two"], "pass_rates.csv")
    assert len(m) == 2 * 2  # axes x schemes
    for i, axis in enumerate(["faults.0.w_a", "initial.dtheta"]):
        n = 40
        rng = np.random.default_rng([SEED, 5000 + i])  # shared by the schemes of an axis
        counts = [np.bincount(rng.integers(0, n, n), minlength=n) for _ in range(50)]
        for scheme in ("kanayama_pi", "kanayama"):
            r = m[(m.axis == axis) & (m.scheme == scheme)].iloc[0]
            d = draws[draws.scheme == scheme].sort_values("draw")
            s = d[axis].to_numpy()
            y = ((d.pos_max <= BOUND) & ~d.diverged).to_numpy(float)
            assert r["n_pass"] == y.sum() and r["pass_rate"] == pytest.approx(y.mean())
            ci = sps.binomtest(int(y.sum()), n).proportion_ci(0.95, method="wilson")
            assert (r["pass_rate_ci_low"], r["pass_rate_ci_high"]) == pytest.approx(
                (ci.low, ci.high), abs=1e-9
            )
            status, margin = _scipy_margin(s, y, P_REQ)
            assert r["status"] == status and r["margin"] == margin
            boot = [_scipy_margin(s, y, P_REQ, w)[1] for w in counts]
            lo, hi = np.quantile(boot, [0.025, 0.975])
            assert (r["margin_ci_low"], r["margin_ci_high"]) == pytest.approx((lo, hi), rel=1e-12)
            rr = rates[(rates.axis == axis) & (rates.scheme == scheme)]
            assert rr.n_draws.sum() == n and rr.n_pass.sum() == y.sum()


# --- the margin estimator on a known logistic curve (pure NumPy) -------------------------

ALPHA, BETA = 6.0, -12.0  # P(pass | s) = 1 / (1 + exp(-(ALPHA + BETA s))), s in [0, 1]


def _true_margin(p: float) -> float:
    return (math.log(p / (1 - p)) - ALPHA) / BETA


def _draw(rng, n, levels=None):
    s = rng.uniform(0, 1, n) if levels is None else rng.integers(0, levels, n) / (levels - 1)
    y = rng.uniform(size=n) < 1.0 / (1.0 + np.exp(-(ALPHA + BETA * s)))
    return s, y.astype(float)


def test_the_estimator_recovers_a_known_margin():
    rng = np.random.default_rng(1)
    s, y = _draw(rng, 4000)
    for p in (0.8, 0.9, 0.95):
        counts = st._resample_counts(np.random.default_rng(2), len(s), 200)
        e = rm.estimate(s, y, p, counts)
        assert e["status"] == "margin"
        assert e["margin_ci_low"] <= _true_margin(p) <= e["margin_ci_high"]
        assert e["margin_ci_high"] - e["margin_ci_low"] < 0.12
        assert e["fitted"].max() <= 1.0 and np.all(np.diff(e["fitted"][np.argsort(s)]) <= 0)


def test_the_nominal_95_interval_covers_the_true_margin():
    """200 replications of 1000 draws at 40 severity levels (a grid axis): coverage 90-99 %.
    (Measured with 1000 replications of continuous severities: 93.2 % at 400 draws, 94.5 %
    at 1000; docs/robustness.md.)"""
    p, true = 0.9, _true_margin(0.9)
    rng = np.random.default_rng(3)
    hits = 0
    for k in range(200):
        s, y = _draw(rng, 1000, levels=40)
        counts = st._resample_counts(np.random.default_rng([4, k]), len(s), 200)
        e = rm.estimate(s, y, p, counts)
        hits += e["margin_ci_low"] <= true <= e["margin_ci_high"]
    assert 0.90 <= hits / 200 <= 0.99, hits


def test_holds_everywhere_and_fails_from_the_smallest_severity():
    rng = np.random.default_rng(5)
    s = rng.uniform(0.0, 0.2, 500)  # P(pass) >= 0.9 on the whole range: 6 - 12 s >= 3.6
    y = (rng.uniform(size=500) < 1 / (1 + np.exp(-(ALPHA + BETA * s)))).astype(float)
    counts = st._resample_counts(rng, 500, 100)
    assert rm.estimate(s, y, 0.9, counts)["status"] == "holds everywhere"
    s2 = rng.uniform(0.6, 1.0, 500)  # P(pass) < 0.8 everywhere
    y2 = (rng.uniform(size=500) < 1 / (1 + np.exp(-(ALPHA + BETA * s2)))).astype(float)
    e = rm.estimate(s2, y2, 0.8, counts)
    assert e["status"] == "fails from the smallest severity" and e["margin"] == s2.min()
    assert rm.estimate(s, np.ones(500), 0.95, counts)["status"] == "holds everywhere"
    # p = 1: the severity just below the first failing draw
    e = rm.estimate(s, y, 1.0, counts)
    below = np.sort(s)[np.sort(s) < s[y < 0.5].min()]
    assert e["status"] == "margin" and e["margin"] == below.max()
    # a plateau below p, then a cliff: no margin away from the smallest severity (the
    # isotonic fit can pass p on the first few draws, the boundary's known spike: then the
    # margin is within the first few percent of the range), while p = 0.85 finds the cliff
    s3 = rng.uniform(0.0, 1.0, 4000)
    y3 = (rng.uniform(size=4000) < np.where(s3 < 0.7, 0.9, 0.0)).astype(float)
    c3 = st._resample_counts(rng, 4000, 100)
    for seed in range(5):
        y3 = np.random.default_rng(seed).uniform(size=4000) < np.where(s3 < 0.7, 0.9, 0.0)
        e = rm.estimate(s3, y3.astype(float), 0.95, c3)
        assert e["status"] == "fails from the smallest severity" or e["margin"] < 0.03, e
        assert e["margin_ci_high"] < 0.08
    e = rm.estimate(s3, y3.astype(float), 0.85, c3)
    assert 0.68 < e["margin"] < 0.7 and e["margin_ci_low"] > 0.6


def test_isotonic_fit_and_crossing_against_scipy():
    rng = np.random.default_rng(6)
    for levels in (None, 12):  # continuous severities, and a grid (equal values pooled)
        s, y = _draw(rng, 300, levels)
        fit = rm.isotonic(s, y)
        u, inv = np.unique(s, return_inverse=True)
        yu = np.bincount(inv, weights=y) / np.bincount(inv)
        want = optimize.isotonic_regression(yu, weights=np.bincount(inv), increasing=False).x
        np.testing.assert_allclose(fit, want[inv], rtol=1e-12, atol=1e-12)
        w = rng.integers(0, 3, (4, 300)).astype(float)
        got, status = rm.crossing(s, y, 0.8, w)
        for j in range(4):
            assert (status[j], got[j]) == _scipy_margin(s, y, 0.8, w[j])


# --- the Python API and the folder --------------------------------------------------------


def test_result_api_reads_and_recomputes(sweeps):
    res = SweepResult.read(sweeps["two"])
    pd.testing.assert_frame_equal(res.curves(), _csv(sweeps["two"], "curves.csv"))
    pd.testing.assert_frame_equal(res.margins(), _csv(sweeps["two"], "margins.csv"))
    w = res.curves("faults.0.w_a")
    assert set(w.axis) == {"faults.0.w_a"}
    fresh = res.curves("faults.0.w_a", metrics=["pos_rmse", "pos_max"])  # recomputed
    pd.testing.assert_frame_equal(fresh, w, check_dtype=False, rtol=1e-12)
    two = res.curves("faults.0.w_a", bins=2)
    assert sorted(set(two.bin)) == [0, 1] and (two.n_draws == 20).all()
    again = res.margins(requirements=[{"metric": "pos_max", "max": BOUND, "p": P_REQ}])
    pd.testing.assert_frame_equal(again, res.margins(), check_dtype=False, rtol=1e-12)
    cell = res.cell_paired("kanayama", "initial.dtheta", 0.0, metrics=["pos_rmse"])
    got = _csv(sweeps["two"], "curves_paired.csv")
    got = got[(got.scheme_a == "kanayama") & got.baseline.notna() & (got.metric == "pos_rmse")]
    assert cell.mean_diff.iloc[0] == pytest.approx(got.mean_diff.iloc[0], rel=1e-12)
    fig = res.curve_figure("pos_max")
    mean = [ln for ln in fig.axes[0].lines if ln.get_gid() == "mean:faults.0.w_a:kanayama"]
    want = res.curves("faults.0.w_a")
    want = want[(want.scheme == "kanayama") & (want.metric == "pos_max")].sort_values("bin")
    np.testing.assert_allclose(mean[0].get_ydata(), want["mean"])
    np.testing.assert_allclose(mean[0].get_xdata(), want["x"])
    fig = res.margin_figure()
    mm = res.margins()
    for ax in fig.axes[:2]:
        for ln in ax.lines:
            if (ln.get_gid() or "").startswith("margin:"):
                _, axis, scheme = ln.get_gid().split(":")
                r = mm[(mm.axis == axis) & (mm.scheme == scheme)].iloc[0]
                assert ln.get_xdata()[0] == pytest.approx(r["margin"])
    assert res.headline() == hl.from_folder(sweeps["two"])


def test_printed_summary_and_report_open_with_the_headline(sweeps, capsys):
    from nwmr_jax.figures import write_sweep_figures
    from nwmr_jax.report import build
    from nwmr_jax.summary import study_summary

    out = sweeps["two"]
    text = study_summary(out, ["pos_rmse"])
    lines = hl.from_folder(out)
    assert lines and text.startswith("headline")
    first = " ".join(text.split("\n\n")[0].split())  # the headline paragraph, unwrapped
    assert first.startswith("headline") and f"- {lines[0]}" in first
    assert lines[0].startswith("pos_max <= 0.12 m with 80 % probability: kanayama_pi ")
    assert text.rstrip().splitlines()[-1].startswith("pos_max <= 0.12")  # margins at the end
    assert "tolerance margins (margins.csv):" in text
    assert "per grid cell (summary.csv, pooled = False):" in text
    # `nwmr sweep` prints its plan, then the headline; the report's path comes after
    from nwmr_jax.cli import main

    cli_out = out.parent / "cli"
    argv = ["sweep", str(out.parent / "two.toml"), "--out", str(cli_out), "--no-plot"]
    capsys.readouterr()
    assert main([*argv, "--no-progress"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[1].startswith("headline") and printed[-1].startswith("report: ")
    write_sweep_figures(SweepResult.read(out), out)
    page = build(out)
    body = page.split("<body>", 1)[1]
    assert body.index("<h2>Headline</h2>") < body.index("<h2>Study</h2>")
    assert body.index("Tolerance margins (margins.csv)") < body.index("<h2>Study</h2>")
    for name in ("margins.png", "curve_pos_rmse.png", "curve_pos_max.png"):
        assert body.count(f'alt="{name}"') == 1  # placed once, with its caption, in the
        assert body.index(f'alt="{name}"') < body.index("<h2>Study</h2>")  # headline section
    assert "<b>curve_pos_max.png</b>: Degradation of pos_max" in body


# --- headline rules on tables with known numbers ------------------------------------------

MAN = {
    "spec": "s.toml",
    "schemes": ["a", "b"],
    "n_total": 100,
    "dt": 0.01,
    "n_steps": 100,
    "inputs": {"a": "kinematic", "b": "kinematic"},
    "plots": {"metrics": ["pos_rmse"]},
    "drawn_units": {"faults.0.w_a": ""},
    "severity": [{"key": "faults.0.w_a", "discrete": False}],
}


def _pair(d, lo, hi, w, wlo, whi):
    return pd.DataFrame([{
        "scheme_a": "a", "scheme_b": "b", "metric": "pos_rmse", "mean_diff": d,
        "mean_diff_ci_low": lo, "mean_diff_ci_high": hi, "win_rate_a": w,
        "win_rate_ci_low": wlo, "win_rate_ci_high": whi,
    }])  # fmt: skip


def test_headline_says_only_what_the_intervals_support():
    win = hl.pair_sentences(_pair(-6.2e-4, -6.5e-4, -5.9e-4, 0.93, 0.917, 0.942), MAN)
    assert win == ["a beats b on pos_rmse in 93.0 % [91.7, 94.2] of draws, by 0.62 mm "
                   "[0.59, 0.65] on average."]  # fmt: skip
    lose = hl.pair_sentences(_pair(0.02, 0.01, 0.03, 0.2, 0.1, 0.3), MAN)[0]
    assert lose.startswith("b beats a on pos_rmse in 80.0 % [70.0, 90.0]") and "20 mm" in lose
    zero = hl.pair_sentences(_pair(0.001, -0.002, 0.004, 0.55, 0.45, 0.65), MAN)[0]
    assert "unresolved" in zero and "beats" not in zero.split("(")[0]
    none = hl.pair_sentences(_pair(0.001, math.nan, math.nan, 0.55, math.nan, math.nan), MAN)
    assert "no interval" in none[0] and "not resolved" in none[0]
    m = pd.DataFrame([
        {"requirement": "pos_max <= 0.1", "metric": "pos_max", "bound": 0.1, "upper": True,
         "p": 0.95, "axis": "faults.0.w_a", "scheme": sc, "status": status, "margin": mg,
         "margin_ci_low": lo, "margin_ci_high": hi, "severity_min": 0.0, "severity_max": 0.5}
        for sc, status, mg, lo, hi in (("a", "margin", 0.38, 0.35, 0.41),
                                       ("b", "margin", 0.21, 0.18, 0.24))
    ])  # fmt: skip
    text = hl.margin_sentences(m, MAN)
    assert text[0] == (
        "pos_max <= 0.1 m with 95 % probability: a keeps it up to w_a = 0.38 [0.35, 0.41]; "
        "b keeps it up to w_a = 0.21 [0.18, 0.24]."
    )
    assert text[1].startswith("a tolerates the largest w_a")
    m.loc[1, ["margin", "margin_ci_low", "margin_ci_high"]] = [0.34, 0.30, 0.37]  # overlap
    assert len(hl.margin_sentences(m, MAN)) == 1
    m.loc[0, "status"] = "holds everywhere"
    assert (
        "a keeps it over the whole drawn range (w_a up to 0.500" in hl.margin_sentences(m, MAN)[0]
    )
    m.loc[1, "status"] = "fails from the smallest severity"
    assert (
        "b misses it from the smallest drawn w_a (0.000; margin interval [0.30, 0.37])"
        in (hl.margin_sentences(m, MAN)[0])
    )


# --- detection counted as a reviewer counts it --------------------------------------------


def test_a_pre_onset_alarm_is_a_false_alarm_and_not_a_detection():
    """Six draws by hand: p_fa over the fault-free draws, p_d without pre-onset alarms."""
    inf = math.inf
    rows = [  # onset, first alarm before the onset, first at or after it
        (inf, inf, inf),  # fault-free, quiet
        (inf, 3.0, inf),  # fault-free, false alarm
        (inf, inf, inf),  # fault-free, quiet
        (5.0, inf, 5.4),  # detected after 0.4 s
        (5.0, 4.0, 5.0),  # alarm raised before the onset and still on at it: false alarm
        (5.0, inf, 9.0),  # alarm 4 s late: outside the 2 s window
    ]
    df = pd.DataFrame(rows, columns=["det_onset", "roc_dv_tb_00", "roc_dv_ta_00"])
    df["scheme"], df["diverged"], df["det_dv_window"] = "s", False, 2.0
    t = st.detection(df, {"s": {"dv": (0.1,)}}).iloc[0]
    assert t.n_fault_free == 3 and t.n_fault == 3
    assert t.p_fa == pytest.approx(1 / 3)  # draw 1 of the 3 fault-free
    assert t.p_fa_pooled == pytest.approx(2 / 6)  # draws 1 and 4 alarmed before an onset
    assert t.p_d == pytest.approx(1 / 3)  # draw 3 only; draw 4 is a false alarm
    assert t.p_d_any == pytest.approx(2 / 3)  # counting draw 4's alarm at the onset
    assert t.delay_median == pytest.approx(0.4)
    ci = sps.binomtest(1, 3).proportion_ci(0.95, method="wilson")
    assert (t.p_fa_ci_low, t.p_fa_ci_high) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_auc_leaves_out_dominated_thresholds():
    # monotone points: the plain trapezoids through (0,0) (0.1,0.5) (0.4,0.9) (1,1)
    plain = 0.1 * 0.25 + 0.3 * 0.7 + 0.6 * 0.95
    assert st.auc([0.1, 0.4], [0.5, 0.9]) == pytest.approx(plain, abs=1e-12)
    # a low threshold that alarms on noise before the onset: p_fa 0.9, p_d 0.2; dominated
    assert st.auc([0.1, 0.4, 0.9], [0.5, 0.9, 0.2]) == pytest.approx(plain, abs=1e-12)


def test_detection_finalize_counts_a_pre_onset_alarm_as_no_detection():
    import jax.numpy as jnp

    from nwmr_jax import metrics

    spec = metrics.DetectionSpec(("dv",), ((0.1,),))
    acc = {  # index 0: the configured threshold, then the grid
        "det_dv_tb": jnp.array([[4.0, 4.0], [jnp.inf, jnp.inf]]),
        "det_dv_ta": jnp.array([[5.0, 5.0], [5.4, 5.4]]),
    }
    params = (metrics.DetectorParams(threshold=0.1, window=2.0),)
    out = metrics.detection_finalize(acc, spec, params, jnp.array([5.0, 5.0]))
    assert out["det_dv_false_alarm"].tolist() == [1.0, 0.0]
    assert out["det_dv_detected"].tolist() == [0.0, 1.0]
    assert out["det_dv_delay"][0] == jnp.inf and float(out["det_dv_delay"][1]) == pytest.approx(0.4)


def test_detection_warnings(tmp_path):
    from nwmr_jax import config
    from nwmr_jax.sweep import detection_tables

    cfg = tmp_path / "c.toml"
    cfg.write_text(
        'scheme = "kanayama_pi_fo"\n[sim]\nhorizon = 1.0\n[metrics]\nt_settle = 0.5\n'
        "[[faults]]\nt_on = 0.5\nv_a = 0.2\n[detection.dv]\nt_start = 0.999\n"
    )
    notes = config.advisories(config.load(cfg))
    assert any("detection.dv.t_start = 0.999: not before the last sample" in x for x in notes)
    spec_path = tmp_path / "s.toml"
    spec_path.write_text(
        f'base = "{cfg.as_posix()}"\nn_draws = 4\nbootstrap = 0\n[override.detection.dv]\n'
        't_start = 0.1\nroc_n = 2\n[[draw]]\nkey = "faults.0.v_a"\ndist = "uniform"\n'
        "low = 0.1\nhigh = 0.3\n"
    )
    spec = load_spec(spec_path)
    df = pd.DataFrame({"scheme": "kanayama_pi_fo", "diverged": False, "det_onset": 0.5,
                       "det_dv_window": math.inf, "roc_dv_tb_00": math.inf,
                       "roc_dv_ta_00": 0.6, "roc_dv_tb_01": math.inf,
                       "roc_dv_ta_01": math.inf}, index=range(4))  # fmt: skip
    with pytest.warns(UserWarning, match="no fault-free draw, so p_fa is undefined"):
        table, _, _ = detection_tables(spec, df)
    assert table.p_fa.isna().all() and (table.p_d_any >= 0).all()


# --- spec errors: one line, naming file, key, value and what is allowed --------------------


W, G = '[[curve]]\nkey = "faults.0.w_a"\n', '[[curve]]\nkey = "initial.dtheta"\n'
CURVE_ERRORS = [
    ('[[curve]]\nkey = "faults.0.w_b"\n', r"curve.0.key = 'faults.0.w_b': not a drawn key"),
    (G + "bins = 3\n", r"curve.0.bins = 3: .*grid.*its values"),
    (W + "bins = 1\n", r"curve.0.bins = 1: must be an integer in \[2, 100\]"),
    (G + "baseline = 0.1\n", r"baseline = 0.1: not a value of the grid; allowed: 0, 0.2"),
    (W + "baseline = 0.0\n", r"curve.0.baseline = 0: only a grid axis"),
    (W + 'metrics = ["pos_rmsee"]\n', r"metrics.0 = 'pos_rmsee': unknown metric \(did you mean"),
    (W + "binz = 3\n", r"curve.0.binz: unknown key \(did you mean 'bins'\?\); allowed here: "),
    (W + W, r"curve.1.key = 'faults.0.w_a': has a curve already"),
]


@pytest.mark.parametrize("extra, message", CURVE_ERRORS)
def test_curve_spec_errors_are_one_line(tmp_path, extra, message):
    path = tmp_path / "bad.toml"
    path.write_text(SPEC + extra)
    with pytest.raises(ConfigError, match=message) as exc:
        load_spec(path)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]  # nothing written


def test_severity_flag_of_a_draw(tmp_path):
    path = tmp_path / "s.toml"
    text = SPEC.replace("low = 0.0\nhigh = 0.6\n", "low = 0.0\nhigh = 0.6\nseverity = true\n", 1)
    path.write_text(text)
    axes = load_spec(path).curves
    assert [(a.key, a.bins, a.discrete, a.grid) for a in axes] == [
        ("faults.0.w_a", 10, False, False), ("initial.dtheta", 10, True, True),
    ]  # fmt: skip
    path.write_text(text.replace("severity = true", 'severity = "yes"'))
    with pytest.raises(ConfigError, match=r"draw.0.severity = 'yes': must be true or false"):
        load_spec(path)
