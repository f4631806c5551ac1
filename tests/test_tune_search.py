"""CMA-ES (`optimizer.name = "cmaes"`) and stopping on convergence: a convex toy objective
is minimized without a candidate ever leaving its box, a small real spec is lowered (and
polished by adam), a diverged candidate is rejected, and the tolerance stops a run."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from test_tune import SPEC

from nwmr_jax import tuning as T
from nwmr_jax.tuning.cmaes import population_size
from nwmr_jax.tuning.loop import converged


@pytest.fixture(scope="module")
def spec(tmp_path_factory) -> T.TuneSpec:
    path = tmp_path_factory.mktemp("spec") / "tiny.toml"
    path.write_text(SPEC)
    return T.load_spec(path)


def _boxed(spec: T.TuneSpec) -> T.TuneSpec:
    """Two gains: k_x in the closed box [1, 3] (sigmoid), k_theta in (0, inf) (log)."""
    g = {x.key: x for x in spec.gains}
    kx = dataclasses.replace(g["gains.kinematic.k_x"], lo=1.0, hi=3.0, lo_open=False)
    kt = g["gains.kinematic.k_theta"]
    return dataclasses.replace(spec, gains=(kx, kt), objective={"pos_ise": 1.0})


def test_cmaes_minimizes_a_convex_toy_and_never_leaves_the_box(spec):
    """J = (k_x - 3.5)^2 + (ln k_theta - ln 7)^2: the minimum over the box is k_x = 3 (the
    upper end: the unconstrained optimum lies outside), k_theta = 7. Every candidate the
    search evaluates is recorded and must lie in its box."""
    s = _boxed(spec).with_overrides(steps=120, tol=0.0, population=8, sigma=1.0, polish=0)
    seen = []

    def value(x, values, mask):
        x = np.asarray(x)
        seen.append(x.copy())
        j = (x[:, 0] - 3.5) ** 2 + (np.log(x[:, 1]) - np.log(7.0)) ** 2
        return jnp.asarray(j), ({"pos_ise": jnp.asarray(j)}, jnp.zeros(len(j), jnp.int32))

    s = dataclasses.replace(s, optimizer="cmaes")
    r = T.tune(s, progress=False, value=value)
    xs = np.concatenate(seen)
    assert len(xs) == 8 * 121 and len(r["history"]) == 121
    assert xs[:, 0].min() >= 1.0 and xs[:, 0].max() <= 3.0 and xs[:, 1].min() > 0
    b = r["best"]
    assert b["gains.kinematic.k_x"] == pytest.approx(3.0, abs=1e-3)
    assert b["gains.kinematic.k_theta"] == pytest.approx(7.0, rel=1e-3)
    assert b["objective"] == pytest.approx(0.25, abs=1e-3)
    hist = pd.DataFrame(r["history"])
    assert (hist.objective <= hist["mean"] + 1e-12).all() and r["evaluations"] == 1 + 8 * 120


def test_cmaes_rejects_diverged_candidates(spec):
    """Candidates with k_theta > 5 'diverge' (NaN): told +inf, never the best, counted."""
    s = dataclasses.replace(
        _boxed(spec).with_overrides(steps=30, tol=0.0, population=6, polish=0), optimizer="cmaes"
    )

    def value(x, values, mask):
        x = np.asarray(x)
        j = (x[:, 0] - 2.0) ** 2 + (np.log(x[:, 1]) - np.log(9.0)) ** 2
        j = np.where(x[:, 1] > 5.0, np.nan, j)
        return jnp.asarray(j), ({"pos_ise": jnp.asarray(j)}, jnp.asarray(np.isnan(j), jnp.int32))

    r = T.tune(s, progress=False, value=value)
    hist = pd.DataFrame(r["history"])
    assert hist.n_rejected.sum() > 0
    assert r["best"]["gains.kinematic.k_theta"] <= 5.0
    assert math.isfinite(r["best"]["objective"])


def test_cmaes_lowers_a_small_spec_and_polish_continues_it(spec):
    """4 generations of 6 candidates x 3 draws (one jitted batch each), then 3 L-BFGS trials
    (the polish's share of the 7 steps: ceil(0.4 x 7) = 3)."""
    s = dataclasses.replace(
        spec.with_overrides(steps=7, tol=0.0, population=6, polish=0.4, gradient_cost=3.0),
        optimizer="cmaes",
    )
    assert population_size(dataclasses.replace(s, settings=spec.settings)) == 4 + int(
        3 * math.log(7)
    )
    r = T.tune(s, progress=False)
    hist = pd.DataFrame(r["history"])
    assert list(hist.phase) == ["cmaes"] * 5 + ["polish"] * 3
    assert r["best"]["objective"] < 0.97 * r["initial"]["objective"]
    assert r["stop_reason"] == "cmaes: steps; polish: steps"
    # the generation's values are the objective's: re-evaluate the best gains one at a time
    vg = T.make_value_and_grad(spec, T.make_batch(spec))
    x = jnp.asarray([r["best"][k] for k in spec.keys], jnp.float64)
    (j, _), _ = vg(x, r["batch"].values, r["batch"].mask)
    assert float(j) == pytest.approx(r["best"]["objective"], rel=1e-10)


def test_converged_rule():
    assert not converged([1.0] * 5, 1e-3, 5)  # needs window + 1 values
    assert converged([1.0] * 6, 1e-3, 5)
    assert not converged([1.0, 0.99, 0.99, 0.99, 0.99, 0.99], 1e-3, 5)
    assert converged([1.0, 0.9995, 0.9995, 0.9995, 0.9995, 0.9995], 1e-3, 5)
    assert not converged([1.0] * 50, 0.0, 5)  # tol 0: never


def test_gradient_loop_stops_on_convergence(spec):
    """A stand-in objective that flattens out: the loop stops with reason 'converged' right
    after the window shows less than tol relative improvement, long before its step limit."""
    one = spec.with_overrides(steps=500, learning_rate=0.3, clip=0.0, tol=1e-4, window=5)
    one = dataclasses.replace(one, gains=one.gains[:1], objective={"pos_ise": 1.0})

    def fake_vg(x, values, mask):
        j = 1.0 + jnp.sum((x - 3.0) ** 2)
        return (j, ({"pos_ise": j}, jnp.int32(0))), 2.0 * (x - 3.0)

    r = T.tune(one, progress=False, vg=fake_vg)
    best = np.minimum.accumulate([h["objective"] for h in r["history"]])
    assert r["stop_reason"] == "converged" and len(r["history"]) < 500
    assert best[-6] - best[-1] <= 1e-4 * best[-6]
    assert best[-7] - best[-2] > 1e-4 * best[-7]  # it stopped at the first chance
    assert r["best"]["objective"] < 1.01  # started at 1 + (2 - 3)^2 = 2


def test_bench_times_interleave_the_programs_and_say_the_devices():
    """`nwmr bench --tune` calls each program once to warm up, then once per round in turn
    (the order is recorded; no duration is asserted); its table names the device count."""
    from nwmr_jax.tuning import bench as tb

    order = []
    progs = {name: (lambda name=name: order.append(name)) for name in ("a", "b")}
    times = tb._cpu_times(progs, rounds=3)
    assert order == ["a", "b"] * 4 and set(times) == {"a", "b"}
    info = {"cpu": "X", "usable_cores": 2, "platform": "cpu", "jax": "0", "devices": ["d0", "d1"]}
    assert "2 device(s)" in tb.markdown([], [], info)


def test_race_summary_means_spreads_and_the_defaults_gap():
    """The race's table from its rows: per spec, budget and method the mean and spread over
    the seeds, the gap to the best mean, and the default's gap (the issue's 0.1 % target)."""
    from nwmr_jax.tuning import bench as tb

    def row(method, seed, best, gains=7):
        return {"spec": "kanayama_pi", "gains": gains, "method": method, "seed": seed,
                "budget": 200, "best": best, "initial": 1.0, "wall_s": 1.0,
                "gradient_cost": 3.0}  # fmt: skip

    rows = [row("cmaes", s, b) for s, b in enumerate((1.0, 1.2, 1.1))]
    rows += [row(tb.default_method(7), s, b) for s, b in enumerate((1.002, 1.0, 1.001))]
    rows += [row("adam", None, 1.5)]
    table = {r["method"]: r for r in tb.summary(rows)}
    assert table["cmaes"]["mean"] == pytest.approx(1.1) and table["cmaes"]["max"] == 1.2
    d = table[tb.default_method(7)]
    assert d["mean"] == pytest.approx(1.001) and d["gap_pct"] == 0.0 and d["runs"] == 3
    assert table["cmaes"]["gap_pct"] == pytest.approx(100 * 0.099 / 1.001)
    (t,) = tb.targets(list(table.values()))
    assert t["met"] and t["best"] == tb.default_method(7) == "auto"
    assert not t["gradient_beats_free"]  # adam (1.5) against cmaes (1.1); auto is neither
    rows.append(row("lbfgs", None, 1.05))
    (t,) = tb.targets(tb.summary(rows))
    assert t["gradient_beats_free"]


def test_race_merges_an_earlier_races_rows_at_the_same_gradient_cost():
    """`--merge`: an earlier race's rows of the methods this one did not run join its table;
    a row of a method it ran is replaced; one charged another gradient cost is refused."""
    from nwmr_jax.specs import ConfigError
    from nwmr_jax.tuning import bench as tb

    def row(method, best, cost=3.0):
        return {"spec": "gismc", "gains": 4, "method": method, "seed": None, "budget": 200,
                "best": best, "initial": 1.0, "wall_s": 1.0, "gradient_cost": cost}  # fmt: skip

    now = [row("auto", 0.5)]
    both = tb.merged(now, [row("cmaes", 0.6), row("auto", 0.7)])
    assert sorted((r["method"], r["best"]) for r in both) == [("auto", 0.5), ("cmaes", 0.6)]
    with pytest.raises(ConfigError, match="gismc=3.2"):
        tb.merged(now, [row("cmaes", 0.6, cost=3.2)])
