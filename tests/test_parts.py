"""The loop's parts: a metric or a sensor model added in one place, and metric groups compiled
only where they are asked for (com_*), float64."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax import config, metrics, sensors
from nwmr_jax.batching import batch_axes, batched_scenario, compile_batch, local_mesh
from nwmr_jax.draws import DrawTable
from nwmr_jax.robot import PLANTS, tracking_error
from nwmr_jax.sim import make_rollout
from nwmr_jax.sweep import run_sweep
from nwmr_jax.sweep_spec import spec_from_table
from nwmr_jax.tuning.objective import rollout_spec
from nwmr_jax.tuning.spec import spec_from_table as tune_spec_from_table

ROOT = Path(__file__).resolve().parents[1]
HORIZON = 0.06  # 60 steps of 1 ms
DRAW = [{"key": "initial.dy", "dist": "uniform", "low": -0.1, "high": 0.1}]


def _sweep_table(scheme: str, **extra) -> dict:
    return {
        "base": "configs/ch4.toml" if scheme == "gismc" else "configs/ch2_fo.toml",
        "schemes": [scheme],
        "n_draws": 4,
        "bootstrap": 0,
        "override": {"sim": {"horizon": HORIZON}, "metrics": {"t_settle": 0.03}},
        "draw": DRAW,
        **extra,
    }


# --- a metric in one place ------------------------------------------------------------------


@pytest.fixture
def lateral():
    """A user's metric: the statistics of the lateral error alone, registered in one call."""

    def sample(ctx):
        s, r = ctx.plant, ctx.ref
        return (tracking_error(s.x, s.y, s.theta, r.x, r.y, r.theta)[1],)

    m = metrics.register(
        metrics.error_metric("lateral", sample, lambda y_e: {"lateral": y_e}, {"lateral": "m"})
    )
    yield m
    metrics.unregister("lateral")


def test_a_metric_registered_in_one_place_appears_in_a_sweep(lateral):
    """Its six statistics are columns of the sweep's draws, equal to those of y_e (the same
    error, accumulated by its own group), with their unit; a tune may minimize its integrals."""
    res = run_sweep(spec_from_table(_sweep_table("kanayama_pi_fo"), "<test>", ROOT), False)
    d = res.draws
    for k in metrics.STATS:
        np.testing.assert_array_equal(d[f"lateral_{k}"], d[f"y_e_{k}"], err_msg=k)
    assert np.all(d["lateral_iae"] > 0)
    assert metrics.unit("lateral_ise") == "m^2 s" and "lateral_max" in metrics.SETTLED
    assert metrics.integral("lateral_rmse") and not metrics.integral("lateral_max")
    assert "lateral" in metrics.signals()


# --- com_* only where asked for -------------------------------------------------------------


@pytest.fixture(scope="module")
def gismc_sweeps():
    """gismc's sweep without and with a com_* metric in [plots]: its config, draws, the
    drawn scenario and XLA's cost analysis of its compiled program."""
    out = {}
    for name, plots in (("default", None), ("com", {"metrics": ["com_rmse", "pos_rmse"]})):
        spec = spec_from_table(
            _sweep_table("gismc", **({"plots": plots} if plots else {})), "<test>", ROOT
        )
        res = run_sweep(spec, False)
        cfg = spec.configs["gismc"]
        vals = {k: jnp.asarray(v) for k, v in DrawTable(spec).values(np.arange(4)).items()}
        p = batched_scenario(cfg.scenario, vals)
        ca = compile_batch(cfg, spec.keys, local_mesh(), p).cost_analysis()
        out[name] = (cfg, res.draws, p, ca[0] if isinstance(ca, list) else ca)
    return out


def test_com_metrics_are_compiled_only_when_a_sweep_asks_for_one(gismc_sweeps):
    """Without a com_* metric the torque scheme's sweep has no com_* columns and a cheaper
    program (XLA's cost analysis); asking for com_rmse brings all six, equal to those of the
    rollout of every metric; the other metrics are the same either way."""
    (cfg0, d0, _, c0), (cfg1, d1, p, c1) = gismc_sweeps["default"], gismc_sweeps["com"]
    assert "com" not in cfg0.spec.metrics and "com" in cfg1.spec.metrics
    assert not [c for c in d0 if c.startswith("com_")]
    com = sorted(c for c in d1 if c.startswith("com_"))
    assert com == sorted(f"com_{k}" for k in metrics.STATS)
    for c in d0:
        np.testing.assert_array_equal(d0[c], d1[c], err_msg=c)
    assert c1["flops"] > 1.02 * c0["flops"] and c1["bytes accessed"] > c0["bytes accessed"]
    every = make_rollout(dataclasses.replace(cfg1.spec, metrics=None))
    axes = batch_axes(cfg1.scenario, ["initial.dy"])
    m = jax.jit(jax.vmap(lambda q: every(q)[0], in_axes=(axes,)))(p)
    for c in com:
        np.testing.assert_allclose(d1[c], np.asarray(m[c]), rtol=1e-12, atol=0, err_msg=c)


