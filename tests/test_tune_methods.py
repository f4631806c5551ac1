"""The second round of tuning: the L-BFGS polish never makes CMA-ES's result worse, IPOP
restarts solve Rastrigin more often than one run at equal budget, L-BFGS reaches known
minima (a smooth test function, a tiny closed loop's objective against an independent
derivative-free minimizer), the search seed is not the draws' seed, and the cost a tune
counts is the sum of its phases' and stays within its caps.

Test functions are stand-ins for the compiled objective (`tune(value=..., vg=...)`), so they
run in milliseconds; the closed-loop tests share one tiny spec (3 draws, 1 s, float64) of
`test_tune.SPEC`.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from test_tune import SPEC

from nwmr_jax import tuning as T
from nwmr_jax.tuning.ledger import measure_gradient_cost
from nwmr_jax.tuning.plots import history_figure, phase_starts

COST = 2.5  # the gradient cost charged by the stand-in tests (no timing)


@pytest.fixture(autouse=True, scope="module")
def _no_plugin_left_registered():
    """The schedule plugin a spec loads is unregistered after this module, so the registry
    (and the key reference other tests compare with the docs) is as it was before."""
    import sys

    from nwmr_jax import plugins
    from nwmr_jax.schemes import CHECKS, SCHEMES

    before, checks = dict(SCHEMES), dict(CHECKS)
    yield
    SCHEMES.clear()
    SCHEMES.update(before)
    CHECKS.clear()
    CHECKS.update(checks)
    sys.modules.pop("nwmr_jax.tuning.schedule", None)
    plugins._LOADED.pop("nwmr_jax.tuning.schedule", None)


@pytest.fixture(scope="module")
def spec(tmp_path_factory) -> T.TuneSpec:
    path = tmp_path_factory.mktemp("spec") / "tiny.toml"
    path.write_text(SPEC)
    return T.load_spec(path)


def _on(spec, gains, optimizer="cmaes", **settings) -> T.TuneSpec:
    s = dataclasses.replace(spec, gains=tuple(gains), objective={"pos_ise": 1.0})
    return dataclasses.replace(s, optimizer=optimizer).with_overrides(**settings)


def _free(n, start):
    return [T.Gain(f"g{i}", -math.inf, math.inf, True, True, start) for i in range(n)]


def _boxed(n, lo, hi, start):
    return [T.Gain(f"g{i}", lo, hi, False, False, start) for i in range(n)]


def stand_ins(f):
    """(population value, value-and-gradient) of f(x) (x: the gains), as the tune calls them."""

    def value(x, values, mask):
        j = jax.vmap(f)(jnp.asarray(x))
        return j, ({"pos_ise": j}, jnp.zeros(j.shape, jnp.int32))

    def vg(x, values, mask):
        j, g = jax.value_and_grad(f)(x)
        return (j, ({"pos_ise": j}, jnp.int32(0))), g

    return jax.jit(value), jax.jit(vg)


def rosenbrock(x):
    return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)


def rastrigin(x):
    return 10.0 * x.shape[0] + jnp.sum(x**2 - 10.0 * jnp.cos(2 * jnp.pi * x))


# --- the polish ----------------------------------------------------------------------------


def _phases(r):
    hist = pd.DataFrame(r["history"])
    return hist[hist.phase == "cmaes"], hist[hist.phase == "polish"]


def test_polish_descends_to_the_known_minimum_and_never_goes_up(spec):
    """Rosenbrock in 4 free gains (minimum 0 at x = 1): a short CMA-ES, then the polish from
    its best in the coordinates of its final sigma and covariance. Every accepted polish
    trial is lower than the one before (the line search accepts only decreases), the result
    is no worse than CMA-ES's best, and the polish gets to the minimum."""
    value, vg = stand_ins(rosenbrock)
    s = _on(spec, _free(4, 0.0), steps=400, tol=0.0, population=8, polish=0.8,
            max_retries=3)  # fmt: skip
    r = T.tune(s, progress=False, value=value, vg=vg, gradient_cost=COST)
    cm, po = _phases(r)
    assert len(cm) == 81 and len(po) >= 5  # CMA-ES kept 80 % of the steps for the polish
    acc = po[po.accepted].objective.to_numpy()
    line = po.objective.to_numpy()
    assert r["best"]["objective"] <= cm.objective.min()
    # the accepted points of the line search: each one lower than the last accepted
    kept = [line[0]]
    for j in line[1:]:
        if j < kept[-1]:
            kept.append(j)
    assert np.all(np.diff(kept) < 0) and kept[-1] == acc.min()
    x = np.array([r["best"][f"g{i}"] for i in range(4)])
    assert r["best"]["objective"] < 1e-10 and np.abs(x - 1).max() < 1e-4, (x, r["stop_reason"])


