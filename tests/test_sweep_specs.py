"""Bad sweep specs: one clear line (file, key path, value, what is allowed), exit 2, no files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from nwmr_jax.cli import main
from nwmr_jax.specs import ConfigError
from nwmr_jax.sweep_spec import load_spec as load_sweep_spec

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "configs" / "figure8_faults.toml").as_posix()
GOOD_DRAW = '[[draw]]\nkey = "faults.0.w_a"\ndist = "uniform"\nlow = 0.0\nhigh = 0.5\n'


def spec(body: str, head: str = 'schemes = ["kanayama_pi"]\nn_draws = 8\n') -> str:
    return f'base = "{BASE}"\n{head}{body}'


BAD = {
    "unknown key path": (
        spec('[[draw]]\nkey = "faults.0.w_aa"\ndist = "uniform"\nlow = 0.0\nhigh = 0.5\n'),
        "draw.0.key = 'faults.0.w_aa': unknown key (did you mean 'w_a'?) in faults.0",
    ),
    "unknown section": (
        spec('[[draw]]\nkey = "uncertanty.eta"\ndist = "uniform"\nlow = 0.0\nhigh = 0.5\n'),
        "unknown key (did you mean 'uncertainty'?)",
    ),
    "low > high": (
        spec('[[draw]]\nkey = "initial.dx"\ndist = "uniform"\nlow = 0.5\nhigh = 0.1\n'),
        "draw.0.low = 0.5: must be below draw.0.high = 0.1",
    ),
    "negative count": (
        spec(GOOD_DRAW, 'schemes = ["kanayama_pi"]\nn_draws = -5\n'),
        "n_draws = -5: out of range; allowed: >= 1",
    ),
    "unknown scheme": (
        spec(GOOD_DRAW, 'schemes = ["kanayama_pii"]\n'),
        "schemes.0 = 'kanayama_pii': unknown scheme (did you mean 'kanayama_pi'?)",
    ),
    "not TOML": ("base = [unclosed\n", "not valid TOML"),
    "missing base": ('base = "nowhere.toml"\n', "base = 'nowhere.toml': "),
    "unknown top-level key": (
        spec(GOOD_DRAW, "n_draw = 3\n"),
        "n_draw: unknown key (did you mean 'n_draws'?)",
    ),
    "CoM metric off the torque plant": (
        spec(GOOD_DRAW + '[plots]\nmetrics = ["com_rmse"]\n'),
        "plots.metrics.0 = 'com_rmse': unknown metric",
    ),
    "unknown draw parameter": (
        spec(GOOD_DRAW + "hihg = 3\n"),
        "draw.0.hihg: unknown key (did you mean 'high'?)",
    ),
    "support leaves the range": (
        spec('[[draw]]\nkey = "faults.0.w_a"\ndist = "normal"\nmean = 0.2\nstd = 0.1\n'),
        "leaves the key's allowed range [-1, 1]; use truncnormal or uniform",
    ),
    "choice value out of range": (
        spec('[[draw]]\nkey = "faults.0.alpha_1"\ndist = "choice"\nvalues = [0.5, 1.5]\n'),
        "leaves the key's allowed range (0, 1]",
    ),
    "static key": (
        spec('[[draw]]\nkey = "sim.dt"\ndist = "uniform"\nlow = 0.001\nhigh = 0.002\n'),
        "`sim` is the static structure of a run and cannot be drawn",
    ),
    "window index": (
        spec('[[draw]]\nkey = "faults.3.w_a"\ndist = "uniform"\nlow = 0.0\nhigh = 0.5\n'),
        "faults has 1 window(s) in the base config",
    ),
    "t_on past t_off": (
        spec('[[draw]]\nkey = "disturbances.0.t_on"\ndist = "uniform"\nlow = 5\nhigh = 40\n'),
        "disturbances.0.t_off = 35.0: must be greater than disturbances.0.t_on = 40.0",
    ),
    "missing parameter": (
        spec('[[draw]]\nkey = "initial.dx"\ndist = "uniform"\nlow = 0.0\n'),
        "dist = 'uniform' needs high",
    ),
    "unknown distribution": (
        spec('[[draw]]\nkey = "initial.dx"\ndist = "unifrom"\nlow = 0.0\nhigh = 1.0\n'),
        "unknown distribution (did you mean 'uniform'?)",
    ),
    "bad std": (
        spec('[[draw]]\nkey = "initial.dx"\ndist = "normal"\nmean = 0.0\nstd = -1.0\n'),
        "draw.0.std = -1.0: must be > 0",
    ),
    "unknown plot metric": (
        spec(GOOD_DRAW + '[plots]\nmetrics = ["pos_rmse", "pos_rsme"]\n'),
        "plots.metrics.1 = 'pos_rsme': unknown metric (did you mean 'pos_rmse'?)",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_spec_one_clear_line_and_no_files(case, tmp_path, capsys):
    text, expected = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {path}: "), err
    assert expected in err, err
    assert not out.exists()


def test_bad_chunk_option_writes_nothing(tmp_path, capsys):
    path = tmp_path / "ok.toml"
    path.write_text(spec(GOOD_DRAW))
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--chunk", "0"]) == 2
    assert "--chunk 0: out of range; allowed: [1, 4194304]" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_grid_and_overrides_are_read(tmp_path):
    """A grid axis (low, high, num) crosses the random draws; overrides reach the scenario."""
    path = tmp_path / "ok.toml"
    grid = '[[draw]]\nkey = "uncertainty.eta"\ndist = "grid"\nlow = 0.0\nhigh = 1.0\nnum = 3\n'
    over = "[override]\nsim.horizon = 2.0\nmetrics.t_settle = 1.0\n"
    path.write_text(spec(GOOD_DRAW + grid + over))
    s = load_sweep_spec(path)
    assert s.grid_shape == (3,) and s.n_total == 24
    assert s.configs["kanayama_pi"].spec.n_steps == 2000
    assert s.grid_draws[0].values == (0.0, 0.5, 1.0)


@pytest.mark.parametrize(
    "name",
    [
        "quickstart",
        "ch3_1_fault_magnitude",
        "ch3_2_fault_magnitude",
        "ch3_3_disturbance",
        "ch4_eps_beta",
    ],
)
def test_shipped_specs_are_valid(name):
    s = load_sweep_spec(ROOT / "sweeps" / f"{name}.toml")
    assert s.n_total >= 100 and len(s.schemes) >= 2


@pytest.mark.parametrize("path", sorted((ROOT / "sweeps").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_sweep_specs_load(path):
    spec = load_sweep_spec(path)
    assert spec.n_total >= 1
    if "detection" in path.name:  # the detection studies: noise on, alarms watched, a grid
        for cfg in spec.configs.values():
            assert cfg.spec.sensors.noise and cfg.spec.detection is not None
            assert cfg.spec.detection.target_pfa == 0.01
        assert "sensors.std_scale" in [d.key for d in spec.grid_draws]


# --- [[requirement]] tables and --set overrides ------------------------------------------------

REQ_SPEC = """
base = "{base}"
schemes = ["kanayama"]
n_draws = 4
[override.sim]
horizon = 0.5
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.1
high = 0.1
"""


def _req_spec(tmp_path, extra: str) -> Path:
    base = Path(__file__).resolve().parent.parent / "configs" / "circle_kinematic.toml"
    path = tmp_path / "req.toml"
    text = REQ_SPEC.format(base=base)
    path.write_text(text + extra if extra.startswith("[[") else extra + text)
    return path


def test_requirement_tables_are_parsed_and_evaluated(tmp_path):
    spec = load_sweep_spec(
        _req_spec(
            tmp_path,
            '[[requirement]]\nmetric = "pos_max"\nmax = 0.1\n'
            '[[requirement]]\nmetric = "effort"\nmin = 0.5\np = 0.8\nname = "busy"\n',
        )
    )
    upper, lower = spec.requirements
    assert (upper.metric, upper.bound, upper.upper, upper.p) == ("pos_max", 0.1, True, 0.95)
    assert upper.label == "pos_max <= 0.1" and lower.label == "busy" and not lower.upper
    vals = np.array([0.05, 0.1, 0.2, np.nan, 0.01])
    div = np.array([False, False, False, False, True])
    np.testing.assert_array_equal(upper.passes(vals, div), [True, True, False, False, False])
    np.testing.assert_allclose(upper.margin(vals, div), [0.05, 0.0, -0.1, -np.inf, -np.inf])
    np.testing.assert_allclose(lower.margin(np.array([0.4, 0.7])), [-0.1, 0.2])


@pytest.mark.parametrize(
    "extra, message",
    [
        (
            '[[requirement]]\nmetric = "pos_mx"\nmax = 1\n',
            "requirement.0.metric = 'pos_mx': unknown metric (did you mean 'pos_max'?)",
        ),
        ('[[requirement]]\nmetric = "pos_max"\n', "requirement.0: give exactly one of max or min"),
        (
            '[[requirement]]\nmetric = "pos_max"\nmax = 1\np = 1.5\n',
            "requirement.0.p = 1.5: out of range; allowed: (0, 1]",
        ),
        (
            '[[requirement]]\nmetric = "pos_max"\nmax = 1\nbound = 2\n',
            "requirement.0.bound: unknown key",
        ),
        ("requirement = 3\n", "requirement = 3: must be an array of tables"),
    ],
)
def test_bad_requirement_tables_get_one_line(tmp_path, extra, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_sweep_spec(_req_spec(tmp_path, extra))


def test_set_overrides_are_validated_like_the_file(tmp_path):
    path = _req_spec(tmp_path, "")
    spec = load_sweep_spec(path, {"n_draws": 7, "draw.0.high": 0.2, "override.sim.horizon": 0.3})
    assert spec.settings.n_draws == 7 and spec.draws[0].support() == (-0.1, 0.2)
    assert spec.configs["kanayama"].spec.n_steps == round(0.3 / spec.configs["kanayama"].spec.dt)
    assert spec.overrides["n_draws"] == 7
    with pytest.raises(ConfigError, match=r"n_draws = 0: out of range"):
        load_sweep_spec(path, {"n_draws": 0})
    with pytest.raises(ConfigError, match=r"draw\.5: no such array element; allowed: 0 to 0"):
        load_sweep_spec(path, {"draw.5.high": 0.2})
    with pytest.raises(ConfigError, match=r"n_drawz: unknown key \(did you mean 'n_draws'\?\)"):
        load_sweep_spec(path, {"n_drawz": 3})


@pytest.mark.parametrize(
    "text, want",
    [
        ("n_draws=5", ("n_draws", 5)),
        ("schemes=['a', 'b']", ("schemes", ["a", "b"])),
        ("scheme=kanayama", ("scheme", "kanayama")),
        ("override.sim.horizon = 2.5", ("override.sim.horizon", 2.5)),
        ("x=true", ("x", True)),
    ],
)
def test_parse_setting(text, want):
    from nwmr_jax.specs import parse_setting

    assert parse_setting(text) == want


@pytest.mark.parametrize("text", ["n_draws", "=3", "a..b=1", "x=[1,"])
def test_parse_setting_refuses_a_bad_pair(text):
    from nwmr_jax.specs import parse_setting

    with pytest.raises(ConfigError, match="--set"):
        parse_setting(text)
