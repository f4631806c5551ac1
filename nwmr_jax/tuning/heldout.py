"""The held-out proof of a tune: the start and the tuned gains on fresh draws, paired.

After tuning, `heldout_draws` new draws of the spec's [[draw]] distributions (seed
`heldout_seed`, another seed than the training draws: default seed + 1) are run with the
start gains and with the tuned gains, at the tune horizon (the spec's scenario) and at the
base scenario's own horizon (override.sim's horizon, dt and substeps dropped; skipped when
the spec does not change them). Each draw is run with both gain sets (common random
numbers), so the comparison is paired: per metric of the objective and for the objective
itself (the weighted sum per draw), the start and tuned mean and p95, the mean paired
difference tuned - start with its percentile-bootstrap CI, the relative change of the mean,
and the win rate P(tuned < start), as `stats.paired` computes them (a draw only one gain set
survived counts as a loss for the one that diverged).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
import pandas as pd

from .. import stats
from ..batching import batched_scenario, compile_batch, local_mesh
from ..diverged import masked
from ..draws import DrawTable
from ..sweep_spec import noise_keys, noise_values, with_noise
from .objective import rollout_spec
from .param import set_gains
from .spec import TuneSpec

N_BOOT = 400


def heldout_sweep(spec: TuneSpec):
    """The held-out draws: the spec's draws with n_draws = heldout_draws, seed = heldout_seed."""
    st = dataclasses.replace(
        spec.sweep.settings, n_draws=spec.heldout_draws, seed=spec.heldout_seed
    )
    return dataclasses.replace(spec.sweep, settings=st)


def per_draw(cfg, keys, x, sweep, mesh) -> pd.DataFrame:
    """Every metric of every held-out draw of `cfg` at gains `x` (one jitted batch)."""
    n = sweep.n_total
    n_dev = mesh.devices.size
    idx = np.minimum(np.arange(n_dev * math.ceil(n / n_dev)), n - 1)
    vals = DrawTable(sweep).values(idx)
    # the held-out noise: the held-out seed, each draw its own stream (as a sweep's)
    cfg = with_noise(cfg, sweep.keys, sweep.settings.seed)
    vals.update(noise_values(cfg, idx))
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    on = {k: jax.device_put(v, row) for k, v in vals.items()}
    p = batched_scenario(set_gains(cfg.scenario, keys, [float(v) for v in x]), on)
    m = compile_batch(cfg, sweep.keys + noise_keys(cfg), mesh, p)(p)
    m = masked({k: np.asarray(v)[:n] for k, v in m.items()})  # diverged: NaN, not frozen sums
    return pd.DataFrame({"draw": np.arange(n), **m})


def heldout(spec: TuneSpec, x_start, x_tuned, mesh=None) -> pd.DataFrame:
    """heldout.csv: a row per horizon and quantity (the objective's metrics, the objective)."""
    if not spec.heldout_draws:
        return pd.DataFrame()
    mesh = mesh or local_mesh()
    sweep = heldout_sweep(spec)
    cases = [("tune", spec.config)]
    if spec.base_config is not None and spec.base_config.spec != spec.config.spec:
        cases.append(("base", spec.base_config))
    rows = []
    for where, cfg in cases:
        frames = {}
        asked = dataclasses.replace(cfg, spec=rollout_spec(spec, cfg))
        for name, x in (("tuned", x_tuned), ("start", x_start)):
            df = per_draw(asked, spec.keys, x, sweep, mesh)
            df["objective"] = sum(w * df[m] for m, w in spec.objective.items())
            cols = ["draw", "diverged", "objective", *spec.objective]
            frames[name] = df[cols].assign(scheme=name)
        both = pd.concat(frames.values(), ignore_index=True)
        pair = stats.paired(both, ["tuned", "start"], [], n_boot=N_BOOT, seed=spec.heldout_seed)
        for _, r in pair.iterrows():
            q = r["metric"]
            vals = {}
            for name, df in frames.items():
                ok = ~df["diverged"].to_numpy(bool)
                ps = stats.point_stats(df[q].to_numpy(np.float64)[ok])
                vals[name] = (ps["mean"], ps["p95"], int((~ok).sum()))
            (sm, sp, sd), (tm, tp, td) = vals["start"], vals["tuned"]
            rows.append(
                {
                    "horizon": where,
                    "horizon_s": cfg.spec.horizon,
                    "quantity": q,
                    "n_draws": sweep.n_total,
                    "start_mean": sm,
                    "tuned_mean": tm,
                    "change": (tm - sm) / sm if sm else math.nan,
                    "start_p95": sp,
                    "tuned_p95": tp,
                    "mean_diff": r["mean_diff"],
                    "mean_diff_ci_low": r["mean_diff_ci_low"],
                    "mean_diff_ci_high": r["mean_diff_ci_high"],
                    "win_rate": r["win_rate_a"],
                    "win_rate_ci_low": r["win_rate_ci_low"],
                    "win_rate_ci_high": r["win_rate_ci_high"],
                    "start_diverged": sd,
                    "tuned_diverged": td,
                }
            )
    return pd.DataFrame(rows)
