# %% [markdown]
# # Vmapping your own draws
#
# `nw.batch(p, {key: array})` puts one value per draw at the named leaves and returns the
# `in_axes` tree for `jax.vmap`: every other leaf stays unbatched and is computed once per
# step for all draws. Here: a grid of fault magnitudes times a grid of one gain, in one
# compiled call, and the map of the resulting error.

# %%
import os
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

import nwmr_jax as nw

OUT = Path(os.environ.get("NWMR_EXAMPLES_OUT", "results/examples"))

# %%
p = nw.scenario("kanayama_pi_fo", faults=[{"t_on": 2.0, "w_a": 0.3}])
w_a = np.linspace(0.0, 0.6, 7)  # fraction of omega lost
k_y = np.geomspace(2.5, 40.0, 9)  # lateral gain of the outer loop
W, K = np.meshgrid(w_a, k_y, indexing="ij")
pb, axes = nw.batch(p, {"faults.0.w_a": W.ravel(), "gains.kinematic.k_y": K.ravel()})
print(axes.faults[0].w_a, axes.gains.kinematic.k_y, axes.initial.dy)  # 0 0 None

# %%
rollout = nw.make_rollout(nw.sim_spec("kanayama_pi_fo", horizon=8.0))
metrics, _ = jax.jit(jax.vmap(rollout, in_axes=(axes,)))(pb)
rmse = np.asarray(metrics["pos_rmse"]).reshape(W.shape)
print("draws:", W.size, " worst pos_rmse:", rmse.max().round(4))

# %%
fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
im = ax.pcolormesh(np.log2(k_y), w_a, rmse, shading="nearest")
ax.set_xticks(np.log2(k_y[::2]), [f"{k:.3g}" for k in k_y[::2]])  # k_y on a log axis
ax.set(
    xlabel="lateral gain gains.kinematic.k_y [1/m^2] (log scale)",
    ylabel="fraction of omega lost, faults.0.w_a [1]",
    title=f"pos_rmse over {W.size} draws (8 s)",
)
fig.colorbar(im, label="pos_rmse [m]")
OUT.mkdir(parents=True, exist_ok=True)
fig.savefig(OUT / "03_batch.png", dpi=100)
print("wrote", OUT / "03_batch.png")
