# %% [markdown]
# # A gradient and a small tune
#
# The closed loop is differentiable in every leaf: `with_leaf` turns a gain into an argument
# of a JAX function, and `jax.grad` / `jax.jvp` go through the whole rollout. Then a few
# optimizer steps of `nw.tune` on a robust objective (the mean over drawn faults).
# The tune spec's base is a committed config (`nw.shipped_dir`: wherever nwmr_jax is
# installed), so this runs from any directory.

# %%
import os

import jax
import numpy as np

import nwmr_jax as nw

STEPS = int(os.environ.get("NWMR_EXAMPLES_STEPS", "8"))

# %% [markdown]
# d pos_ise / d k_y for Kanayama on the kinematic plant, checked against a central difference.

# %%
p = nw.scenario("kanayama", {"initial.dy": 0.3})
rollout = jax.jit(nw.make_rollout(nw.sim_spec("kanayama", horizon=6.0)))


def cost(k_y):
    return rollout(nw.with_leaf(p, "gains.k_y", k_y))[0]["pos_ise"]


g = jax.grad(cost)(10.0)
h = 1e-2
fd = (cost(10.0 + h) - cost(10.0 - h)) / (2 * h)
print(f"d pos_ise / d k_y = {float(g):.6g}  (central difference {float(fd):.6g})")

# %% [markdown]
# A tune spec as a table (the same keys as `tunes/*.toml`): two outer-loop gains of
# `kanayama_pi` against a drawn loss of angular velocity.

# %%
spec = nw.load_tune_spec(
    {
        "base": str(nw.shipped_dir("configs") / "figure8_faults.toml"),
        "scheme": "kanayama_pi",
        "n_draws": 4,
        "override": {"sim": {"horizon": 8.0}},
        "gain": [{"key": "gains.kinematic.k_y"}, {"key": "gains.kinematic.k_theta"}],
        "objective": {"pos_ise": 1.0, "effort": 1e-5},
        "optimizer": {"name": "adam", "learning_rate": 0.1, "steps": STEPS},
        "draw": [{"key": "faults.0.w_a", "dist": "uniform", "low": 0.1, "high": 0.5}],
    }
)
result = nw.tune(spec, progress=False)
first, best = result["initial"], result["best"]
print(f"objective {first['objective']:.5g} -> {best['objective']:.5g} at step {best['step']}")
print({k: round(best[k], 3) for k in spec.keys})
assert np.isfinite(best["objective"]) and best["objective"] <= first["objective"]
