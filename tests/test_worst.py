"""Worst-case search (issue 19): against a known maximiser, on the faces of its box, against
random sampling at the same budget, and the written scenario replayed by `nwmr run`.

The known maximiser is the test-only scheme `probe_peak` (tests/probe_scheme.py): its effort
is horizon (20 - sum_i w_i (x_i - a_i)^2) over four drawn gains, largest at a = PEAK. float64
(conftest). The same compiled batch serves every search of a test module (one shape)."""

from __future__ import annotations

import json
import tomllib
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from probe_scheme import PEAK, WEIGHTS, registered

import nwmr_jax as nw
from nwmr_jax import cli, outdir
from nwmr_jax.robust.box import from_spec
from nwmr_jax.robust.worst import to_box
from nwmr_jax.specs import ConfigError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module", autouse=True)
def probes():
    """The test-only schemes, registered for this module's tests only."""
    with registered():
        yield


HORIZON, DT = 0.02, 0.01


def probe_spec(tmp_path: Path, box=((-1.0, 1.0),) * 4, worst=None, **top) -> dict:
    (tmp_path / "probe.toml").write_text(
        f'scheme = "probe_peak"\n[sim]\ndt = {DT}\nhorizon = {HORIZON}\n[metrics]\nt_settle = 0.0\n'
    )
    draws = [
        {"key": f"gains.x{i + 1}", "dist": "uniform", "low": lo, "high": hi}
        for i, (lo, hi) in enumerate(box)
    ]
    w = {"metric": "effort", "budget": 320, "initial": 32, "population": 16}
    return {"base": str(tmp_path / "probe.toml"), "seed": 3, "draw": draws,
            "worst": {**w, **(worst or {})}, **top}  # fmt: skip


def effort(x) -> float:
    return HORIZON * (
        20.0 - sum(w * (a - b) ** 2 for w, a, b in zip(WEIGHTS, x, PEAK, strict=True))
    )


def test_candidates_beyond_a_face_run_on_the_face():
    z = np.array([[-0.1, 0.0, 0.4, 1.0, 1.07]])
    np.testing.assert_array_equal(to_box(z), [[0.0, 0.0, 0.4, 1.0, 1.0]])


def test_search_finds_the_known_maximiser_inside_the_box_and_beats_random(tmp_path):
    """CMA-ES alone (320 runs, 4 keys): within 0.05 of PEAK in every key and within 1e-4 of
    the largest effort; the worst of 320 random draws is measurably less bad."""
    res = nw.worst_case(probe_spec(tmp_path))
    r = res.table.iloc[0]
    x = [r[f"gains.x{i}"] for i in range(1, 5)]
    assert np.max(np.abs(np.subtract(x, PEAK))) < 0.05, x
    assert effort(PEAK) - 1e-4 < r["value"] <= effort(PEAK)
    assert r["value"] == pytest.approx(effort(x), rel=1e-12)  # the point is the one that ran
    assert r["evaluations"] <= r["budget"] == r["random_evaluations"] == 320
    assert r["random_worst"] < r["value"] - 1e-4 and r["search_wins"]
    assert r["initial_worst"] <= r["random_worst"]  # the initial batch is part of random's
    h = res.history[res.history.method == "search"]
    assert h.best.is_monotonic_increasing and h.evaluations.max() == r["evaluations"]


def test_gradient_steps_refine_the_point_and_count_in_the_budget(tmp_path):
    res = nw.worst_case(probe_spec(tmp_path, worst={"gradient_steps": 12}))
    r = res.table.iloc[0]
    x = [r[f"gains.x{i}"] for i in range(1, 5)]
    assert np.max(np.abs(np.subtract(x, PEAK))) < 0.01, x
    assert r["found_by"] == "gradient"
    assert r["evaluations"] <= 320  # 12 steps x (1 + 4) forward-equivalents included