def test_polish_with_a_wrong_gradient_returns_cmaes_best(spec):
    """A gradient of the wrong sign (every L-BFGS direction uphill): the line search accepts
    nothing, the polish stalls, and the tune returns exactly CMA-ES's best."""
    value, _ = stand_ins(rosenbrock)

    def wrong(x, values, mask):
        j, g = jax.value_and_grad(rosenbrock)(x)
        return (j, ({"pos_ise": j}, jnp.int32(0))), -g

    s = _on(spec, _free(3, 0.0), steps=60, tol=0.0, population=6, polish=0.5)
    r = T.tune(s, progress=False, value=value, vg=jax.jit(wrong), gradient_cost=COST)
    cm, po = _phases(r)
    assert len(po) > 1 and r["stop_reason"].endswith("polish: stalled")
    assert (po.objective.iloc[1:] >= po.objective.iloc[0]).all()
    # the polish's first row is CMA-ES's best point again (another program: the last bit)
    assert r["best"]["objective"] <= cm.objective.min()
    assert r["best"]["objective"] == pytest.approx(cm.objective.min(), rel=1e-15)


def test_polish_on_a_tiny_closed_loop_is_no_worse_than_cmaes(spec):
    """The real tiny spec (7 gains, 3 draws): 4 generations, then the polish on the rest of a
    budget of 120 forward-equivalents: never above CMA-ES's best, within the budget."""
    s = dataclasses.replace(spec, optimizer="cmaes").with_overrides(
        steps=1000, budget=120.0, tol=0.0, population=6, polish=0.5, gradient_cost=3.0
    )
    r = T.tune(s, progress=False)
    cm, po = _phases(r)
    assert len(cm) == 1 + 9 and len(po) >= 5  # (120 - 60 - 1) // 6 generations
    assert r["best"]["objective"] <= cm.objective.min()
    assert po.objective.min() < cm.objective.min()  # here it improves on it, too
    assert r["cost"]["forward_equivalents"] <= 120.0


# --- restarts and the search seed -----------------------------------------------------------


def _solved(spec, batch, restarts, seed, budget=20000.0):
    value, _ = stand_ins(rastrigin)
    s = _on(spec, _free(4, 3.0), steps=100000, budget=budget, tol=1e-4, window=10,
            sigma=2.0, polish=0.0, restarts=restarts, seed=seed)  # fmt: skip
    r = T.tune(s, progress=False, value=value, batch=batch)
    assert r["cost"]["forward_equivalents"] <= budget
    return r["best"]["objective"] < 1e-6, r


def test_restarts_solve_rastrigin_more_often_at_equal_budget(spec):
    """Rastrigin in 4 free gains (global minimum 0 at x = 0, a local minimum near every other
    integer point, f >= 0.99 there), from x = 3 with sigma 2, a budget of 20000 evaluations,
    4 search seeds: IPOP (restarts, the population doubled each time) reaches the global
    minimum more often than one run (which stalls in a local minimum after a few hundred),
    and each restart is a run of rows in history.csv with its population."""
    batch = T.make_batch(spec)
    once = [_solved(spec, batch, 0, seed)[0] for seed in range(4)]
    runs = [_solved(spec, batch, 9, seed) for seed in range(4)]
    ipop = [ok for ok, _ in runs]
    assert sum(ipop) >= 3 and sum(ipop) > sum(once) + 1, (ipop, once)
    hist = pd.DataFrame(runs[0][1]["history"])
    assert hist.restart.max() >= 1 and runs[0][1]["restarts"] == hist.restart.max()
    pops = hist[hist.step > 0].groupby("restart").population.max().to_numpy()
    assert list(pops) == [8 * 2**k for k in range(len(pops))]


