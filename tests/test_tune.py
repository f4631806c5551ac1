"""Gain tuning (`nwmr tune`): gradients through the closed loop, the parametrization, the
optimizer loop, outputs and bad specs.

One tiny robust spec (3 draws of a 1 s figure-eight run at dt = 5 ms, float64) is shared by
the module; its jitted value_and_grad is compiled once (module fixture) and reused by the
gradient checks and the re-evaluation of a tuning run's output.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from nwmr_jax import config
from nwmr_jax import tuning as T
from nwmr_jax.cli import main
from nwmr_jax.params import in_range
from nwmr_jax.tuning.heldout import heldout_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "configs" / "figure8_faults.toml").as_posix()
KEYS = [
    "gains.kinematic.k_x",
    "gains.kinematic.k_y",
    "gains.kinematic.k_theta",
    "gains.inner.kp_v",
    "gains.inner.ki_v",
    "gains.inner.kp_w",
    "gains.inner.ki_w",
]
HEAD = f'base = "{BASE}"\nscheme = "kanayama_pi"\n'
OVERRIDE = """
[override]
sim = { dt = 0.005, horizon = 1.0, record_every = 1 }
metrics = { t_settle = 0.5 }
disturbances = [{ t_on = 0.2, t_off = 0.8, v_amp = 3.0, v_freq = 1.0, w_amp = 2.0 }]
"""
GAINS = "".join(f'[[gain]]\nkey = "{k}"\n' for k in KEYS)
OBJECTIVE = "[objective]\npos_ise = 1.0\ntheta_e_iae = 0.1\nx_e_rmse = 0.5\neffort = 1e-5\n"
OPTIMIZER = '[optimizer]\nname = "adam"\nlearning_rate = 0.1\nsteps = 4\nclip = 1.0\n'
DRAWS = """
[[draw]]
key = "faults.0.t_on"
dist = "uniform"
low = 0.2
high = 0.6