def test_a_maximiser_outside_the_box_is_found_on_its_face(tmp_path):
    """x1's peak 0.3 lies outside [-1, 0.1] and x2's -0.45 outside [0, 1]: the worst point is
    on the faces x1 = 0.1, x2 = 0, exactly (candidates beyond a face run on it); no point
    that ran is outside the box."""
    box = ((-1.0, 0.1), (0.0, 1.0), (-1.0, 1.0), (-1.0, 1.0))
    res = nw.worst_case(probe_spec(tmp_path, box=box))
    r = res.table.iloc[0]
    assert r["gains.x1"] == 0.1 and r["gains.x2"] == 0.0
    runs = res.runs
    assert len(runs) == 2 * 320 - 32 and set(runs.method) == {"random", "cmaes"}
    for i, (lo, hi) in enumerate(box):
        assert runs[f"gains.x{i + 1}"].between(lo, hi).all()
    assert runs.objective.max() == r["worst"]


def test_a_requirement_margin_is_minimised(tmp_path):
    spec = probe_spec(tmp_path, requirement=[{"metric": "effort", "max": 0.39}])
    spec["worst"].pop("metric")
    spec["worst"]["requirement"] = "effort <= 0.39"
    r = nw.worst_case(spec).table.iloc[0]
    assert r["sense"] == "min margin" and r["objective"] == "effort <= 0.39"
    assert r["worst"] == pytest.approx(0.39 - r["value"], abs=1e-15)
    assert -0.01 - 1e-12 <= r["worst"] < -0.01 + 1e-4
    assert r["random_worst"] > r["worst"]  # random's smallest margin is larger


def test_the_box_of_each_distribution():
    spec = nw.load_sweep_spec(
        {
            "base": "configs/circle_kinematic.toml",
            "draw": [
                {"key": "initial.dx", "dist": "normal", "mean": 0.1, "std": 0.2},
                {
                    "key": "initial.dy",
                    "dist": "truncnormal",
                    "mean": 0,
                    "std": 1,
                    "low": -0.3,
                    "high": 0.5,
                },  # fmt: skip
                {"key": "faults.0.mu_R", "dist": "choice", "values": [0.3, 0.1, 0.2]},
                {"key": "faults.0.t_on", "dist": "grid", "low": 2.0, "high": 8.0, "num": 4},
                {"key": "initial.dtheta", "dist": "uniform", "low": -0.5, "high": 0.25},
            ],
        },
        root=ROOT,
    )
    box = from_spec(spec, tail=0.001)
    from scipy.stats import norm

    dx, dy, mu, t_on, th = box.axes
    assert (dx.low, dx.high) == pytest.approx(norm.ppf([0.001, 0.999], 0.1, 0.2), rel=1e-12)
    assert (dy.low, dy.high, th.low, th.high) == (-0.3, 0.5, -0.5, 0.25)
    assert mu.values == (0.1, 0.2, 0.3) and t_on.values == (2.0, 4.0, 6.0, 8.0)
    u = np.array([0.0, 0.24, 0.26, 0.5, 0.99, 1.0])
    np.testing.assert_array_equal(t_on.value(u), [2.0, 2.0, 4.0, 6.0, 8.0, 8.0])
    np.testing.assert_allclose(th.value(u), -0.5 + 0.75 * u)
    np.testing.assert_array_equal(mu.value(mu.unit(np.array([0.1, 0.2, 0.3]))), [0.1, 0.2, 0.3])


WORST = {"metric": "pos_iae", "budget": 48, "initial": 16, "population": 16}


def _replay_spec(tmp_path: Path, worst: dict = WORST) -> Path:
    """kanayama on the circle with sensor noise (each point its own stream) and a drawn
    actuator fault: a real scheme for the CLI and the replay."""
    base = (ROOT / "configs/circle_kinematic.toml").as_posix()
    table = "".join(f"{k} = {json.dumps(v)}\n" for k, v in worst.items())
    text = f"""
base = "{base}"
seed = 5
[override]
sim.horizon = 1.0
metrics.t_settle = 0.5
sensors.std_x = 0.01
[worst]
{table}[[draw]]
key = "faults.0.t_on"
dist = "uniform"
low = 0.1
high = 0.6
[[draw]]
key = "faults.0.mu_R"
dist = "uniform"
low = 0.0
high = 0.6
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.3
high = 0.3
"""
    p = tmp_path / "replay.toml"
    p.write_text(text)
    return p


