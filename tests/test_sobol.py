"""Sobol indices (issue 19): the Ishigami function through the sweep's batches against its
analytic indices, a key with no effect, each draw's inverse CDF against scipy.stats, and
what a Sobol sweep writes (and what an ordinary sweep into its folder removes).

`probe_ishigami` (tests/probe_scheme.py) is a test-only scheme whose effort is
horizon (11 + Ishigami(x1, x2, x3)); x4 is drawn and has no effect. float64 (conftest)."""

from __future__ import annotations

import json
import math
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from probe_scheme import ishigami_indices, registered

import nwmr_jax as nw
from nwmr_jax import cli, outdir
from nwmr_jax.draws import Draw
from nwmr_jax.robust.sobol import blocks, quantile
from nwmr_jax.specs import ConfigError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module", autouse=True)
def probes():
    """The test-only schemes, registered for this module's tests only."""
    with registered():
        yield


N_BASE = 1024


def ishigami_spec(tmp_path: Path, **sens) -> dict:
    (tmp_path / "ishigami.toml").write_text(
        'scheme = "probe_ishigami"\n[sim]\ndt = 0.01\nhorizon = 0.02\n[metrics]\nt_settle = 0.0\n'
    )
    draws = [
        {"key": f"gains.x{i}", "dist": "uniform", "low": -math.pi, "high": math.pi}
        for i in range(1, 5)
    ]
    sens = {"method": "sobol", "n_base": N_BASE, "metrics": ["effort"], **sens}
    return {"base": str(tmp_path / "ishigami.toml"), "seed": 7, "draw": draws, "sensitivity": sens}


@pytest.fixture(scope="module")
def ishigami(probes, tmp_path_factory):
    return nw.sobol(ishigami_spec(tmp_path_factory.mktemp("sobol")))


def test_ishigami_indices_lie_within_their_intervals(ishigami):
    """S1 = (0.314, 0.442, 0, 0), ST = (0.558, 0.442, 0.244, 0) (Ishigami and Homma 1990):
    every analytic index lies inside its 95 % interval, and the intervals are narrow enough
    (half-width < 0.1 at N = 1024) that this says something."""
    s1, st = ishigami_indices()
    d = ishigami.indices.set_index("key")
    keys = [f"gains.x{i}" for i in range(1, 5)]
    for key, a1, at in zip(keys, s1, st, strict=True):
        r = d.loc[key]
        assert r.S1_low <= a1 <= r.S1_high, (key, r.S1, r.S1_conf, a1)
        assert r.ST_low <= at <= r.ST_high, (key, r.ST, r.ST_conf, at)
        assert r.S1_conf < 0.1 and r.ST_conf < 0.1
    assert (d.runs == N_BASE * 6).all() and (d.n_diverged == 0).all()


def test_a_key_with_no_effect_has_a_total_index_whose_interval_holds_0(ishigami):
    r = ishigami.indices.set_index("key").loc["gains.x4"]
    assert r.ST_low <= 0 <= r.ST_high and r.S1_low <= 0 <= r.S1_high
    st = ishigami.indices.set_index("key").ST
    assert (st.drop("gains.x4") > 0.2).all()  # each key that acts is told apart from 0


def test_the_sample_maps_through_the_draws_and_repeats_a_in_each_ab_block(ishigami):
    """Rows are SALib's blocks A, AB_1..AB_4, B per base row: AB_i is A with column i of B,
    so x4's AB row repeats A's metric exactly (that is why its ST is 0)."""
    d = ishigami.draws
    assert list(d.block[:6]) == ["A", "AB.gains.x1", "AB.gains.x2", "AB.gains.x3",
                                 "AB.gains.x4", "B"]  # fmt: skip
    a, ab4, b = (d[d.block == k].reset_index(drop=True) for k in ("A", "AB.gains.x4", "B"))
    np.testing.assert_array_equal(ab4[["gains.x1", "gains.x2", "gains.x3"]],
                                  a[["gains.x1", "gains.x2", "gains.x3"]])  # fmt: skip
    np.testing.assert_array_equal(ab4["gains.x4"], b["gains.x4"])
    np.testing.assert_array_equal(ab4.effort, a.effort)
    x = a[[f"gains.x{i}" for i in (1, 2, 3)]].to_numpy().T
    f = np.sin(x[0]) + 7 * np.sin(x[1]) ** 2 + 0.1 * x[2] ** 4 * np.sin(x[0])
    np.testing.assert_allclose(a.effort, 0.02 * (11 + f), rtol=1e-12)
    assert d["gains.x1"].between(-math.pi, math.pi).all()


