# %% [markdown]
# # A scenario in code and its figure
#
# Build the scenario of a scheme in Python (its default gains filled in), change a few keys by
# their dotted names, run it once and draw it. Every key, type and range is checked as in a
# config file (`nwmr keys` lists them). Runs from any directory (figures go to
# results/examples/ under it, or to $NWMR_EXAMPLES_OUT).

# %%
import os
from pathlib import Path

import nwmr_jax as nw

OUT = Path(os.environ.get("NWMR_EXAMPLES_OUT", "results/examples"))

# %% [markdown]
# Kanayama's law with a PI velocity loop, a fault observer and compensation, a 30 % loss of
# angular velocity from t = 4 s and an initial lateral offset of 0.3 m.

# %%
p = nw.scenario(
    "kanayama_pi_fo",
    {"gains.kinematic.k_x": 3.0, "initial.dy": 0.3},
    faults=[{"t_on": 4.0, "w_a": 0.3}],
)
print(p.gains.kinematic, p.faults[0].w_a)

# %% [markdown]
# A wrong value is one line naming the key, the value and what is allowed:

# %%
try:
    nw.scenario("kanayama_pi_fo", {"gains.kinematic.k_x": -1.0})
except nw.ConfigError as exc:
    print(exc)

# %% [markdown]
# One run, recorded: a dict of metrics and a DataFrame of the signals (estimates beside their
# truths).

# %%
res = nw.simulate(p, horizon=10.0)
print({k: round(res.metrics[k], 4) for k in ("pos_rmse", "pos_max", "effort")})
print(res.signals[["t", "x_e", "y_e", "dw_hat", "dw_true"]].iloc[::2000])

# %% [markdown]
# Change one gain and compare: `with_leaf` returns a new scenario.

# %%
q = nw.with_leaf(p, "gains.kinematic.k_y", 20.0)
print("k_y = 20:", round(nw.simulate(q, horizon=10.0).metrics["pos_rmse"], 4))

# %%
fig = res.figure("kanayama_pi_fo, 30 % loss of omega")  # a matplotlib Figure
OUT.mkdir(parents=True, exist_ok=True)
fig.savefig(OUT / "01_scenario.png", dpi=100)
print("wrote", OUT / "01_scenario.png")