def test_nwmr_worst_writes_a_scenario_that_nwmr_run_replays(tmp_path, capsys):
    spec = _replay_spec(tmp_path)
    out = tmp_path / "out"
    assert cli.main(["worst", str(spec), "--out", str(out), "--x64", "--no-progress",
                     "--no-plot"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "worst case of pos_iae" in printed and "kanayama" in printed
    t = pd.read_csv(out / "worst.csv")
    man = json.loads((out / "manifest.json").read_text())
    assert man["kind"] == "worst" and set(man["files"]) >= {"worst.csv", "worst_kanayama.toml"}
    fp = outdir.STUDIES["worst"]  # every file is one the one list knows (claim removes it)
    for name in (p.name for p in out.iterdir()):
        assert name in fp.files or any(fnmatch(name, q) for q in fp.patterns), name
    r = t.iloc[0]
    toml = tomllib.loads((out / "worst_kanayama.toml").read_text())
    assert toml["sensors"]["draw"] == r["draw_index"] and toml["sensors"]["seed"] == 5
    assert toml["faults"][0]["t_on"] == r["faults.0.t_on"] and 0.1 <= r["faults.0.t_on"] <= 0.6
    run_out = tmp_path / "run"
    assert cli.main(["run", str(out / "worst_kanayama.toml"), "--x64", "--out", str(run_out),
                     "--no-plot"]) == 0  # fmt: skip
    m = json.loads((run_out / "metrics.json").read_text())["metrics"]
    assert m["pos_iae"] == pytest.approx(r["value"], rel=1e-6)
    html = (out / "report.html").read_text()
    assert "Worst-case search" in html and "worst_kanayama.toml" in html


@pytest.mark.parametrize(
    "worst, message",
    [
        (
            {"metric": "pos_rmsee"},
            "worst.metric = 'pos_rmsee': unknown metric (did you mean 'pos_rmse'?)",
        ),
        ({"budget": 20}, "worst.budget = 20: must leave at least one generation"),
        ({"requirement": "pos_max <= 1"}, "the spec has no [[requirement]]"),
        ({"metric": "pos_iae", "requirement": "x"}, "give metric or requirement, not both"),
        ({"sigma": 0.0}, "worst.sigma = 0.0: out of range; allowed: (0, 1]"),
        ({"budjet": 10}, "worst.budjet: unknown key (did you mean 'budget'?)"),
    ],
)
def test_a_bad_worst_table_is_one_line_naming_file_key_and_range(tmp_path, worst, message):
    base = {k: v for k, v in WORST.items() if k != "metric"}
    spec = _replay_spec(tmp_path, {**base, **worst})
    with pytest.raises(ConfigError) as e:
        nw.load_sweep_spec(str(spec))
    assert message in str(e.value) and "\n" not in str(e.value)
    assert str(e.value).startswith(str(spec))


def test_bad_flags_stop_before_anything_is_written(tmp_path, capsys):
    spec = _replay_spec(tmp_path)
    out = tmp_path / "never"
    assert cli.main(["worst", str(spec), "--budget", "8", "--out", str(out)]) == 2
    assert cli.main(["worst", str(spec), "--metric", "pos_max", "--requirement", "x",
                     "--out", str(out)]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "worst.budget = 8" in err[0] and "give one of them" in err[1]
    assert not out.exists()


def test_worst_case_refuses_a_spec_without_draws(tmp_path):
    spec = probe_spec(tmp_path)
    spec.pop("draw")
    with pytest.raises(ConfigError, match="has no \\[\\[draw\\]\\]"):
        nw.worst_case(spec)
