"""`nwmr bench`'s NumPy peer is the same closed loop as the JAX `kanayama_pi` (float64)."""

from __future__ import annotations

import jax
import numpy as np

from nwmr_jax import bench, config
from nwmr_jax.batching import batched_rollout, batched_scenario


def test_numpy_peer_equals_jax_rollout():
    steps, n = 300, 4
    table = bench.bench_table("kanayama_pi", steps)
    table["faults"][0]["t_on"] = 0.1234  # window edges inside the horizon, between instants
    table["disturbances"][0]["t_off"] = 0.2005
    cfg = config.from_table(table, "<bench>")
    vals = bench.draws(n, np.float64)
    want = bench.numpy_kanayama_pi(cfg, vals, steps)
    mesh = jax.sharding.Mesh(np.array(jax.local_devices()[:1]), ("batch",))
    got = batched_rollout(cfg, bench.DRAWN, mesh)(batched_scenario(cfg.scenario, vals))
    assert not np.asarray(got["diverged"]).any()
    for name, value in want.items():
        np.testing.assert_allclose(np.asarray(got[name]), value, rtol=1e-9, err_msg=name)
    # the drawn fault acted: the largest omega fault changes the heading error
    assert want["theta_e_iae"][-1] != want["theta_e_iae"][0]


def test_best_time_warms_up_then_times_the_fastest():
    """One untimed warm-up call, then up to `repeats` timed calls; a spent budget stops after
    the first timed call. (Counts calls; no assertion on a duration.)"""
    calls = []
    t = bench.best_time(lambda: calls.append(1), repeats=3, budget_s=float("inf"))
    assert len(calls) == 4 and t >= 0.0
    calls.clear()
    bench.best_time(lambda: calls.append(1), repeats=3, budget_s=0.0)
    assert len(calls) == 2