def test_each_distributions_inverse_cdf_matches_scipy():
    from scipy import stats

    u = np.array([1e-6, 0.01, 0.3, 0.5, 0.77, 0.999])
    cases = [
        (Draw("k", "uniform", {"low": -2.0, "high": 3.0}), stats.uniform(-2.0, 5.0).ppf(u)),
        (Draw("k", "normal", {"mean": 1.0, "std": 0.5}), stats.norm(1.0, 0.5).ppf(u)),
        (
            Draw("k", "lognormal", {"mu": -1.0, "sigma": 0.3}),
            stats.lognorm(0.3, scale=math.exp(-1.0)).ppf(u),
        ),  # fmt: skip
        (
            Draw("k", "truncnormal", {"mean": 0.1, "std": 0.1, "low": -0.2, "high": 0.4}),
            stats.truncnorm(-3.0, 3.0, loc=0.1, scale=0.1).ppf(u),
        ),  # fmt: skip
    ]
    for draw, want in cases:
        np.testing.assert_allclose(quantile(draw, u), want, rtol=1e-9, err_msg=draw.dist)
    choice = Draw("k", "choice", {}, (5.0, 1.0, 2.0), (1.0, 2.0, 1.0))
    np.testing.assert_array_equal(quantile(choice, np.array([0.1, 0.24, 0.26, 0.74, 0.76])),
                                  [5.0, 5.0, 1.0, 1.0, 2.0])  # fmt: skip
    grid = Draw("k", "grid", {}, (0.0, 0.5, 1.0))
    np.testing.assert_array_equal(quantile(grid, np.array([0.1, 0.4, 0.9])), [0.0, 0.5, 1.0])
    assert list(blocks(["a", "b"], 2)) == ["A", "AB.a", "AB.b", "B"] * 2


def test_a_sobol_sweep_writes_its_files_and_an_ordinary_sweep_removes_them(tmp_path, capsys):
    """`nwmr sweep` of a spec with [sensitivity] method = "sobol": draws.parquet, sobol.csv,
    sobol_effort.png, manifest.json (kind sobol), report.html, and no summary.csv; a sweep of
    the same folder without [sensitivity] removes sobol.csv and the figure."""
    spec = ishigami_spec(tmp_path)
    path = tmp_path / "spec.toml"
    path.write_text(_toml(spec))
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress", "--x64"]) == 0
    printed = capsys.readouterr().out
    assert "Sobol indices (sobol.csv)" in printed and "gains.x2 ST 0.4" in printed
    assert "no effect resolved: gains.x4" in printed
    names = {p.name for p in out.iterdir()}
    assert {"draws.parquet", "sobol.csv", "sobol_effort.png", "manifest.json",
            "report.html"} <= names and "summary.csv" not in names  # fmt: skip
    fp = outdir.STUDIES["sobol"]  # every file is one the one list knows (claim removes it)
    assert all(n in fp.files or any(fnmatch(n, q) for q in fp.patterns) for n in names), names
    man = json.loads((out / "manifest.json").read_text())
    assert man["kind"] == "sobol" and man["sobol"]["runs_per_scheme"] == 6 * N_BASE
    assert "Sobol indices" in (out / "report.html").read_text()
    t = pd.read_csv(out / "sobol.csv")
    assert len(t) == 4 and set(t.key) == {f"gains.x{i}" for i in range(1, 5)}
    spec.pop("sensitivity")
    spec["n_draws"] = 8
    path.write_text(_toml(spec))
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress", "--no-plot",
                     "--no-report"]) == 0  # fmt: skip
    names = {p.name for p in out.iterdir()}
    assert "summary.csv" in names and not names & {"sobol.csv", "sobol_effort.png"}


def _toml(spec: dict) -> str:
    from nwmr_jax.tuning.output import dumps_toml

    return dumps_toml(spec)


@pytest.mark.parametrize(
    "sens, message",
    [
        (
            {"method": "sobel"},
            "sensitivity.method = 'sobel': unknown method (did you mean 'sobol'?)",
        ),
        ({"method": "sobol", "n_base": 1000}, "sensitivity.n_base = 1000: must be a power of 2"),
        ({"method": "rank", "n_base": 64}, "sensitivity.n_base: only for method = 'sobol'"),
        ({"method": "sobol", "metrics": ["pos_rmse", "pos_rmse"]}, "a metric is listed twice"),
        ({"method": "sobol", "resamples": 5}, "sensitivity.resamples = 5: out of range"),
        (
            {"method": "sobol", "nbase": 64},
            "sensitivity.nbase: unknown key (did you mean 'n_base'?)",
        ),
    ],
)
def test_a_bad_sensitivity_table_is_one_line(sens, message):
    draw = [{"key": "initial.dy", "dist": "uniform", "low": -0.1, "high": 0.1}]
    spec = {"base": "configs/circle_kinematic.toml", "sensitivity": sens, "draw": draw}
    with pytest.raises(ConfigError) as e:
        nw.load_sweep_spec(spec, root=ROOT)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_a_sobol_sweep_refuses_n_draws_and_resume(tmp_path, capsys):
    path = tmp_path / "spec.toml"
    path.write_text(_toml(ishigami_spec(tmp_path)))
    out = tmp_path / "never"
    assert cli.main(["sweep", str(path), "--n-draws", "10", "--out", str(out)]) == 2
    assert "--n-draws does not apply" in capsys.readouterr().err
    assert not out.exists()
