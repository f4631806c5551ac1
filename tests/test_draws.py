"""Draws do not depend on the dtype: float64 draws equal float32 draws to float32 rounding,
for every distribution, and a choice picks exactly the listed value in either dtype."""

from __future__ import annotations

import jax
import numpy as np

from nwmr_jax.draws import DrawTable
from nwmr_jax.sweep_spec import spec_from_table

TABLE = {
    "base": "../configs/figure8_faults.toml",
    "schemes": ["kanayama_pi"],
    "n_draws": 300,
    "seed": 11,
    "draw": [
        {"key": "faults.0.w_a", "dist": "uniform", "low": 0.1, "high": 0.5},
        {
            "key": "faults.0.t_on",
            "dist": "truncnormal",
            "mean": 6.0,
            "std": 2.0,
            "low": 4.0,
            "high": 10.0,
        },
        {"key": "initial.dy", "dist": "normal", "mean": 0.0, "std": 0.2},
        {
            "key": "uncertainty.mass_rel",
            "dist": "choice",
            "values": [0.0, -0.1, 0.3],
            "weights": [1.0, 2.0, 1.0],
        },
        {"key": "initial.v", "dist": "lognormal", "mu": -2.0, "sigma": 0.3},
        {"key": "initial.dtheta", "dist": "grid", "values": [0.0, 0.1]},
    ],
}


def _values(x64: bool) -> dict[str, np.ndarray]:
    with jax.enable_x64(x64):
        spec = spec_from_table(TABLE, "draws.toml", "configs")
        idx = np.arange(spec.n_total)
        return DrawTable(spec).values(idx)


def test_float64_draws_equal_float32_draws_to_float32_rounding():
    v32, v64 = _values(False), _values(True)
    assert set(v32) == set(v64)
    for k in v32:
        assert v32[k].dtype == np.float32 and v64[k].dtype == np.float64, k
        # float32 rounding of the value and of the arithmetic that maps the unit draw to it
        np.testing.assert_allclose(v64[k], v32[k].astype(np.float64), rtol=4e-7, atol=1e-7)
    np.testing.assert_array_equal(
        v64["uncertainty.mass_rel"].astype(np.float32), v32["uncertainty.mass_rel"]
    )
    assert set(v64["uncertainty.mass_rel"]) == {0.0, -0.1, 0.3}  # exact in float64
    assert set(v64["initial.dtheta"]) == {0.0, 0.1}
    t_on = v64["faults.0.t_on"]
    assert t_on.min() >= 4.0 and t_on.max() <= 10.0
    w = v64["faults.0.w_a"]
    assert w.min() >= 0.1 and w.max() < 0.5
    # 600 draws: the uniform's mean and the choice's frequencies are those of the distribution
    assert abs(w.mean() - 0.3) < 4 * 0.4 / np.sqrt(12 * 600)
    assert abs(np.mean(v64["uncertainty.mass_rel"] == -0.1) - 0.5) < 4 * 0.5 / np.sqrt(600)