def test_search_seed_is_not_the_draws_seed(spec):
    """optimizer.seed re-seeds CMA-ES only: other seeds, other candidates, the same objective
    at the start (the draws); the same seed, the same search."""
    value, _ = stand_ins(rastrigin)
    runs = {}
    for seed in (0, 1, 0):
        s = _on(spec, _boxed(3, -5.12, 5.12, 3.0), steps=5, polish=0.0, seed=seed)
        runs.setdefault(seed, []).append(pd.DataFrame(T.tune(s, progress=False, value=value)
                                                      ["history"]))  # fmt: skip
    a, b, again = runs[0][0], runs[1][0], runs[0][1]
    assert a.objective.iloc[0] == b.objective.iloc[0]
    assert not np.allclose(a.objective.iloc[1:], b.objective.iloc[1:])
    pd.testing.assert_frame_equal(a.drop(columns="wall_s"), again.drop(columns="wall_s"))
    assert spec.sweep.settings.seed == 5 and spec.settings.seed == 0


# --- L-BFGS ----------------------------------------------------------------------------------


def test_lbfgs_reaches_the_minimum_of_a_smooth_function(spec):
    """Rosenbrock in 5 free gains from x = 0 (minimum 0 at x = 1), and a quadratic in the
    logarithms of 3 one-sided gains (minimum at x = (0.5, 7, 300)): to 1e-6 in x."""
    _, vg = stand_ins(rosenbrock)
    s = _on(spec, _free(5, 0.0), "lbfgs", steps=2000, tol=1e-12, window=5, sigma=0.5)
    r = T.tune(s, progress=False, vg=vg, gradient_cost=COST)
    x = np.array([r["best"][f"g{i}"] for i in range(5)])
    assert np.abs(x - 1).max() < 1e-6 and r["best"]["objective"] < 1e-12, r["stop_reason"]
    assert r["cost"]["gradients"] == len(r["history"]) < 400

    c = jnp.asarray([0.5, 7.0, 300.0])
    _, vg = stand_ins(lambda x: jnp.sum((jnp.log(x) - jnp.log(c)) ** 2 * jnp.arange(1, 4)))
    gains = [T.Gain(f"g{i}", 0.0, math.inf, True, True, 1.0) for i in range(3)]
    r = T.tune(_on(spec, gains, "lbfgs", steps=200, tol=1e-12, window=5), progress=False,
               vg=vg, gradient_cost=COST)  # fmt: skip
    x = np.array([r["best"][f"g{i}"] for i in range(3)])
    np.testing.assert_allclose(x, c, rtol=1e-6)


def test_lbfgs_reaches_the_minimum_of_a_tiny_closed_loop(spec):
    """Two gains of the tiny spec with an interior optimum (k_theta, kp_v): L-BFGS on the
    forward-mode gradient gets within 1e-7 of the minimum that SciPy's Nelder-Mead (no
    gradients) finds on the objective alone, and to the same gains within 1 %."""
    from scipy.optimize import minimize

    keep = ("gains.kinematic.k_theta", "gains.inner.kp_v")
    s = dataclasses.replace(
        spec, optimizer="lbfgs", gains=tuple(g for g in spec.gains if g.key in keep)
    ).with_overrides(steps=300, tol=1e-10, window=5, gradient_cost=3.0)
    r = T.tune(s, progress=False)
    batch = r["batch"]
    f = jax.jit(T.make_value(s, batch))

    def j(logx):
        return float(f(jnp.exp(jnp.asarray(logx)), batch.values, batch.mask)[0])

    ref = minimize(j, np.log([g.start for g in s.gains]), method="Nelder-Mead",
                   options={"xatol": 1e-9, "fatol": 1e-13, "maxiter": 4000})  # fmt: skip
    best = r["best"]
    assert best["objective"] <= ref.fun * (1 + 1e-7), (best["objective"], ref.fun)
    assert best["objective"] < 0.97 * r["initial"]["objective"]
    np.testing.assert_allclose([best[k] for k in keep], np.exp(ref.x), rtol=1e-2)