@pytest.mark.parametrize(
    "extra",
    [
        {"requirement": [{"metric": "com_max", "max": 0.1}]},
        {"curve": [{"key": "initial.dy", "metrics": ["com_rmse"]}]},
        {"worst": {"metric": "com_max"}},
        {"sensitivity": {"method": "sobol", "n_base": 8, "metrics": ["com_iae"]}},
    ],
    ids=["requirement", "curve", "worst", "sensitivity"],
)
def test_every_table_that_names_a_com_metric_asks_for_it(extra):
    """A com_* metric named by a requirement, a curve, [worst] or [sensitivity] (not by the
    plots) is compiled: each table reads the metric from the sweep's draws."""
    plain = spec_from_table(_sweep_table("gismc"), "<s>", ROOT)
    spec = spec_from_table(_sweep_table("gismc", **extra), "<s>", ROOT)
    assert "com" not in plain.configs["gismc"].spec.metrics
    assert "com" in spec.configs["gismc"].spec.metrics


def test_a_tune_compiles_com_only_when_its_objective_needs_it():
    """The objective's rollout has com_* only where the objective names one; the tune spec's
    config is the config file's run (every metric: tuned.toml loads as it)."""
    base = {"base": "configs/ch4.toml", "gain": [{"key": "gains.gismc.kappa2"}]}
    plain = tune_spec_from_table({**base, "objective": {"pos_ise": 1.0}}, "<t>", ROOT)
    com = tune_spec_from_table({**base, "objective": {"com_ise": 1.0}}, "<t>", ROOT)
    assert plain.config.spec.metrics is None
    names = {
        s: set(jax.eval_shape(make_rollout(rollout_spec(t)), t.config.scenario)[0])
        for s, t in (("plain", plain), ("com", com))
    }
    assert "pos_ise" in names["plain"] and "com_ise" not in names["plain"]
    assert "com_ise" in names["com"] and names["plain"] < names["com"]


def test_runs_and_rollouts_keep_every_metric():
    cfg = config.load(ROOT / "configs/ch4.toml")
    assert cfg.spec.metrics is None
    names = jax.eval_shape(make_rollout(cfg.spec), cfg.scenario)[0]
    assert "com_rmse" in names and "pos_rmse" in names
    kept = [m.name for m in metrics.selected(metrics.Setup(PLANTS["velocity"]))]
    assert "com" not in kept and "tracking" in kept


# --- a sensor model in one place ------------------------------------------------------------


@pytest.fixture
def heading_steps():
    """A user's sensor part: the heading read in steps of `theta_step` (a leaf of [sensors],
    0: off), after the registered parts; one registration."""

    @dataclasses.dataclass(frozen=True)
    class QuantParams:
        theta_step: float = dataclasses.field(
            default=0.0, metadata={"doc": "heading quantisation step", "ge": 0, "unit": "rad"}
        )

    def step(spec, p, state, sc, y):
        q = jnp.where(p.theta_step > 0, p.theta_step, 1.0)
        th = jnp.where(p.theta_step > 0, jnp.round(y.theta / q) * q, y.theta)
        return state, y._replace(theta=th)

    part = sensors.register(
        sensors.Sensor(
            "heading_steps",
            ("theta_step",),
            lambda spec, p, sc, y: step(spec, p, (), sc, y),
            step,
            params=QuantParams,
        )
    )
    yield part
    sensors.unregister("heading_steps")


def test_a_sensor_part_added_in_one_place(heading_steps):
    """Its key is a [sensors] key with its doc; a config with it nonzero compiles it in, and
    the recorded measured heading is the true heading rounded to the step (NumPy); a drawn
    key switches it on; without it the part is not compiled."""
    assert "| `sensors.theta_step` |" in config.key_reference()
    table = {
        "scheme": "kanayama_pi_fo",
        "sim": {"horizon": HORIZON},
        "metrics": {"t_settle": 0.03},
        "initial": {"dtheta": 0.3},
        "sensors": {"theta_step": 0.05},
    }
    cfg = config.from_table(table, "<test>")
    assert cfg.spec.sensors.parts == ("heading_steps",)
    _, sig = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
    theta = np.asarray(sig["theta"])
    np.testing.assert_allclose(
        np.asarray(sig["theta_meas"]), np.round(theta / 0.05) * 0.05, rtol=0, atol=1e-12
    )
    assert np.abs(np.asarray(sig["theta_meas"]) - theta).max() > 1e-3
    off = config.from_table({**table, "sensors": {}}, "<test>")
    assert not off.spec.sensors.on
    assert off.spec.sensors.with_keys(["sensors.theta_step"]).parts == ("heading_steps",)


# --- the scheme's signature -----------------------------------------------------------------


def test_a_scheme_with_the_old_positional_signature_is_refused_on_registration():
    from nwmr_jax.schemes import SCHEMES, get_scheme, register

    def step(gains, model, limits, cstate, meas, ref, t, dt):
        return cstate

    old = get_scheme("kanayama")._replace(name="old_style", step=step)
    with pytest.raises(ValueError, match=r"'old_style': step must take \(gains, cstate, ctx\)"):
        register(old)
    assert "old_style" not in SCHEMES