[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.3
high = 0.3
"""
SPEC = (
    HEAD
    + "n_draws = 3\nseed = 5\nheldout_draws = 16\n"
    + OVERRIDE
    + GAINS
    + OBJECTIVE
    + OPTIMIZER
    + DRAWS
)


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


@pytest.fixture(scope="module")
def compiled(spec):
    """(vg, batch, x0): the batched objective's value_and_grad, compiled once."""
    batch = T.make_batch(spec)
    vg = T.make_value_and_grad(spec, batch)
    x0 = jnp.asarray([g.start for g in spec.gains], jnp.float64)
    return vg, batch, x0


# --- gradients through the whole closed loop -----------------------------------------------


def test_gradient_matches_central_differences(spec, compiled):
    """dJ/dx_i by reverse mode vs (J(x + h e_i) - J(x - h e_i)) / 2h, h = 1e-6 |x_i|.

    J is the mean over 3 draws of pos_ise + 0.1 theta_e_iae + 0.5 x_e_rmse + 1e-5 effort of
    200 closed-loop steps (RK4, faults, disturbance, saturation). Central differences have a
    truncation error O(h^2) and a rounding error ~ eps |J| / h, so in float64 the difference
    to the exact derivative is below 1e-8 relative; we allow 1e-6 relative to |dJ/dx_i| plus
    1e-9 |J| / |x_i|. Every gain's derivative is checked to be clearly non-zero, so the test
    cannot pass on zeros.
    """
    vg, batch, x0 = compiled
    (j0, (terms, n_div)), g = vg(x0, batch.values, batch.mask)
    assert int(n_div) == 0 and np.isfinite(float(j0))
    g = np.asarray(g)
    for i, key in enumerate(spec.keys):
        h = 1e-6 * abs(float(x0[i]))
        e = jnp.zeros_like(x0).at[i].set(h)
        jp = float(vg(x0 + e, batch.values, batch.mask)[0][0])
        jm = float(vg(x0 - e, batch.values, batch.mask)[0][0])
        fd = (jp - jm) / (2 * h)
        tol = 1e-6 * abs(g[i]) + 1e-9 * abs(float(j0)) / abs(float(x0[i]))
        assert abs(g[i] - fd) <= tol, (key, g[i], fd)
        assert abs(g[i]) > 100 * tol, (key, g[i])


def test_objective_is_the_weighted_mean_of_rollout_metrics(spec, compiled):
    """J from the batched objective equals the weighted mean of per-draw rollouts run one by
    one (no vmap, no masks) with the same drawn values (draws.DrawTable)."""
    from nwmr_jax.batching import batched_scenario
    from nwmr_jax.draws import DrawTable
    from nwmr_jax.sim import make_rollout

    vg, batch, x0 = compiled
    (j0, (terms, _)), _ = vg(x0, batch.values, batch.mask)
    vals = DrawTable(spec.sweep).values(np.arange(spec.n_total))
    rollout = jax.jit(make_rollout(spec.config.spec))
    per_draw = []
    for d in range(spec.n_total):
        p = batched_scenario(spec.config.scenario, {k: v[d] for k, v in vals.items()})
        per_draw.append(rollout(p)[0])
    expect = sum(w * np.mean([float(m[k]) for m in per_draw]) for k, w in spec.objective.items())
    assert float(j0) == pytest.approx(expect, rel=1e-12)
    for k in spec.objective:
        assert float(terms[k]) == pytest.approx(np.mean([float(m[k]) for m in per_draw]), rel=1e-12)


def test_chain_rule_through_the_parametrization(spec, compiled):
    """The update's z-gradient (dJ/dx * dx/dz) equals central differences of J(T(z))."""
    import optax

    vg, batch, x0 = compiled
    tr = T.make_transform(spec.gains, jnp.float64)
    z0 = jnp.asarray(tr.inverse(np.asarray(x0)))
    state = T.init_state(optax.sgd(0.0), z0)
    (value, _), gx = vg(tr.forward(z0), batch.values, batch.mask)
    _, gz, ok = T.make_update(optax.sgd(0.0), tr)(state, value, gx)
    assert bool(ok)
    for i in (0, 3):  # one Kanayama and one PI gain (both log-parametrized)
        h = 1e-6
        e = jnp.zeros_like(z0).at[i].set(h)
        jp = float(vg(tr.forward(z0 + e), batch.values, batch.mask)[0][0])
        jm = float(vg(tr.forward(z0 - e), batch.values, batch.mask)[0][0])
        assert float(gz[i]) == pytest.approx((jp - jm) / (2 * h), rel=1e-5)


# --- the parametrization -------------------------------------------------------------------

BOXES = {  # (lo, hi, lo_open, hi_open) -> kind
    "gt0": ((0.0, math.inf, True, True), "log"),
    "ge2": ((2.0, math.inf, False, True), "log"),
    "closed01": ((0.0, 1.0, False, False), "sigmoid"),
    "halfopen": ((0.5, 3.0, True, False), "sigmoid"),
    "upper": ((-math.inf, 5.0, True, True), "log_upper"),
    "free": ((-math.inf, math.inf, True, True), "identity"),
}


def _gains():
    return tuple(T.Gain(n, *box, start=0.0) for n, (box, _) in BOXES.items())


def _meta(g: T.Gain) -> dict:
    fin = math.isfinite
    return {
        "gt": g.lo if fin(g.lo) and g.lo_open else None,
        "ge": g.lo if fin(g.lo) and not g.lo_open else None,
        "lt": g.hi if fin(g.hi) and g.hi_open else None,
        "le": g.hi if fin(g.hi) and not g.hi_open else None,
    }


def test_parametrization_kinds_and_formulas():
    """Each kind against its formula written in NumPy (log: lo + e^z, sigmoid:
    lo + (hi - lo) / (1 + e^-z), upper: hi - e^z, identity: z)."""
    gains = _gains()
    tr = T.make_transform(gains, np.float64)
    assert tr.kind == tuple(kind for _, kind in BOXES.values())
    z = np.array([0.3, -1.2, 0.7, -2.0, 1.1, -4.5])
    x = np.asarray(tr.forward(jnp.asarray(z)))
    expect = [
        np.exp(z[0]),
        2.0 + np.exp(z[1]),
        1.0 / (1.0 + np.exp(-z[2])),
        0.5 + 2.5 / (1.0 + np.exp(-z[3])),
        5.0 - np.exp(z[4]),
        z[5],
    ]
    np.testing.assert_allclose(x, expect, rtol=1e-14)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_parametrization_round_trips_inside(dtype):
    """x -> z -> x, also within 1e-6 of a bound.

    z is rounded to `dtype` (error eps |z|), which moves x by |dx/dz| eps |z| <= d eps |z|,
    d the distance of x to its nearest finite bound (d = |x| for the identity), and the
    forward map rounds once more (eps (|x| + |b|)): we allow 8 eps (d max(1, |z|) + |x| + |b|),
    eps = 2.2e-16 in float64, 1.2e-7 in float32, so a value 1e-6 from its bound keeps its
    distance to the bound to 1e-9 relative in float64.
    """
    gains = _gains()
    tr = T.make_transform(gains, dtype)
    eps = float(np.finfo(dtype).eps)
    inside = {
        "gt0": [1e-6, 0.1, 1.0, 118.0, 1e6],
        "ge2": [2.0 + 1e-6, 2.5, 1e4],
        "closed01": [1e-6, 0.25, 0.5, 1 - 1e-6],
        "halfopen": [0.5 + 2.5e-6, 1.0, 3.0 - 2.5e-6],
        "upper": [-1e4, 0.0, 5.0 - 1e-6],
        "free": [-1e3, 0.0, 7.25],
    }
    for j in range(max(len(v) for v in inside.values())):
        x = np.array([v[min(j, len(v) - 1)] for v in inside.values()])
        z = tr.inverse(x)
        back = np.asarray(tr.forward(jnp.asarray(z, dtype)), np.float64)
        for g, xi, zi, bi in zip(gains, x, z, back, strict=True):
            ends = [b for b in (g.lo, g.hi) if math.isfinite(b)]
            b = min(ends, key=lambda e: abs(xi - e)) if ends else 0.0
            d = abs(xi - b) if ends else abs(xi)
            tol = 8 * eps * (d * max(1.0, abs(zi)) + abs(xi) + abs(b))
            assert abs(bi - xi) <= tol, (g.key, xi, bi, tol)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_parametrization_stays_in_range_at_the_bounds(dtype):
    """Any z, however large, gives a finite value inside the range: open ends are never
    reached (not even in float32, where a subnormal would be flushed to the bound)."""
    gains = _gains()
    tr = T.make_transform(gains, dtype)
    for zv in (-1e4, -800.0, -120.0, -40.0, 0.0, 40.0, 120.0, 800.0, 1e4):
        x = np.asarray(tr.forward(jnp.full(len(gains), zv, dtype)))
        assert np.all(np.isfinite(x)), (zv, x)
        for g, xi in zip(gains, x, strict=True):
            assert in_range(float(xi), _meta(g)), (g.key, zv, xi)
    # the closed ends are reached exactly, the open ones approached from inside
    lo = np.asarray(tr.forward(jnp.full(len(gains), -1e4, dtype)))
    assert lo[2] == 0.0 and lo[0] > 0.0 and lo[3] > 0.5 and lo[1] == 2.0
    hi = np.asarray(tr.forward(jnp.full(len(gains), 1e4, dtype)))
    assert hi[2] == 1.0 and hi[3] == 3.0 and hi[4] < 5.0


def test_spec_gains_parametrization(spec):
    """k_* (gt = 0) and the PI gains (ge = 0) are log-parametrized; a narrowed box or a
    two-sided key (compensate in [0, 1]) is a scaled sigmoid."""
    assert all(g.kind == "log" for g in spec.gains)
    s = T.spec_from_table(
        _table(
            'scheme = "kanayama_pi_ifo"\n',
            gains='[[gain]]\nkey = "gains.compensate"\nlow = 0.5\n'
            '[[gain]]\nkey = "gains.kinematic.k_x"\nhigh = 20.0\n',
            rest="[override.gains]\ncompensate = 0.8\n",
        ),
        "t.toml",
    )
    assert [g.kind for g in s.gains] == ["sigmoid", "sigmoid"]
    assert [g.box() for g in s.gains] == ["[0.5, 1]", "(0, 20]"]


# --- the optimizer step and the loop -------------------------------------------------------


def _update(n=2, lr=0.1):
    import optax

    gains = tuple(T.Gain(f"g{i}", 0.0, math.inf, True, True, 1.0) for i in range(n))
    tx = optax.adam(lr)
    return tx, T.make_update(tx, T.make_transform(gains, np.float64))


def test_nan_gradient_leaves_the_gains_unchanged():
    """A NaN gradient (or NaN objective) is rejected: the accepted point and the optimizer
    state stay bitwise the same; from the start the trial point stays put, after a good
    step it moves halfway back to the accepted point."""
    tx, update = _update()
    s0 = T.init_state(tx, jnp.asarray([0.0, 1.0]))
    nan = jnp.asarray([jnp.nan, 1.0])
    s1, _, ok = update(s0, jnp.asarray(1.0), nan)
    assert not bool(ok)
    np.testing.assert_array_equal(s1.z, s0.z)
    np.testing.assert_array_equal(s1.z_good, s0.z_good)
    for a, b in zip(jax.tree.leaves(s1.opt), jax.tree.leaves(s0.opt), strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(s1.fails) == 1

    s2, _, ok = update(s0, jnp.asarray(1.0), jnp.asarray([0.5, -0.5]))  # a good step
    assert bool(ok) and not np.array_equal(s2.z, s0.z)
    # adam's first step: lr g / (|g| + eps), eps = 1e-8
    np.testing.assert_allclose(s2.z, [-0.1, 1.1], rtol=1e-7)
    s3, _, ok = update(s2, jnp.asarray(jnp.nan), jnp.asarray([0.5, -0.5]))
    assert not bool(ok)
    np.testing.assert_array_equal(s3.z_good, s2.z_good)
    np.testing.assert_allclose(s3.z, 0.5 * (s2.z + s2.z_good), rtol=1e-15)
    for a, b in zip(jax.tree.leaves(s3.opt), jax.tree.leaves(s2.opt), strict=True):
        np.testing.assert_array_equal(a, b)


def test_loop_backtracks_past_a_diverging_region(spec):
    """The loop on a stand-in objective (x - 5)^2 that is NaN for x > 3 (a draw that
    diverges): steps into x > 3 are rejected and reported, no rejected point becomes the
    tuned gain, and the loop keeps going from the accepted gains to approach 3."""
    one = spec.with_overrides(steps=60, learning_rate=0.2, clip=0.0)
    one = dataclasses.replace(one, gains=one.gains[:1], objective={"pos_ise": 1.0})

    def fake_vg(x, values, mask):
        j = jnp.sum((x - 5.0) ** 2)
        j = jnp.where(x[0] > 3.0, jnp.nan, j)
        return (j, ({"pos_ise": j}, jnp.int32(0))), 2.0 * (x - 5.0)

    r = T.tune(one, progress=False, vg=fake_vg)
    hist = pd.DataFrame(r["history"])
    x = hist["gains.kinematic.k_x"]
    assert r["rejected"] and not hist.accepted[x > 3.0].any() and hist.accepted[x <= 3.0].all()
    assert 2.9 < r["best"]["gains.kinematic.k_x"] <= 3.0
    assert r["best"]["objective"] == pytest.approx((r["best"]["gains.kinematic.k_x"] - 5) ** 2)


def test_loop_stops_after_max_retries(spec):
    """With every trial point beyond the start non-finite, the loop stops after
    max_retries + 1 consecutive rejections."""
    one = spec.with_overrides(steps=50, max_retries=3)

    def fake_vg(x, values, mask):
        j = jnp.where(x[0] > 2.0, jnp.nan, jnp.sum(-x))
        return (j, ({k: j for k in spec.objective}, jnp.int32(1))), -jnp.ones_like(x)

    r = T.tune(one, progress=False, vg=fake_vg)
    assert len(r["history"]) == 1 + 4 and r["stopped_early"] and r["rejected"] == [1, 2, 3, 4]
    assert r["best"]["step"] == 0


# --- a short tuning run end to end ---------------------------------------------------------


def test_tune_cli_lowers_the_objective_and_writes_loadable_outputs(
    tmp_path, spec, compiled, capsys
):
    path = tmp_path / "tiny.toml"
    path.write_text(SPEC)
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out), "--x64", "--no-progress"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    hist = pd.read_csv(out / "history.csv")
    # the cost: 5 gradients at the cost measured on this run, counted in every row and the
    # manifest, and printed
    cost = man["cost"]
    assert (
        cost["gradients"] == 5 and cost["candidates"] == 0 and cost["gradient_cost_x_forward"] >= 1
    )
    assert hist.forward_equivalents.iloc[-1] == pytest.approx(cost["forward_equivalents"])
    assert cost["forward_equivalents"] == pytest.approx(5 * cost["gradient_cost_x_forward"])
    printed = capsys.readouterr().out
    assert f"spent {cost['forward_equivalents']:.0f} forward-equivalents (adam " in printed
    assert "0 rejected (non-finite) candidate(s)" in printed
    assert list(hist.columns[: 2 + len(KEYS) + 1]) == ["step", "objective", *KEYS, "grad_norm"]
    assert len(hist) == 5 and hist.accepted.all()
    assert man["stop_reason"] == "steps" and man["gradient_mode"] == "forward"
    assert man["auto"] is None  # adam, named: nothing chosen
    assert man["final_objective"] < 0.97 * man["initial_objective"]
    assert man["final_objective"] == hist.objective.min()
    assert {"history.png", "compare.png", "report.html"} <= {p.name for p in out.iterdir()}
    assert man["versions"]["jax"] == jax.__version__ and man["wall_s"] > 0

    vg, batch, x0 = compiled
    start = T.evaluate(spec, vg=vg, batch=batch)
    assert start["objective"] == pytest.approx(man["initial_objective"], rel=1e-12)
    tuned = config.load(out / "tuned.toml")
    assert tuned.spec == spec.config.spec
    again = T.evaluate(spec, tuned, vg=vg, batch=batch)
    assert again["objective"] == pytest.approx(man["final_objective"], rel=1e-12)
    best = hist.loc[hist.objective.idxmin()]
    for g in man["gains"]:
        value = T.leaf_value(tuned.scenario, g["key"])
        assert value == g["final"] == pytest.approx(best[g["key"]], rel=1e-15)
        assert value != g["initial"]

    # the held-out check: 16 fresh draws (seed 6, not the training seed 5) at the tune horizon
    # (1 s) and the base config's (45 s), recomputed here through the tune objective
    held = pd.read_csv(out / "heldout.csv")
    assert set(held.horizon) == {"tune", "base"} and set(held.horizon_s) == {1.0, 45.0}
    assert set(held.quantity) == {"objective", *spec.objective} and (held.n_draws == 16).all()
    assert man["heldout"]["seed"] == 6 and len(man["heldout"]["rows"]) == len(held)
    h_spec = dataclasses.replace(spec, sweep=heldout_sweep(spec))
    h_batch = T.make_batch(h_spec)
    h_vg = T.make_value_and_grad(h_spec, h_batch)
    obj = held[(held.horizon == "tune") & (held.quantity == "objective")].iloc[0]
    for gains, col in ((None, "start_mean"), (tuned, "tuned_mean")):
        ref = T.evaluate(h_spec, gains, vg=h_vg, batch=h_batch)
        assert obj[col] == pytest.approx(ref["objective"], rel=1e-10)
    assert obj.mean_diff == pytest.approx(obj.tuned_mean - obj.start_mean, rel=1e-9)
    assert obj.mean_diff_ci_low <= obj.mean_diff <= obj.mean_diff_ci_high
    assert 0 <= obj.win_rate <= 1
    train = T.make_batch(spec).values["initial.dy"]
    assert not set(np.asarray(train)) & set(np.asarray(h_batch.values["initial.dy"]))


def test_toml_writer_round_trips_every_shipped_config():
    """dumps_toml(table) reads back (tomllib) as the same table, for every config and spec."""
    import tomllib

    files = [*(ROOT / "configs").glob("*.toml"), *(ROOT / "sweeps").glob("*.toml")]
    files += [*(ROOT / "tunes").glob("*.toml")]
    assert len(files) >= 5
    for f in files:
        table = config.read_toml(f)
        assert tomllib.loads(T.dumps_toml(table)) == table, f
    odd = {"a b": 1, "x": {"y": [1.5, -math.inf], "z": {"w": 'q"uote'}}, "t": [{"k": True}]}
    assert tomllib.loads(T.dumps_toml(odd)) == odd


def test_every_shipped_tune_spec_loads_and_is_in_the_race():
    """tunes/*.toml: each loads (the many-gain one through its plugin), and `nwmr bench
    --tune` races every one of them."""
    from nwmr_jax.tuning.bench import RACE_SPECS

    names = sorted(p.stem for p in (ROOT / "tunes").glob("*.toml"))
    assert names == sorted(RACE_SPECS)
    gains = {n: len(T.load_spec(ROOT / "tunes" / f"{n}.toml").gains) for n in names}
    assert gains == {"b_smc": 6, "fuzzy_ifo_smc_eso": 10, "gismc": 4, "kanayama_pi": 7,
                     "kanayama_pi_schedule": 24, "mfc_ipid": 6, "offset_pid": 8}  # fmt: skip


def test_shipped_spec_is_valid():
    s = T.load_spec(ROOT / "tunes" / "kanayama_pi.toml")
    assert s.config.spec.scheme == "kanayama_pi" and set(s.keys) == set(KEYS)
    assert s.n_total == 8 and all(T.differentiable(m) for m in s.objective)
    g = T.load_spec(ROOT / "tunes" / "gismc.toml")
    assert g.config.spec.scheme == "gismc" and g.n_total == 4
    assert "gains.ppc.c" in g.keys and all(T.differentiable(m) for m in g.objective)


# --- bad specs -----------------------------------------------------------------------------


def _table(head: str = "", gains: str = GAINS, objective: str = OBJECTIVE, rest: str = ""):
    import tomllib

    return tomllib.loads(f'base = "{BASE}"\n{head}{OVERRIDE}{gains}{objective}{rest}')


BAD = {
    "unknown key path": (
        dict(gains='[[gain]]\nkey = "gains.kinematic.k_xx"\n'),
        "gain.0.key = 'gains.kinematic.k_xx': unknown key (did you mean 'k_x'?) in gains.kinematic",
    ),
    "a group, not a leaf": (
        dict(gains='[[gain]]\nkey = "gains.inner"\n'),
        "gain.0.key = 'gains.inner': is a group of keys, not a number",
    ),
    "not a gain": (
        dict(gains='[[gain]]\nkey = "initial.dx"\n'),
        "gain.0.key = 'initial.dx': not a gain; only the scheme's gains",
    ),
    "non-differentiable metric": (
        dict(objective="[objective]\npos_max = 1.0\n"),
        "objective.pos_max: not a differentiable metric (a maximum has a gradient at one "
        "sample only); allowed: x_e_mse",
    ),
    "delay metric": (
        dict(
            head='scheme = "kanayama_pi_ifo"\n',
            gains='[[gain]]\nkey = "gains.kinematic.k_x"\n',
            objective="[objective]\ndv_delay = 1.0\n",
        ),
        "objective.dv_delay: not a differentiable metric (a detection delay is piecewise "
        "constant in the gains)",
    ),
    "unknown metric": (
        dict(objective="[objective]\npos_iso = 1.0\n"),
        "objective.pos_iso: unknown metric (did you mean 'pos_ise'?) for scheme 'kanayama_pi'",
    ),
    "negative weight": (
        dict(objective="[objective]\npos_ise = -1.0\n"),
        "objective.pos_ise = -1.0: a weight must be a number; allowed: > 0",
    ),
    "negative learning rate": (
        dict(rest='[optimizer]\nname = "adam"\nlearning_rate = -0.1\n'),
        "optimizer.learning_rate = -0.1: out of range; allowed: (0, 10]",
    ),
    "unknown optimizer": (
        dict(rest='[optimizer]\nname = "adan"\n'),
        "optimizer.name = 'adan': unknown optimizer (did you mean 'adam'?); allowed: auto, adam",
    ),
    "unknown top-level key": (
        dict(rest="[objectiv]\npos_ise = 1.0\n"),
        "objectiv: unknown key (did you mean 'objective'?)",
    ),
    "start on its bound": (
        dict(head="[override.gains.inner]\nki_v = 0.0\n"),
        "gain.4: gains.inner.ki_v = 0.0 (its start, from the base config and override) lies on "
        "the tuning range [0, inf)",
    ),
    "box outside the range": (
        dict(gains='[[gain]]\nkey = "gains.kinematic.k_x"\nlow = -1.0\n'),
        "gain.0.low = -1.0: must be a finite number in the allowed range of "
        "gains.kinematic.k_x, > 0",
    ),
    "tuned and drawn": (
        dict(
            gains='[[gain]]\nkey = "gains.kinematic.k_x"\n',
            rest='[[draw]]\nkey = "gains.kinematic.k_x"\ndist = "uniform"\nlow = 1.0\nhigh = 3.0\n',
        ),
        "gain.0.key = 'gains.kinematic.k_x': is also drawn ([[draw]])",
    ),
    "no gains": (dict(gains=""), "gain: no gains to tune"),
    "unknown gradient mode": (
        dict(rest='[optimizer]\ngradient = "backward"\n'),
        "optimizer.gradient = 'backward': unknown gradient mode; allowed: auto, forward, reverse",
    ),
    "population without cmaes": (
        dict(rest='[optimizer]\nname = "adam"\npopulation = 8\n'),
        "optimizer.population: only for name = 'cmaes' or 'auto' (name is 'adam')",
    ),
    "population of one": (
        dict(rest='[optimizer]\nname = "cmaes"\npopulation = 1\n'),
        "optimizer.population = 1: out of range; allowed: 0 (default) or >= 2",
    ),
    "polish in steps (the first round's meaning)": (
        dict(rest='[optimizer]\nname = "cmaes"\npolish = 20\n'),
        "optimizer.polish = 20: out of range; allowed: [0, 0.9]",
    ),
    "restarts without cmaes": (
        dict(rest='[optimizer]\nname = "lbfgs"\nrestarts = 2\n'),
        "optimizer.restarts: only for name = 'cmaes' or 'auto' (name is 'lbfgs')",
    ),
    "learning rate for cmaes": (
        dict(rest='[optimizer]\nname = "cmaes"\nlearning_rate = 0.1\n'),
        "optimizer.learning_rate: only for name = 'adam' or 'sgd' or 'rmsprop' (name is 'cmaes')",
    ),
    "negative budget": (
        dict(rest="[optimizer]\nbudget = -5\n"),
        "optimizer.budget = -5: out of range; allowed: [0, 1e+09]",
    ),
    "search seed not an integer": (
        dict(rest="[optimizer]\nseed = 1.5\n"),
        "optimizer.seed = 1.5: must be an integer; allowed: [0, 2.14748e+09]",
    ),
    "tol of one": (
        dict(rest="[optimizer]\ntol = 1.0\n"),
        "optimizer.tol = 1.0: out of range; allowed: [0, 1)",
    ),
    "held-out seed equals the seed": (
        dict(
            head="seed = 4\nheldout_seed = 4\n",
            rest='[[draw]]\nkey = "initial.dy"\ndist = "uniform"\nlow = -0.1\nhigh = 0.1\n',
        ),
        "heldout_seed = 4: equals seed; the held-out draws need another seed",
    ),
}


def _write_bad(tmp_path: Path, kw: dict) -> Path:
    head = kw.get("head", "")
    text = (
        f'base = "{BASE}"\n{head if not head.startswith("[") else ""}'
        f"{OVERRIDE}{head if head.startswith('[') else ''}"
        f"{kw.get('gains', GAINS)}{kw.get('objective', OBJECTIVE)}{kw.get('rest', '')}"
    )
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", list(BAD))
def test_bad_spec_one_line_exit_2_writes_nothing(name, tmp_path, capsys):
    kw, expected = BAD[name]
    path = _write_bad(tmp_path, kw)
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"error: {path}: ")
    assert expected in err, err
    assert not out.exists()


def test_not_toml_writes_nothing(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("base = [unclosed\n")
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: not valid TOML" in err and not out.exists()