def test_lbfgs_backtracks_past_a_diverging_region(spec):
    """J = (x - 5)^2, non-finite for x > 3 (a draw diverges): trial points beyond 3 are
    rejected (the step halved), none becomes the result, and L-BFGS closes in on 3."""

    def vg(x, values, mask):
        j = jnp.sum((x - 5.0) ** 2)
        j = jnp.where(x[0] > 3.0, jnp.nan, j)
        return (j, ({"pos_ise": j}, jnp.int32(0))), 2.0 * (x - 5.0)

    s = _on(spec, _free(1, 0.0), "lbfgs", steps=80, tol=0.0, sigma=1.0)
    r = T.tune(s, progress=False, vg=jax.jit(vg), gradient_cost=COST)
    hist = pd.DataFrame(r["history"])
    assert r["rejected"] and not hist.accepted[hist.g0 > 3.0].any()
    assert 2.99 < r["best"]["g0"] <= 3.0 and r["rejected_candidates"] == len(r["rejected"])


# --- accounting ------------------------------------------------------------------------------


def test_counted_cost_is_the_sum_of_its_phases_and_within_the_caps(spec):
    """CMA-ES with restarts and the polish under a budget: the total forward-equivalents are
    the phases' sum, candidates + cost x gradients, the last history row's running count and
    at most the budget; every row's counts and wall time keep running across phases."""
    value, vg = stand_ins(rastrigin)
    budget = 500.0
    s = _on(spec, _boxed(3, -5.12, 5.12, 3.0), steps=100000, budget=budget, tol=1e-3,
            window=5, population=6, restarts=3, polish=0.3, seed=4)  # fmt: skip
    r = T.tune(s, progress=False, value=value, vg=vg, gradient_cost=COST)
    c, hist = r["cost"], pd.DataFrame(r["history"])
    phases = c["phases"]
    assert {"cmaes", "cmaes.1", "polish"} <= set(phases)
    assert c["forward_equivalents"] == pytest.approx(
        sum(p["forward_equivalents"] for p in phases.values()), rel=1e-12
    )
    assert c["forward_equivalents"] == pytest.approx(c["candidates"] + COST * c["gradients"])
    assert c["candidates"] == hist.population.sum() == sum(p["candidates"] for p in phases.values())
    assert c["gradients"] == (hist.phase == "polish").sum() == phases["polish"]["gradients"]
    assert hist.forward_equivalents.iloc[-1] == pytest.approx(c["forward_equivalents"])
    assert c["forward_equivalents"] <= budget and sum(p["rows"] for p in phases.values()) == len(
        hist
    )
    for col in ("forward_equivalents", "candidates", "gradients", "wall_s"):
        assert (np.diff(hist[col].to_numpy()) >= 0).all(), col
    # CMA-ES kept the polish's reserve (30 % of the budget)
    search = sum(p["forward_equivalents"] for k, p in phases.items() if k.startswith("cmaes"))
    assert search <= 0.7 * budget


def test_steps_cap_the_whole_tune_polish_included(spec):
    """steps = 5 (`nwmr tune --steps 5`): 5 rows after the start, CMA-ES and polish together."""
    value, vg = stand_ins(rosenbrock)
    s = _on(spec, _free(3, 0.0), steps=5, tol=0.0, population=6, polish=0.4)
    r = T.tune(s, progress=False, value=value, vg=vg, gradient_cost=COST)
    hist = pd.DataFrame(r["history"])
    assert len(hist) == 6 and list(hist.phase) == ["cmaes"] * 4 + ["polish"] * 2
    assert r["stop_reason"] == "cmaes: steps; polish: steps"


def test_gradient_cost_is_the_ratio_of_interleaved_cpu_times(monkeypatch):
    """measure_gradient_cost on a fake clock: the forward program takes 2 units (4 on its
    first timed call, a slow stretch), the gradient 7: the fastest of each, 7 / 2."""
    import time

    clock = {"t": 0.0, "calls": 0}
    monkeypatch.setattr(time, "process_time", lambda: clock["t"])

    def forward():
        clock["calls"] += 1
        clock["t"] += 4.0 if clock["calls"] == 2 else 2.0

    def vg():
        clock["t"] += 7.0

    assert measure_gradient_cost(forward, vg) == pytest.approx(3.5)


# --- the figure ------------------------------------------------------------------------------


