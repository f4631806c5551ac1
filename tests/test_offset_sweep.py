"""Section 3.3's initial-offset sweep (`sweeps/ch3_3_initial_offset.toml`): the spec validates,
the polar initial offset lands where its definition says, the sweep runs at a few draws
(short horizon), and the per-direction table equals a hand computation from draws.parquet."""

import dataclasses
import math
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

from nwmr_jax import config as cfgmod
from nwmr_jax.reproduce.ch3_3 import OFFSET_PAIR, offset_angle_figure, offset_angle_table
from nwmr_jax.results import signals_frame
from nwmr_jax.sim import make_rollout
from nwmr_jax.sweep import sweep_folder
from nwmr_jax.sweep_spec import load_spec

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "sweeps" / "ch3_3_initial_offset.toml"


@pytest.mark.parametrize("name", ["ch3_3_initial_offset", "ch3_3_initial_offset_circle"])
def test_spec_validates(name):
    spec = load_spec(ROOT / "sweeps" / f"{name}.toml")
    assert spec.schemes == OFFSET_PAIR
    assert spec.keys == ("initial.offset_angle", "initial.offset", "initial.dtheta")
    angles = np.degrees(np.asarray(spec.grid_draws[0].values))
    np.testing.assert_allclose(angles, np.arange(0, 360, 30), atol=1e-9)
    assert spec.grid_shape == (12, 3) and spec.n_total == 12 * 3 * spec.settings.n_draws
    for c in spec.configs.values():  # the base's own offset is removed
        assert (c.scenario.initial.dx, c.scenario.initial.dy) == (0.0, 0.0)


def test_polar_offset_is_measured_from_the_reference_heading():
    """With no heading offset the robot frame is the reference's, so the first tracking error
    (reference minus robot, robot axes) is -offset (cos angle, sin angle). One compiled
    rollout (kanayama_pi on case 2's figure-eight, 10 ms) for every angle."""
    table = dict(cfgmod.read_toml(ROOT / "configs" / "ch3_3_case2.toml"))
    table.update(scheme="kanayama_pi", initial={"offset": 0.5}, metrics={"t_settle": 0.0})
    table["sim"] = {"dt": 0.001, "horizon": 0.01, "record_every": 1}
    table.pop("gains", None)
    cfg = cfgmod.from_table(table, "<offset>")
    rollout = jax.jit(make_rollout(cfg.spec, record=True))
    for angle in (0.0, math.pi / 2, 2.5, -2.0):
        initial = dataclasses.replace(cfg.scenario.initial, offset_angle=angle)
        _, sig = rollout(dataclasses.replace(cfg.scenario, initial=initial))
        first = signals_frame(sig).iloc[0]
        assert first.x_e == pytest.approx(-0.5 * math.cos(angle), abs=1e-12), angle
        assert first.y_e == pytest.approx(-0.5 * math.sin(angle), abs=1e-12), angle
        assert math.hypot(first.x - first.x_ref, first.y - first.y_ref) == pytest.approx(0.5)


@pytest.fixture(scope="module")
def draws(tmp_path_factory):
    spec = load_spec(SPEC).with_overrides(n_draws=1)
    short = {  # 0.5 s: the command and its files, not the verdict
        k: dataclasses.replace(c, spec=dataclasses.replace(c.spec, n_steps=500))
        for k, c in spec.configs.items()
    }
    out = tmp_path_factory.mktemp("offset") / "sweep"
    sweep_folder(dataclasses.replace(spec, configs=short), out, progress=False)
    return pd.read_parquet(out / "draws.parquet")


def test_sweep_runs_and_the_table_equals_a_hand_computation(draws):
    assert len(draws) == 2 * 12 * 3 and not draws.diverged.any()
    table = offset_angle_table(draws)
    assert len(table) == 13 and math.isnan(table.offset_angle_rad.iloc[-1])
    a = draws[draws.scheme == OFFSET_PAIR[0]].sort_values("draw")
    b = draws[draws.scheme == OFFSET_PAIR[1]].sort_values("draw")
    ang = a["initial.offset_angle"].to_numpy()
    d = a.pos_iae.to_numpy() - b.pos_iae.to_numpy()
    for i, value in enumerate(np.unique(ang)):
        sel = ang == value
        row = table.iloc[i]
        assert row.offset_angle_rad == value and row.n == 3
        assert row.mean_diff_pos_iae == pytest.approx(d[sel].mean(), rel=1e-12)
        assert row.win_rate == pytest.approx(np.mean(d[sel] < 0))
        assert row.win_rate_lo <= row.win_rate <= row.win_rate_hi
    assert table.win_rate.iloc[-1] == pytest.approx(np.mean(d < 0))
    # the offset's direction matters: not every direction gives the same difference
    assert table.mean_diff_pos_iae.iloc[:-1].nunique() > 6
    fig = offset_angle_figure(table)
    assert len(fig.axes) == 2
    assert len(fig.axes[1].lines) >= 1
    import matplotlib.pyplot as plt

    plt.close(fig)
