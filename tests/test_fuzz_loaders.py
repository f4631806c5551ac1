"""Property-based tests (hypothesis): mutated configs, sweep specs and tune specs.

Thousands of mutations of valid tables (type swaps, non-finite and extreme numbers, unknown
keys, removed keys, replaced sub-tables) go through the loaders; whatever they do, the only
exception a loader may raise is the tool's own `ConfigError` (one line, no traceback in the
CLI). A table that loads must hold only finite numbers, except where a key allows inf.
"""

from __future__ import annotations

import copy
import math
import tomllib
import warnings
from pathlib import Path

import jax
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nwmr_jax import config, tuning
from nwmr_jax.specs import ConfigError, NwmrWarning
from nwmr_jax.sweep_spec import spec_from_table

ROOT = Path(__file__).resolve().parents[1]

EXTREMES = [
    math.inf, -math.inf, math.nan, 1e300, -1e300, 1e-300, 5e-324, 0, 0.0, -0.0, -1, 1,
    2**63 - 1, -(2**63), 10**400, "", "x", "inf", True, False, [], {}, [1.0, "a"], {"a": 1.0},
    [{}], "../configs", "\x00",
]  # fmt: skip
VALUES = st.one_of(
    st.sampled_from(EXTREMES),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.text(max_size=6),
    st.lists(st.floats(allow_nan=True), max_size=3),
)
KEYS = st.one_of(
    st.sampled_from(["horizon", "dt", "kind", "key", "dist", "low", "high", "t_on", "gains"]),
    st.text(min_size=1, max_size=8),
)


def _paths(node, prefix=()):
    """Every path into a nested table (dict keys and list indices), the table itself first."""
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _get(node, path):
    for p in path:
        node = node[p]
    return node


def _mutate(table: dict, data) -> dict:
    """Up to four random edits of a deep copy of `table`."""
    t = copy.deepcopy(table)
    for _ in range(data.draw(st.integers(1, 4))):
        paths = list(_paths(t))
        path = data.draw(st.sampled_from(paths))
        op = data.draw(st.sampled_from(["set", "delete", "add", "swap"]))
        target = _get(t, path)
        if op == "add" and isinstance(target, dict):
            target[data.draw(KEYS)] = copy.deepcopy(data.draw(VALUES))
        elif op == "add" and isinstance(target, list):
            target.append(copy.deepcopy(data.draw(VALUES)))
        elif not path:
            continue  # the file itself stays a table (TOML always gives one)
        elif op == "delete":
            parent = _get(t, path[:-1])
            del parent[path[-1]]
        elif op == "swap" and isinstance(target, (int, float)) and not isinstance(target, bool):
            _get(t, path[:-1])[path[-1]] = data.draw(st.sampled_from([str(target), [target]]))
        else:
            _get(t, path[:-1])[path[-1]] = copy.deepcopy(data.draw(VALUES))
    return t


def _finite_or_allowed(cfg) -> None:
    for p, x in jax.tree_util.tree_leaves_with_path(cfg.scenario):
        if not math.isfinite(float(x)):
            assert jax.tree_util.keystr(p).endswith("t_off") and x == math.inf, (p, x)


def _read(path: Path) -> dict:
    with open(path, "rb") as fh:
        return tomllib.load(fh)


CONFIG = _read(ROOT / "configs" / "figure8_faults.toml")
CONFIG_CH4 = _read(ROOT / "configs" / "ch4.toml")
SWEEP = _read(ROOT / "sweeps" / "ch3_1_fault_magnitude.toml")
SWEEP["base"] = (ROOT / "sweeps" / SWEEP["base"]).resolve().as_posix()
TUNE = _read(ROOT / "tunes" / "kanayama_pi.toml")
TUNE["base"] = (ROOT / "tunes" / TUNE["base"]).resolve().as_posix()


def fuzz(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


@pytest.fixture(autouse=True)
def _no_warning_output():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NwmrWarning)
        yield


@fuzz(1200)
@given(data=st.data(), base=st.sampled_from([CONFIG, CONFIG_CH4]))
def test_mutated_configs_raise_only_config_error(data, base):
    table = _mutate(base, data)
    try:
        cfg = config.from_table(table, "fuzz.toml")
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    _finite_or_allowed(cfg)


@fuzz(400)
@given(data=st.data())
def test_mutated_sweep_specs_raise_only_config_error(data):
    table = _mutate(SWEEP, data)
    try:
        spec = spec_from_table(table, "fuzz.toml", ROOT / "sweeps")
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    for cfg in spec.configs.values():
        _finite_or_allowed(cfg)
    for d in spec.draws:
        assert all(math.isfinite(v) for v in (*d.args.values(), *d.values, *d.weights))


@fuzz(250)
@given(data=st.data())
def test_mutated_tune_specs_raise_only_config_error(data):
    table = _mutate(TUNE, data)
    try:
        spec = tuning.spec_from_table(table, "fuzz.toml", ROOT / "tunes")
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    _finite_or_allowed(spec.config)
    assert all(math.isfinite(v) for v in spec.objective.values())


@fuzz(150)
@given(base=st.one_of(st.text(max_size=12), st.sampled_from(["\x00", ".", "..", "/", "~"])))
def test_any_base_name_raises_only_config_error(base):
    for loader, table, root in ((spec_from_table, SWEEP, "sweeps"),
                                (tuning.spec_from_table, TUNE, "tunes")):  # fmt: skip
        try:
            loader({**table, "base": base}, "fuzz.toml", ROOT / root)
        except ConfigError as exc:
            assert "\n" not in str(exc)