def test_history_figure_marks_the_phases_and_keeps_legends_off_the_curves(spec):
    """history.png: a dashed line where a restart and the polish begin, and the legends
    outside the axes (below them), so no legend covers a curve."""
    hist = pd.DataFrame(
        {
            "step": np.arange(8),
            "phase": ["cmaes"] * 5 + ["polish"] * 3,
            "restart": [0, 0, 0, 1, 1] + [np.nan] * 3,
            "objective": np.linspace(1.0, 0.5, 8),
            "accepted": [True] * 8,
            **{k: np.linspace(1.0, 2.0, 8) for k in spec.keys},
        }
    )
    assert phase_starts(hist) == [(3.0, "restart 1"), (5.0, "polish")]
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = history_figure(spec, hist)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    a, b = fig.axes[:2]
    dashed = [ln.get_xdata()[0] for ln in a.get_lines() if ln.get_linestyle() == "--"]
    assert dashed == [2.5, 4.5]
    renderer = canvas.get_renderer()
    for ax in (a, b):
        leg = ax.get_legend().get_window_extent(renderer)
        box = ax.get_window_extent(renderer)
        assert leg.y1 <= box.y0  # wholly below the axes


# --- the many-gain scheme ----------------------------------------------------------------------


def test_schedule_scheme_is_kanayama_pi_at_constant_knots_and_interpolates(spec):
    """kanayama_pi_schedule (a plugin a tune spec loads): with every knot at the Kanayama
    default it runs kanayama_pi's closed loop to 1e-12; its gains at time t are NumPy's
    linear interpolation of the knots (held after t_end)."""
    from nwmr_jax import config
    from nwmr_jax.sim import make_rollout

    table = T.spec_from_table(
        {"plugin": "nwmr_jax.tuning.schedule", **_schedule_table(spec)}, "s.toml", "."
    ).config.table
    sched = config.from_table(table, "s.toml", quiet=True)
    plain = config.from_table({**table, "scheme": "kanayama_pi", "gains": {}}, "p.toml", quiet=True)
    a = jax.jit(make_rollout(sched.spec))(sched.scenario)[0]
    b = jax.jit(make_rollout(plain.spec))(plain.scenario)[0]
    for k in ("pos_ise", "theta_e_ise", "effort"):
        assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-12), k

    from nwmr_jax.tuning.schedule import N_KNOTS, KanayamaScheduleGains, scheduled

    rng = np.random.default_rng(0)
    knots = {f"{n}_{i}": float(rng.uniform(1, 20)) for n in ("k_x", "k_y", "k_theta")
             for i in range(N_KNOTS)}  # fmt: skip
    g = KanayamaScheduleGains(**knots, t_end=7.0)
    ts = np.linspace(0, 7.0, N_KNOTS)
    for t in (0.0, 1.3, 3.5, 6.99, 9.0):
        k = scheduled(g, jnp.asarray(t))
        ref = np.interp(t, ts, [knots[f"k_y_{i}"] for i in range(N_KNOTS)])
        assert float(k.k_y) == pytest.approx(ref, rel=1e-12), t


def _schedule_table(spec):
    t = dict(spec.table)
    t["scheme"] = "kanayama_pi_schedule"
    t["gain"] = [{"key": "gains.schedule.k_x_3"}]
    t["optimizer"] = {"name": "lbfgs"}
    return t


def test_default_method_is_auto(spec):
    """No optimizer.name: "auto" (the race's default, docs/tuning.md), for few gains and many."""
    table = {k: v for k, v in spec.table.items() if k != "optimizer"}
    assert T.spec_from_table(table, "t.toml").optimizer == "auto"
    many = _schedule_table(spec)
    many["gain"] = [{"key": f"gains.schedule.{n}_{i}"} for n in ("k_x", "k_y", "k_theta")
                    for i in range(8)]  # fmt: skip
    many["plugin"] = "nwmr_jax.tuning.schedule"
    many["optimizer"] = {}
    assert T.spec_from_table(many, "t.toml").optimizer == "auto"


