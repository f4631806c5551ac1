"""The public API (issue 9, items 1-2): scenarios in code against the TOML path, leaves by
key, simulate against the jitted rollout, batch against one run per draw, gradients against
finite differences, the registry (overwrite, validation, no stale compiled programs) and
plugins from files, modules and entry points. float64 (conftest); exact equality where the
same program runs, else the tolerance is stated."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import subprocess
import sys
import textwrap
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nwmr_jax as nw
from nwmr_jax import api, cli, config, plugins
from nwmr_jax.schemes import CHECKS, SCHEMES
from nwmr_jax.sim import make_rollout

HORIZON = 6.0  # > metrics.t_settle = 5 s, the default


@pytest.fixture
def clean_registry():
    """Schemes and plugins a test adds are removed after it."""
    before = dict(SCHEMES)
    loaded = dict(plugins._LOADED)
    yield
    for name in [n for n in SCHEMES if before.get(n) is not SCHEMES[n]]:
        nw.unregister(name)
    SCHEMES.update(before)
    plugins._LOADED.clear()
    plugins._LOADED.update(loaded)


def _feedforward_scheme(name="feedforward"):
    """A user scheme: the reference velocities, no feedback (so errors stay)."""

    def init(gains, ctx):
        return ()

    def step(gains, cstate, ctx):
        v, w = ctx.limits.clip(ctx.ref.v, ctx.ref.w)
        return cstate, nw.Command(v, w, v, w), {}

    gains = nw.get_scheme("kanayama").gains
    return nw.Scheme(name, "kinematic", gains, init, step, "reference velocities only")


# --- the package ----------------------------------------------------------------------------


def test_import_loads_no_jax_and_every_public_name_resolves():
    code = "import nwmr_jax, sys; print('jax' in sys.modules, 'matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
    for name in nw.__all__:
        assert getattr(nw, name) is not None, name
    # the export list is written once (the TYPE_CHECKING imports); __all__ is its names
    assert sorted(nw.__all__) == sorted(nw._EXPORTS)
    from nwmr_jax import tuning as T

    assert nw.tune is T.tune and callable(nw.tune) and hasattr(T, "load_spec")
    assert type(nw) is type(T)  # plain modules: nothing swaps a module's class
    assert callable(nw.batch) and nw.batch is nw.api.batch


# --- scenarios: the same as the TOML path ---------------------------------------------------


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_scenario_defaults_are_the_config_files(name):
    """scenario(name) is what a config file with only `scheme = name` gives (default gains
    and the plant's default model)."""
    assert nw.scenario(name) == config.from_table({"scheme": name}).scenario
    assert nw.scenario(name).gains == nw.get_scheme(name).gains()


def test_scenario_overrides_dotted_nested_and_keywords_equal_toml():
    text = """
    scheme = "kanayama_pi_fo"
    [gains.kinematic]
    k_x = 3.0
    [initial]
    dy = 0.25
    [[faults]]
    t_on = 2.0
    w_a = 0.3
    """
    want = config.from_table(tomllib.loads(textwrap.dedent(text))).scenario
    dotted = nw.scenario(
        "kanayama_pi_fo",
        {"gains.kinematic.k_x": 3.0, "initial.dy": np.float32(0.25)},
        faults=[{"t_on": 2, "w_a": 0.3}],
    )
    nested = nw.scenario(
        "kanayama_pi_fo",
        {"gains": {"kinematic": {"k_x": 3.0}}},
        initial={"dy": 0.25},
        faults=[{"t_on": 2.0, "w_a": 0.3}],
    )
    assert dotted == want and nested == want


@pytest.mark.parametrize(
    "key, value, toml",
    [
        ("gains.kinematic.k_x", -1.0, "[gains.kinematic]\nk_x = -1.0"),
        ("gains.kinematic.k_x", "fast", '[gains.kinematic]\nk_x = "fast"'),
        ("gains.kinematic.kx", 1.0, "[gains.kinematic]\nkx = 1.0"),
        ("initial.dz", 1.0, "[initial]\ndz = 1.0"),
        ("faults", [{"t_on": 3.0, "t_off": 2.0}], "[[faults]]\nt_on = 3.0\nt_off = 2.0"),
    ],
)
def test_scenario_errors_are_the_config_files(key, value, toml):
    with pytest.raises(nw.ConfigError) as ours:
        nw.scenario("kanayama_pi", {key: value})
    with pytest.raises(nw.ConfigError) as file_:
        config.from_table(tomllib.loads(f'scheme = "kanayama_pi"\n{toml}'), "f.toml")
    assert str(ours.value).startswith("scenario(): ")
    assert str(ours.value).removeprefix("scenario(): ") == str(file_.value).removeprefix("f.toml: ")
    assert "\n" not in str(ours.value)


def test_scenario_rejects_run_structure_and_unknown_schemes():
    with pytest.raises(nw.ConfigError, match=r"scenario\(\): sim: is the run's structure"):
        nw.scenario("kanayama", {"sim.dt": 0.01})
    with pytest.raises(nw.ConfigError, match="did you mean 'kanayama_pi'"):
        nw.scenario("kanayama_p")
    with pytest.raises(nw.ConfigError, match="model.d = 0.0"):  # the scheme's CHECKS
        nw.scenario("gismc", {"model.d": 0.0})


# --- leaves ---------------------------------------------------------------------------------


def test_get_and_with_leaf():
    p = nw.scenario("kanayama_pi_fo", faults=[{"t_on": 2.0, "w_a": 0.3}])
    q = nw.with_leaf(p, "faults.0.t_on", 4.0)
    assert nw.get_leaf(q, "faults.0.t_on") == 4.0 and nw.get_leaf(p, "faults.0.t_on") == 2.0
    q = nw.with_leaf(q, "gains.kinematic.k_y", 12)
    assert q.gains.kinematic.k_y == 12.0 and isinstance(q.gains.kinematic.k_y, float)
    assert q.gains.inner == p.gains.inner and q.initial == p.initial
    for key, value, match in [
        ("gains.kinematic.k_y", 0.0, r"with_leaf\(\): gains.kinematic.k_y = 0.0: out of range"),
        ("gains.kinematic.k_y", np.array([1.0, -2.0]), "k_y = -2.0: out of range; allowed: > 0"),
        ("gains.kinematic", 1.0, "is a group of keys, not a number"),
        ("faults.3.t_on", 1.0, "allowed indices: 0..0"),
        ("sim.dt", 1.0, "the run's structure"),
    ]:
        with pytest.raises(nw.ConfigError, match=match):
            nw.with_leaf(p, key, value)


def test_gradient_through_with_leaf_matches_finite_differences():
    """d pos_ise / d k_y by reverse mode vs a central difference (float64, h = 1e-4: the
    truncation error is O(h^2) ~ 1e-8 relative; agreement to 1e-6)."""
    p = nw.scenario("kanayama", {"initial.dy": 0.2})
    rollout = jax.jit(make_rollout(nw.sim_spec("kanayama", horizon=2.0)))

    def cost(k):
        return rollout(nw.with_leaf(p, "gains.k_y", k))[0]["pos_ise"]

    g = float(jax.grad(cost)(jnp.float64(10.0)))
    h = 1e-4
    fd = (float(cost(10.0 + h)) - float(cost(10.0 - h))) / (2 * h)
    assert g < 0 and g == pytest.approx(fd, rel=1e-6)


# --- one run --------------------------------------------------------------------------------


def test_simulate_is_the_jitted_rollout_of_the_config():
    table = {"scheme": "kanayama_pi", "sim": {"horizon": HORIZON}, "initial": {"dy": 0.3}}
    cfg = config.from_table(table)
    m, sig = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
    res = nw.simulate(nw.scenario("kanayama_pi", {"initial.dy": 0.3}), horizon=HORIZON)
    assert res.metrics == {k: np.asarray(v).item() for k, v in m.items()}
    assert sorted(res.signals.columns) == sorted(sig) and res.signals.columns[0] == "t"
    np.testing.assert_array_equal(res.signals.x.to_numpy(), np.asarray(sig["x"]))
    assert res.signals.t.iloc[-1] == pytest.approx(HORIZON - 0.001, abs=1e-12)
    assert nw.simulate(cfg).metrics == res.metrics  # a RunConfig brings its spec


def test_simulate_checks_and_caches():
    p = nw.scenario("kanayama")
    settle = nw.with_leaf(p, "metrics.t_settle", 3.0)  # the user's own: checked, not moved
    with pytest.raises(nw.ConfigError, match=r"metrics.t_settle = 3.0: must be below sim.horizon"):
        nw.simulate(settle, horizon=2.0)
    with pytest.raises(nw.ConfigError, match="scheme 'kanayama_pi' takes KanayamaPIGains"):
        nw.simulate(p, "kanayama_pi", horizon=HORIZON)
    a = nw.simulate(p, horizon=HORIZON)
    n = len(api._ROLLOUTS)
    b = nw.simulate(nw.with_leaf(p, "initial.dy", 0.1), horizon=HORIZON)
    assert len(api._ROLLOUTS) == n and a.metrics != b.metrics
    assert api._recorded(a.spec, nw.get_scheme("kanayama"))._cache_size() == 1


# --- batches --------------------------------------------------------------------------------


def test_batch_equals_one_run_per_draw():
    """jit(vmap) over drawn leaves vs simulate per draw: the same program per draw, so equal
    to float64 rounding (1e-12 relative)."""
    p = nw.scenario("kanayama_pi")
    dy = np.array([0.05, -0.1, 0.3])
    k_x = np.array([1.0, 2.0, 4.0])
    pb, axes = nw.batch(p, {"initial.dy": dy, "gains.kinematic.k_x": k_x})
    assert axes.initial.dy == 0 and axes.gains.kinematic.k_x == 0
    assert axes.initial.dx is None and axes.gains.kinematic.k_y is None
    rollout = make_rollout(nw.sim_spec("kanayama_pi", horizon=HORIZON))
    m, _ = jax.jit(jax.vmap(rollout, in_axes=(axes,)))(pb)
    for i in range(3):
        q = nw.with_leaf(nw.with_leaf(p, "initial.dy", dy[i]), "gains.kinematic.k_x", k_x[i])
        one = nw.simulate(q, horizon=HORIZON).metrics
        for k in ("pos_iae", "pos_ise", "effort", "theta_e_max"):
            assert float(m[k][i]) == pytest.approx(one[k], rel=1e-12, abs=1e-15), k


def test_batch_errors():
    p = nw.scenario("kanayama")
    for values, match in [
        ({"initial.dy": np.zeros((2, 2))}, r"shape \(2, 2\); allowed: 1-D"),
        ({"initial.dy": [0.1, 0.2], "initial.dx": [0.1]}, "1 values, the other keys have 2"),
        ({"gains.k_x": [1.0, -1.0]}, r"batch\(\): gains.k_x = -1.0: out of range"),
        ({"initial.d": [0.1]}, "did you mean"),
        ({}, "must map dotted keys"),
    ]:
        with pytest.raises(nw.ConfigError, match=match):
            nw.batch(p, values)


# --- the registry ---------------------------------------------------------------------------


def test_register_overwrite_and_validation(clean_registry):
    ff = nw.register(_feedforward_scheme())
    with pytest.raises(ValueError, match="already registered; overwrite=True"):
        nw.register(_feedforward_scheme())
    again = nw.register(_feedforward_scheme(), overwrite=True, checks=[lambda p: None])
    assert nw.get_scheme("feedforward") is again is not ff and len(CHECKS["feedforward"]) == 1
    nw.register(_feedforward_scheme(), overwrite=True)  # no checks given: the old ones go
    assert "feedforward" not in CHECKS
    bad = _feedforward_scheme("bad")
    for broken, match in [
        (bad._replace(plant="hover"), "plant = 'hover'; allowed: kinematic, velocity, torque"),
        (bad._replace(gains=dict), "must be a parameter dataclass"),
        (bad._replace(step=None), "step must be a function"),
        (bad._replace(name="my scheme"), "must be an identifier"),
        (bad._replace(doc=""), "doc must be a line"),
    ]:
        with pytest.raises(ValueError, match=match):
            nw.register(broken)
    with pytest.raises(TypeError, match="expected a nwmr_jax.Scheme"):
        nw.register(("bad", "kinematic"))
    with pytest.raises(KeyError, match="did you mean 'feedforward'"):
        nw.get_scheme("feedforwrd")


def test_scheme_objects_and_reregistered_names_run_their_own_step(clean_registry):
    """A Scheme object runs as its registered name does; re-registering a name with another
    step changes what the name runs (no stale compiled program in simulate or the sweeps'
    compile cache)."""
    from nwmr_jax.batching import compile_batch, local_mesh

    p = nw.scenario("kanayama", {"initial.dy": 0.2})
    by_name = nw.simulate(p, "kanayama", horizon=HORIZON).metrics
    unregistered = nw.get_scheme("kanayama")._replace(name="not_registered")
    assert nw.simulate(p, unregistered, horizon=HORIZON).metrics == by_name

    nw.register(nw.get_scheme("kanayama")._replace(name="mine"))
    cfg = config.from_table({"scheme": "mine", "sim": {"horizon": HORIZON}})
    pb, _ = nw.batch(cfg.scenario, {"initial.dy": [0.2, 0.2]})
    first = compile_batch(cfg, ["initial.dy"], local_mesh(), pb)
    assert nw.simulate(p, "mine", horizon=HORIZON).metrics == by_name
    nw.register(_feedforward_scheme("mine"), overwrite=True)
    ff = nw.simulate(p, "mine", horizon=HORIZON).metrics
    assert ff["pos_max"] > 10 * by_name["pos_max"]  # no feedback: the 0.2 m offset stays
    assert ff["pos_max"] == pytest.approx(0.2, rel=0.05)
    assert compile_batch(cfg, ["initial.dy"], local_mesh(), pb) is not first


def test_simulate_infers_the_scheme_from_the_gains(clean_registry):
    nw.register(_feedforward_scheme())  # same gains class as kanayama
    with pytest.raises(nw.ConfigError, match="gains KanayamaGains are kanayama, feedforward"):
        nw.simulate(nw.scenario("kanayama"), horizon=HORIZON)


# --- plugins --------------------------------------------------------------------------------

PLUGIN = """
import nwmr_jax as nw

base = nw.get_scheme("kanayama")
nw.register(base._replace(name="{name}", doc="a copy of kanayama from a plugin"))
"""


def _config_file(tmp_path, scheme):
    path = tmp_path / "c.toml"
    path.write_text(f'scheme = "{scheme}"\n[sim]\nhorizon = {HORIZON}\n')
    return path


def test_cli_plugin_file_runs_and_lists(tmp_path, capsys, clean_registry):
    plugin = tmp_path / "my_schemes.py"
    plugin.write_text(PLUGIN.format(name="plugin_kanayama"))
    out = tmp_path / "out"
    argv = ["run", str(_config_file(tmp_path, "plugin_kanayama")), "--out", str(out)]
    assert cli.main([*argv, "--no-plot", "--plugin", str(plugin)]) == 0
    assert json.loads((out / "metrics.json").read_text())["run"]["scheme"] == "plugin_kanayama"
    assert cli.main(["list", "--plugin", str(plugin)]) == 0  # loaded once: no re-register
    assert "plugin_kanayama" in capsys.readouterr().out
    assert cli.main(["keys", "--plugin", str(plugin)]) == 0
    assert "gains` for scheme 'plugin_kanayama'" in capsys.readouterr().out


@pytest.mark.parametrize(
    "source, message",
    [
        ("x = 1\n", "registers no scheme"),
        ("raise RuntimeError('boom')\n", r"cannot be imported \(RuntimeError: boom\)"),
        (PLUGIN.format(name="kanayama"), "scheme 'kanayama' is already registered"),
        (PLUGIN.format(name="bad name"), "the name must be an identifier"),
    ],
)
def test_cli_bad_plugin_is_one_line_and_writes_nothing(
    tmp_path, capsys, clean_registry, source, message
):
    plugin = tmp_path / "plugin.py"
    plugin.write_text(source)
    out = tmp_path / "out"
    argv = ["run", str(_config_file(tmp_path, "kanayama")), "--out", str(out), "--no-plot"]
    assert cli.main([*argv, "--plugin", str(plugin)]) == cli.EXIT_CONFIG
    err = capsys.readouterr().err
    assert err.startswith(f"error: --plugin {plugin}: ") and err.count("\n") == 1
    assert pytest.importorskip("re").search(message, err)
    assert not out.exists()


def test_cli_plugin_module_and_missing_ones(tmp_path, capsys, monkeypatch, clean_registry):
    (tmp_path / "lab_schemes.py").write_text(PLUGIN.format(name="lab_kanayama"))
    monkeypatch.syspath_prepend(str(tmp_path))
    argv = ["run", str(_config_file(tmp_path, "lab_kanayama")), "--no-plot"]
    assert cli.main([*argv, "--out", str(tmp_path / "o"), "--plugin", "lab_schemes"]) == 0
    for target, message in [
        ("no_such_module", "No module named 'no_such_module'"),
        (str(tmp_path / "missing.py"), "no such file"),
    ]:
        assert cli.main(["list", "--plugin", target]) == cli.EXIT_CONFIG
        assert message in capsys.readouterr().err


def test_entry_points(tmp_path, monkeypatch, clean_registry):
    """Entry points of the group nwmr_jax.schemes naming a module, a Scheme and a function;
    a broken one is one line naming it."""
    (tmp_path / "ep_schemes.py").write_text(
        PLUGIN.format(name="ep_module")
        + "\nOBJ = base._replace(name='ep_object')\n"
        + "def make():\n    return [base._replace(name='ep_function')]\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [
        importlib.metadata.EntryPoint("a", "ep_schemes", plugins.GROUP),
        importlib.metadata.EntryPoint("b", "ep_schemes:OBJ", plugins.GROUP),
        importlib.metadata.EntryPoint("c", "ep_schemes:make", plugins.GROUP),
    ]
    monkeypatch.setattr(plugins.importlib.metadata, "entry_points", lambda group: eps)
    monkeypatch.setattr(plugins, "_ENTRY_POINTS_LOADED", False)
    assert nw.load_plugins() == ("ep_module", "ep_object", "ep_function")
    assert nw.load_plugins() == ()  # once per process
    assert nw.scenario("ep_function") == nw.scenario("kanayama")

    broken = [importlib.metadata.EntryPoint("bad", "ep_schemes:nothing", plugins.GROUP)]
    monkeypatch.setattr(plugins.importlib.metadata, "entry_points", lambda group: broken)
    monkeypatch.setattr(plugins, "_ENTRY_POINTS_LOADED", False)
    with pytest.raises(nw.ConfigError, match=r"^entry point bad = 'ep_schemes:nothing' \(group"):
        nw.load_plugins()


def test_cli_sweep_with_a_plugin_scheme(tmp_path, capsys, clean_registry):
    """`nwmr sweep --plugin` compares a plugin's scheme with a built-in one over the same
    draws: the plugin's copy of kanayama gives the built-in's metrics draw by draw."""
    import pandas as pd

    plugin = tmp_path / "my_schemes.py"
    plugin.write_text(PLUGIN.format(name="plugin_kanayama"))
    _config_file(tmp_path, "kanayama")
    (tmp_path / "s.toml").write_text(
        'base = "c.toml"\nschemes = ["kanayama", "plugin_kanayama"]\nn_draws = 4\n'
        '[[draw]]\nkey = "initial.dy"\ndist = "uniform"\nlow = -0.3\nhigh = 0.3\n'
    )
    out = tmp_path / "out"
    argv = ["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--no-plot", "--no-progress"]
    assert cli.main([*argv, "--devices", "1", "--plugin", str(plugin)]) == 0
    d = pd.read_parquet(out / "draws.parquet")
    a = d[d.scheme == "kanayama"].sort_values("draw")
    b = d[d.scheme == "plugin_kanayama"].sort_values("draw")
    assert len(a) == len(b) == 4
    np.testing.assert_array_equal(a.pos_iae.to_numpy(), b.pos_iae.to_numpy())
    assert a.pos_iae.nunique() == 4


def test_a_scheme_object_traces_to_the_same_program_as_its_name():
    """The simulator resolves a name at trace time only: SimSpec(name) and SimSpec(Scheme)
    give the same jaxpr (so the jitted step of a named scheme is unchanged)."""
    cfg = config.from_table({"scheme": "kanayama_pi_fo", "sim": {"horizon": HORIZON}})
    by_object = dataclasses.replace(cfg.spec, scheme=nw.get_scheme("kanayama_pi_fo"))
    for record in (False, True):
        a = jax.make_jaxpr(make_rollout(cfg.spec, record=record))(cfg.scenario)
        b = jax.make_jaxpr(make_rollout(by_object, record=record))(cfg.scenario)
        assert str(a) == str(b)


def test_simulate_compiles_in_the_scenarios_sensors():
    """A scenario with sensor noise and delay runs with them, as its config file does: the
    same metrics as the jitted rollout of the config (same program, exact)."""
    sensors = {"std_x": 0.002, "std_y": 0.002, "delay": 3.0}
    table = {"scheme": "kanayama", "sim": {"horizon": HORIZON}, "sensors": sensors}
    cfg = config.from_table({**table, "sensors": {**sensors, "delay_max": 3}})
    m, _ = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
    p = nw.scenario("kanayama", sensors=sensors)
    spec = nw.sim_spec("kanayama", horizon=HORIZON, scenario=p)
    assert spec.sensors == cfg.spec.sensors and spec.sensors.noise
    res = nw.simulate(p, horizon=HORIZON)
    assert res.metrics == {k: np.asarray(v).item() for k, v in m.items()}
    assert res.metrics != nw.simulate(nw.scenario("kanayama"), horizon=HORIZON).metrics
    with pytest.raises(nw.ConfigError, match="sensors.delay = 2.5: must be a whole number"):
        nw.scenario("kanayama", sensors={"delay": 2.5})


# --- what the command line does, from Python (issue 21) -----------------------------------


def test_simulate_moves_the_default_t_settle_below_a_short_horizon():
    """As `nwmr run` does for a config without metrics.t_settle: the default 5 s becomes half
    a 2 s horizon, with a warning, and pos_max is the maximum over t >= 1 s."""
    p = nw.scenario("kanayama", {"initial.dy": 0.2})
    with pytest.warns(
        UserWarning, match=r"the default 5 s is not below the horizon 2 s; using 1 s"
    ):
        res = nw.simulate(p, horizon=2.0)
    assert res.scenario.metrics.t_settle == 1.0
    pos = np.hypot(res.signals.x_e, res.signals.y_e).to_numpy()
    t = res.signals.t.to_numpy()
    assert res.metrics["pos_max"] == pytest.approx(pos[t >= 1.0 - 1e-9].max(), rel=1e-9)
    assert res.metrics["pos_max"] < pos.max()  # the start-up is left out


def test_unknown_scheme_names_the_closest_or_the_plugin_flag(tmp_path):
    with pytest.raises(nw.ConfigError) as e:
        nw.scenario("kanayama_pii")
    assert "(did you mean 'kanayama_pi'?)" in str(e.value) and "--plugin" not in str(e.value)
    for call in (
        lambda: nw.scenario("my_lab_law"),
        lambda: nw.load_config({"scheme": "my_lab_law"}),
        lambda: nw.load_sweep_spec({"base": str(_config_file(tmp_path, "kanayama")),
                                    "schemes": ["my_lab_law"]}),
    ):  # fmt: skip
        with pytest.raises(nw.ConfigError) as e:
            call()
        assert "'my_lab_law': unknown scheme; allowed: " in str(e.value)
        assert str(e.value).endswith(
            "; a scheme of your own is registered by its plugin: --plugin FILE_OR_MODULE "
            "(nwmr_jax.load_plugin in Python)"
        )


def test_keys_escapes_pipes_of_a_plugins_docs(clean_registry):
    """A scheme or gain documented with a `|` keeps every row of `nwmr keys` five cells."""
    import re

    @nw.pytree_dataclass
    class PipeGains:
        k: float = nw.leaf(1.0, "gain on |e| (the norm)", gt=0, unit="1/s")

    base = _feedforward_scheme("pipe_scheme")
    nw.register(base._replace(gains=PipeGains, doc="law on |e|, a | b"))
    ref = config.key_reference()
    rows = [r for r in ref.splitlines() if "pipe_scheme" in r or "|e|" in r.replace("\\|", "|")]
    assert len(rows) >= 2
    for r in ref.splitlines():
        cells = re.split(r"(?<!\\)\|", r)
        assert len(cells) == 7, r  # | a | b | c | d | e |: five cells between six pipes
    assert any("gain on \\|e\\| (the norm)" in r for r in rows)


SPEC = {
    "schemes": ["kanayama", "kanayama_fo"],
    "n_draws": 6,
    "bootstrap": 20,
    "override": {"sim": {"horizon": 0.5, "record_every": 1}, "metrics": {"t_settle": 0.2},
                 "faults": [{"t_on": 0.1, "w_a": 0.2}]},
    "draw": [{"key": "initial.dy", "dist": "uniform", "low": -0.1, "high": 0.1},
             {"key": "faults.0.w_a", "dist": "uniform", "low": 0.0, "high": 0.4}],
    "plots": {"metrics": ["pos_rmse", "effort"], "bins": 10},
}  # fmt: skip


@pytest.fixture(scope="module")
def small_sweep():
    """A sweep run in memory from a spec given as a table (6 draws of 0.5 s)."""
    from pathlib import Path

    base = Path(__file__).resolve().parent.parent / "configs" / "circle_kinematic.toml"
    spec = nw.load_sweep_spec({**SPEC, "base": str(base)})
    return nw.run_sweep(spec, progress=False)


def test_sweep_result_figures_are_the_commands(small_sweep):
    """`SweepResult.figures()` draws what `nwmr sweep` writes; a spec given as a table is
    titled after its base scenario, not `<sweep>`."""
    from matplotlib.figure import Figure

    figs = small_sweep.figures()
    names = [n for n, _ in figs]
    assert names == [
        "dist_pos_rmse.png", "vs_pos_rmse.png", "paired_pos_rmse.png",
        "dist_effort.png", "vs_effort.png", "paired_effort.png", "paired.png",
    ]  # fmt: skip
    assert all(isinstance(f, Figure) for _, f in figs)
    title = dict(figs)["paired.png"]._suptitle.get_text()
    assert "circle_kinematic sweep: 6 draws, 0.5 s horizon" in title.replace("\n", " ")
    assert "<sweep" not in title


def test_sweep_result_write_and_report(small_sweep, tmp_path):
    """`write` writes the files, figures and report.html unless asked not to; `report` is
    the same and returns the report; `read` gives the result back."""
    import pandas as pd

    path = small_sweep.report(tmp_path / "a")
    assert path == tmp_path / "a" / "report.html" and path.is_file()
    pngs = {p.name for p in (tmp_path / "a").glob("*.png")}
    assert pngs == {n for n, _ in small_sweep.figures()}
    text = path.read_text()
    assert text.count("<img ") == len(pngs) and "nwmr sweep: circle_kinematic sweep" in text
    back = nw.SweepResult.read(tmp_path / "a")
    pd.testing.assert_frame_equal(back.draws, small_sweep.draws.reset_index(drop=True))
    assert list(back.summary.columns[:3]) == ["scheme", "metric", "unit"]
    out = small_sweep.write(tmp_path / "b", figures=False, report=False)
    assert not list(out.glob("*.png")) and not (out / "report.html").exists()
    assert (out / "summary.csv").is_file()


def test_progress_bar_draws_its_final_line_once():
    """The last update, a postfix after it and close() draw the final state once (tqdm drew it
    three times); the updates before it are drawn as they come."""
    import io
    import time

    from nwmr_jax.progress import bar

    out = io.StringIO()
    b = bar(True, 3, "sweep", "draw", file=out)
    for _ in range(3):
        time.sleep(0.11)  # past tqdm's mininterval (0.1 s): every update may draw
        b.update(1)
        b.set_postfix_str("1e6 robot-steps/s")
    b.close()
    lines = [x for x in out.getvalue().replace("\r", "\n").splitlines() if x.strip()]
    assert sum("3.00/3.00" in x for x in lines) == 1, lines
    assert "1e6 robot-steps/s" in lines[-1] and "2.00/3.00" in " ".join(lines)
    assert bar(False, 3, "sweep", "draw") is None


def test_python_m_nwmr_jax_is_the_nwmr_command():
    """`python -m nwmr_jax` runs the command line, as the `nwmr` script does."""
    out = subprocess.run([sys.executable, "-m", "nwmr_jax", "--version"], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0 and nw.__version__ in out.stdout + out.stderr, out
