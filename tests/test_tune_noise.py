"""A tune objective with sensor noise: each draw its own noise stream (sensors.draw = its draw
index, sensors.seed = the tune's seed), as in a sweep, so that the objective averages
independent noise realisations; the held-out draws use the held-out seed. Checked against
single rollouts with those leaves set one by one (float64, 150 steps)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax import tuning as T
from nwmr_jax.api import with_leaf
from nwmr_jax.batching import local_mesh
from nwmr_jax.draws import DrawTable
from nwmr_jax.sim import make_rollout
from nwmr_jax.tuning.heldout import heldout_sweep, per_draw
from nwmr_jax.tuning.objective import make_objective
from nwmr_jax.tuning.param import set_gains

BASE = """
scheme = "kanayama_pi"
[sim]
dt = 0.004
horizon = 0.6
[metrics]
t_settle = 0.2
[initial]
dy = 0.05
[sensors]
std_x = 0.01
std_theta = 0.01
std_v = 0.05
"""

SPEC = """
base = "base.toml"
scheme = "kanayama_pi"
n_draws = 4
seed = 7
heldout_draws = 3
[[gain]]
key = "gains.kinematic.k_x"
[[gain]]
key = "gains.inner.kp_v"
[objective]
pos_ise = 1.0
effort = 1e-5
[[draw]]
key = "initial.dx"
dist = "uniform"
low = -0.05
high = 0.05
"""


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    d = tmp_path_factory.mktemp("tn")
    (d / "base.toml").write_text(BASE)
    (d / "t.toml").write_text(SPEC)
    return T.load_spec(d / "t.toml")


def _single(cfg, keys, x, values: dict, seed: int, draw: int) -> dict:
    p = set_gains(cfg.scenario, keys, x)
    for k, v in values.items():
        p = with_leaf(p, k, v)
    p = with_leaf(with_leaf(p, "sensors.seed", seed), "sensors.draw", draw)
    return jax.jit(make_rollout(cfg.spec))(p)[0]


def test_each_draw_its_own_noise_stream(spec):
    batch = T.make_batch(spec)
    np.testing.assert_array_equal(np.asarray(batch.values["sensors.draw"])[: batch.n], np.arange(4))
    x = jnp.asarray([g.start for g in spec.gains])
    J, (terms, n_div) = jax.jit(make_objective(spec))(x, batch.values, batch.mask)
    singles = []
    for d in range(4):
        vals = {k: float(np.asarray(v)[d]) for k, v in batch.values.items() if k != "sensors.draw"}
        singles.append(_single(spec.config, spec.keys, x, vals, 7, d))
    for k in ("pos_ise", "effort"):
        per = np.array([float(m[k]) for m in singles])
        assert float(terms[k]) == pytest.approx(per.mean(), rel=1e-12)
    # the streams differ: with one shared stream, draws 0 and 1 saw the same noise
    shared = _single(
        spec.config, spec.keys, x, {"initial.dx": float(batch.values["initial.dx"][1])}, 7, 0
    )
    assert abs(float(shared["effort"]) - float(singles[1]["effort"])) > 1e-9


def test_heldout_draws_use_the_heldout_seed(spec):
    sweep = heldout_sweep(spec)
    assert sweep.settings.seed == spec.heldout_seed != spec.sweep.settings.seed
    x = np.array([g.start for g in spec.gains])
    df = per_draw(spec.config, spec.keys, x, sweep, local_mesh())
    vals = DrawTable(sweep).values(np.arange(3))
    for d in range(3):
        m = _single(
            spec.config,
            spec.keys,
            x,
            {k: float(v[d]) for k, v in vals.items()},
            spec.heldout_seed,
            d,
        )
        assert float(df["pos_ise"][d]) == pytest.approx(float(m["pos_ise"]), rel=1e-12)