def test_auto_chooses_by_the_gradients_price_against_finite_differences():
    """`choose`: L-BFGS at n / r >= 0.8, else CMA-ES with the polish's share (n gains, r the
    dearer of the gradient's flops ratio and charged cost); the race's seven specs and the
    crossover's 12-gain one fall where the race says at their measured ratios (docs/tuning.md
    "The default")."""
    from nwmr_jax.tuning.loop import choose

    assert choose(4, 5.0, 1.0).method == "lbfgs" and choose(4, 5.0, 1.0).polish == 0.0
    assert choose(4, 1.0, 5.0).method == "lbfgs" and choose(4, None, 5.0).advantage == 0.8
    c = choose(4, 5.0 + 1e-9, 1.0)
    assert c.method == "cmaes" and c.polish == 0.2
    assert choose(4, 1.0, 5.0 + 1e-9).method == "cmaes"  # the time is the dearer here
    assert choose(4, 6.0, 1.0, polish=0.3).polish == 0.3
    race = {(7, 5.52, 2.91): "lbfgs", (6, 6.00, 3.00): "lbfgs", (24, 4.60, 19.97): "lbfgs",
            (8, 6.67, 2.94): "lbfgs", (6, 5.41, 2.97): "lbfgs", (4, 6.02, 3.75): "cmaes",
            (10, 15.57, 9.52): "cmaes", (12, 4.55, 40.15): "cmaes"}  # fmt: skip
    assert {k: choose(*k).method for k in race} == race
    assert choose(24, 4.60, 19.97).advantage == pytest.approx(24 / 19.97)
    # CMA-ES keeps the polish only where its share pays for n gradients at their charged cost
    assert choose(4, 6.02, 3.75, 0.2, budget=200.0).polish == 0.2  # 40 >= 15
    assert choose(10, 15.57, 9.52, 0.2, budget=200.0).polish == 0.0  # 40 < 95.2
    assert choose(10, 15.57, 9.52, 0.2, budget=600.0).polish == 0.2  # 120 >= 95.2
    assert choose(10, 15.57, 9.52, 0.2, budget=0.0).polish == 0.2  # no budget: steps


def test_auto_prices_the_gradient_by_the_compiled_programs_flops(spec):
    """Without a given price, auto chooses by the dearer of `ledger.flops_ratio` of the
    compiled forward pass and value-and-gradient (the same on every compile, unlike their
    CPU times) and the charged cost, here the tiny spec's 7-gain forward mode: more than
    one pass, less than one per gain and pass; a stand-in without XLA's flops has none."""
    from nwmr_jax.tuning.ledger import flops_ratio

    s = dataclasses.replace(spec, optimizer="auto").with_overrides(steps=2, gradient_cost=3.0)
    r = T.tune(s, progress=False)
    a = r["auto"]
    batch = r["batch"]
    x0 = jnp.asarray([g.start for g in s.gains])
    args = (x0, batch.values, batch.mask)
    fwd = T.make_value(s, batch).lower(*args).compile()
    ratio = flops_ratio(fwd, r["vg"])
    assert 1.0 < ratio < 1 + 2 * len(s.gains)
    assert a["advantage"] == pytest.approx(len(s.gains) / max(ratio, 3.0), rel=1e-12)
    assert max(ratio, 3.0) == ratio  # here the flops are the dearer
    assert flops_ratio(lambda *a: 0, lambda *a: 0) is None


def test_auto_runs_what_it_chose(spec):
    """auto on Rosenbrock (4 free gains) is exactly the method it chose: at a gradient of 2.5
    forward passes L-BFGS from the start (the same history as name = "lbfgs" while L-BFGS
    runs to the budget), at 6 CMA-ES and the polish on 20 % of the budget (as name =
    "cmaes", polish = 0.2); the stop reason says why."""
    value, vg = stand_ins(rosenbrock)
    common = dict(steps=100000, budget=120.0, tol=0.0, population=6, seed=3)
    cases = {2.5: ("lbfgs", {}), 6.0: ("cmaes", {"polish": 0.2})}
    for cost, (method, extra) in cases.items():
        auto = T.tune(_on(spec, _free(4, 0.0), "auto", **common), progress=False, value=value,
                      vg=vg, gradient_cost=cost, flops=cost)  # fmt: skip
        same = T.tune(_on(spec, _free(4, 0.0), method, **common, **extra), progress=False,
                      value=value, vg=vg, gradient_cost=cost)  # fmt: skip
        a, b = pd.DataFrame(auto["history"]), pd.DataFrame(same["history"])
        pd.testing.assert_frame_equal(a.drop(columns="wall_s"), b.drop(columns="wall_s"))
        assert auto["auto"]["method"] == method and auto["stop_reason"].startswith(
            f"auto chose {method}"
        ), auto["stop_reason"]
        assert auto["cost"]["forward_equivalents"] <= 120.0
    assert list(dict.fromkeys(a.phase)) == ["cmaes", "polish"]


