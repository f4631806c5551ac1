"""Tuned comparisons (a sweep spec with [tune]): the training draws are disjoint from the
compared draws, bad [tune] tables get one-line errors and write nothing, and a tiny tuned
comparison writes default/, tuned/ and a comparison table consistent with them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nwmr_jax.api import load_sweep_spec as load_spec
from nwmr_jax.cli import main
from nwmr_jax.draws import DrawTable
from nwmr_jax.tuning.objective import draw_indices, make_batch

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "configs" / "figure8_faults.toml").as_posix()
TUNE = """
[tune]
n_draws = 3
seed = 8
objective = { pos_ise = 1.0, effort = 1e-5 }
optimizer = { name = "cmaes", steps = 2, population = 4, polish = 0 }
[tune.gains]
kanayama_pi = [{ key = "gains.kinematic.k_x" }, { key = "gains.inner.kp_v" }]
kanayama = [{ key = "gains.k_x" }]
"""
SWEEP = f"""
base = "{BASE}"
schemes = ["kanayama_pi", "kanayama"]
n_draws = 6
seed = 7
chunk = 64
bootstrap = 20
[override]
sim = {{ dt = 0.005, horizon = 1.0, record_every = 1 }}
metrics = {{ t_settle = 0.5 }}
[scheme_override.kanayama]
disturbances = []
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.3
high = 0.3
[[draw]]
key = "initial.dtheta"
dist = "grid"
values = [0.0, 0.2]
[plots]
metrics = ["pos_rmse"]
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


def test_training_and_comparison_draws_are_disjoint(tmp_path):
    """Another seed, and replicate indices past the sweep's in every grid cell."""
    spec = load_spec(_write(tmp_path, SWEEP + TUNE))
    sweep_vals = DrawTable(spec).values(np.arange(spec.n_total))
    for t in spec.tune.specs.values():
        assert t.sweep.settings.seed == 8 != spec.settings.seed
        table, idx = draw_indices(t)
        n_sweep, n_train = spec.settings.n_draws, t.sweep.settings.n_draws
        rep, cell = idx % table.settings.n_draws, idx // table.settings.n_draws
        assert len(idx) == 2 * n_train and set(cell) == {0, 1}
        assert rep.min() >= n_sweep and set(rep) == set(range(n_sweep, n_sweep + n_train))
        train = make_batch(t).values
        assert not set(np.asarray(train["initial.dy"])) & set(sweep_vals["initial.dy"])
        assert set(np.asarray(train["initial.dtheta"])) == {0.0, 0.2}
        # the same replicate of the same seed would give the same value: the disjointness
        # above is not an accident of the seeds alone
        same = DrawTable(table.with_overrides(seed=spec.settings.seed)).values(np.arange(6))
        np.testing.assert_array_equal(same["initial.dy"], sweep_vals["initial.dy"][:6])


BAD = {
    "not a table": (None, "tune = 3: must be a table ([tune])"),
    "unknown key": (
        TUNE.replace("[tune]\n", "[tune]\ngain = 1\n"),
        "tune.gain: unknown key (did you mean 'gains'?)",
    ),
    "scheme not compared": (
        TUNE.replace("kanayama = [", "asmc = ["),
        "tune.gains.asmc: not one of the compared schemes kanayama_pi, kanayama",
    ),
    "scheme not tuned": (
        TUNE.replace('kanayama = [{ key = "gains.k_x" }]\n', ""),
        "tune.gains: no gains for kanayama; every compared scheme is tuned",
    ),
    "same seed": (TUNE.replace("seed = 8", "seed = 7"), "tune.seed = 7: equals the sweep's seed"),
    "bad gain key": (
        TUNE.replace('kanayama = [{ key = "gains.k_x" }]', 'kanayama = [{ key = "gains.k_xx" }]'),
        "tune.gains.kanayama.0.key = 'gains.k_xx': unknown key",
    ),
    "bad optimizer": (
        TUNE.replace('name = "cmaes"', 'name = "cma"'),
        "tune.optimizer.name = 'cma': unknown optimizer (did you mean 'cmaes'?)",
    ),
    "bad objective": (
        TUNE.replace("pos_ise = 1.0", "pos_max = 1.0"),
        "tune.objective.pos_max: not a differentiable metric",
    ),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_tune_table_one_line_exit_2_writes_nothing(name, tmp_path, capsys):
    tune, expected = BAD[name]
    path = _write(tmp_path, "tune = 3\n" + SWEEP if tune is None else SWEEP + tune)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"error: {path}: "), err
    assert expected in err, err
    assert not out.exists()


def test_tuned_comparison_end_to_end(tmp_path, capsys):
    path = _write(tmp_path, SWEEP + TUNE)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--x64", "--no-progress", "--no-plot"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert set(man["tuned_gains"]) == {"kanayama_pi", "kanayama"}
    for t in man["tunes"].values():
        assert t["objective_tuned"] <= t["objective_start"]
        assert t["evaluations"] == 1 + 2 * 4 and t["training_replicates"] == [6, 9]
    d = pd.read_parquet(out / "default" / "draws.parquet")
    t = pd.read_parquet(out / "tuned" / "draws.parquet")
    pd.testing.assert_frame_equal(
        d[["draw", "scheme", "initial.dy"]], t[["draw", "scheme", "initial.dy"]]
    )
    # the tuned sweep ran the tuned gains: k_x differs, so the metrics differ
    assert not np.allclose(d.pos_rmse.to_numpy(), t.pos_rmse.to_numpy())
    comp = pd.read_csv(out / "comparison.csv")
    sd = pd.read_csv(out / "default" / "summary.csv")
    st = pd.read_csv(out / "tuned" / "summary.csv")
    row = comp[(comp.kind == "scheme") & (comp.scheme == "kanayama") & (comp.metric == "pos_rmse")]
    ref_d = sd[(sd.scheme == "kanayama") & (sd.metric == "pos_rmse")]["mean"].iloc[0]
    ref_t = st[(st.scheme == "kanayama") & (st.metric == "pos_rmse")]["mean"].iloc[0]
    assert row["default"].iloc[0] == pytest.approx(ref_d) and row["tuned"].iloc[0] == pytest.approx(
        ref_t
    )
    assert (comp.kind == "win_rate").any()
    for folder in (out, out / "default", out / "tuned"):  # one report per sweep and the whole
        assert (folder / "report.html").is_file(), folder
    text = (out / "tuned_gains.toml").read_text()
    assert "[scheme_override.kanayama.gains]" in text


@pytest.mark.parametrize("name", ["ch4_tuned", "ch3_2_tuned"])
def test_shipped_tuned_comparisons_are_valid(name):
    spec = load_spec(ROOT / "sweeps" / f"{name}.toml")
    plans = spec.tune.specs
    assert set(plans) == set(spec.schemes)
    assert {p.settings.population for p in plans.values()} == {8}
    assert {p.settings.steps for p in plans.values()} == {12}
    for p in plans.values():
        assert p.optimizer == "cmaes" and p.settings.tol == 0.0 and len(p.gains) == 4
        assert p.sweep.settings.seed != spec.settings.seed
        assert p.first_replicate == spec.settings.n_draws