def test_auto_hands_what_lbfgs_leaves_to_cmaes(spec):
    """auto's L-BFGS (a cheap gradient) on Rastrigin in 3 gains stops in a local minimum
    well inside its budget; CMA-ES from its best gains, restarting while the budget lasts,
    gets the rest: the history goes on
    (steps and costs), its first row is L-BFGS's best again, the result is never worse than
    L-BFGS's and here better, within the budget."""
    value, vg = stand_ins(rastrigin)
    s = _on(spec, _boxed(3, -5.12, 5.12, 2.2), "auto", steps=100000, budget=600.0, tol=1e-6,
            window=5, population=8, seed=1)  # fmt: skip
    r = T.tune(s, progress=False, value=value, vg=vg, gradient_cost=1.0, flops=1.0)
    hist = pd.DataFrame(r["history"])
    lb, cm = hist[hist.phase == "lbfgs"], hist[hist.phase == "cmaes"]
    assert len(lb) and len(cm) and (hist.step.to_numpy() == np.arange(len(hist))).all()
    assert r["stop_reason"].startswith("auto chose lbfgs") and "; cmaes: " in r["stop_reason"]
    best_lb = lb[lb.accepted].objective.min()
    assert cm.objective.iloc[0] == pytest.approx(best_lb, rel=1e-12, abs=1e-12)
    assert r["best"]["objective"] <= best_lb and cm.objective.min() < best_lb
    # CMA-ES restarted (IPOP, from L-BFGS's best) while the budget lasted
    phases = r["cost"]["phases"]
    assert r["cost"]["forward_equivalents"] <= 600.0 and {"lbfgs", "cmaes", "cmaes.1"} <= set(
        phases
    )
    assert sum(p["forward_equivalents"] for p in phases.values()) == pytest.approx(
        r["cost"]["forward_equivalents"]
    )
    for col in ("forward_equivalents", "candidates", "gradients", "wall_s"):
        assert (np.diff(hist[col].to_numpy()) >= 0).all(), col


def test_auto_hands_a_stalled_cmaes_the_rest_of_the_budget(spec):
    """auto's CMA-ES alone (a dear gradient: the polish's share pays for fewer than n of
    them) on Rosenbrock with a stall test: when CMA-ES converges with budget left, the
    polish gets the rest; never worse than CMA-ES's best, within the budget."""
    value, vg = stand_ins(rosenbrock)
    s = _on(spec, _free(3, 0.0), "auto", steps=100000, budget=3000.0, tol=1e-2, window=5,
            population=6)  # fmt: skip
    r = T.tune(s, progress=False, value=value, vg=vg, gradient_cost=1500.0, flops=10.0)
    cm, po = _phases(r)
    assert r["auto"]["method"] == "cmaes" and r["auto"]["polish"] == 0.0 and len(po) > 0
    assert r["stop_reason"].split("; ")[1] == "cmaes: converged", r["stop_reason"]
    assert r["best"]["objective"] <= cm.objective.min()
    assert r["cost"]["forward_equivalents"] <= 3000.0


def test_crossover_specs_are_one_problem_at_several_sizes():
    """`bench --crossover`: the many-gain spec with 3, 6, 12 and 24 knots tuned, each a
    subset of the next but 6 (2 and 5 of each gain's 8), the same draws and objective."""
    from nwmr_jax.shipped import shipped_dir
    from nwmr_jax.tuning import bench as tb

    specs = dict(tb.knot_specs(shipped_dir("tunes").parent))
    assert {k: len(s.gains) for k, s in specs.items()} == {
        "schedule_3": 3, "schedule_6": 6, "schedule_12": 12, "schedule_24": 24}  # fmt: skip
    full = specs["schedule_24"]
    for s in specs.values():
        assert set(s.keys) <= set(full.keys) and s.objective == full.objective
        assert s.n_total == full.n_total and s.config == full.config
