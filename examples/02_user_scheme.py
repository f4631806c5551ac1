# %% [markdown]
# # A scheme of your own, compared with a built-in one over many draws
#
# A scheme is an `(init, step)` pair over its gains (a parameter dataclass whose fields carry
# a default, a doc and a range), registered under a name. Once registered it is a scheme like
# the built-in ones: configs, sweeps, tunes and `nwmr run --plugin FILE` take it.

# %%
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

import nwmr_jax as nw

OUT = Path(os.environ.get("NWMR_EXAMPLES_OUT", "results/examples"))
N_DRAWS = int(os.environ.get("NWMR_EXAMPLES_DRAWS", "256"))


# %% [markdown]
# Kanayama's law (2.6) with the position errors saturated by tanh, so that a large initial
# offset does not ask for a large velocity (the user-defined scheme: 26 lines, 20 of them
# not blank).


# %%
@nw.pytree_dataclass
class TanhGains:
    k_x: float = nw.leaf(2.0, "longitudinal gain", gt=0, unit="1/s")
    k_y: float = nw.leaf(10.0, "lateral gain", gt=0, unit="1/m^2")
    k_theta: float = nw.leaf(4.0, "heading gain", gt=0, unit="1/s")
    e_sat: float = nw.leaf(0.2, "error at which the tanh saturates", gt=0, unit="m")


def init(gains, ctx):
    return ()  # no controller state


def step(g, cstate, ctx):  # ctx: nominal model, limits, measurement, reference, t, dt
    m, ref = ctx.meas, ctx.ref
    x_e, y_e, th_e = nw.tracking_error(m.x, m.y, m.theta, ref.x, ref.y, ref.theta)
    sx, sy = g.e_sat * jnp.tanh(x_e / g.e_sat), g.e_sat * jnp.tanh(y_e / g.e_sat)
    v = ref.v * jnp.cos(th_e) + g.k_x * sx
    w = ref.w + g.k_y * ref.v * sy + g.k_theta * jnp.sin(th_e)
    v, w = ctx.limits.clip(v, w)
    return cstate, nw.Command(v, w, v, w), {}  # kinematic plant: u = (v, omega)


nw.register(
    nw.Scheme("kanayama_tanh", "kinematic", TanhGains, init, step, "Kanayama (2.6), tanh errors"),
    overwrite=True,  # re-running the cell replaces it
)

# %% [markdown]
# The contract every built-in scheme passes (compiles once under jit + vmap, finite metrics,
# a finite gradient, documented gains):

# %%
report = nw.check_scheme("kanayama_tanh")
print(report["compiles"], report["finite"], report["gain"], f"{report['grad']:.3g}")

# %% [markdown]
# The same draws (initial pose offsets) for both schemes, one `jit(vmap)` per scheme, the
# metrics of every draw in one DataFrame.

# %%
rng = np.random.default_rng(0)
draws = {
    "initial.dx": rng.uniform(-1.0, 1.0, N_DRAWS),
    "initial.dy": rng.uniform(-1.0, 1.0, N_DRAWS),
    "initial.dtheta": rng.uniform(-1.0, 1.0, N_DRAWS),
}
frames = []
for name in ("kanayama", "kanayama_tanh"):
    pb, axes = nw.batch(nw.scenario(name), draws)
    rollout = nw.make_rollout(nw.sim_spec(name, horizon=10.0))
    m, _ = jax.jit(jax.vmap(rollout, in_axes=(axes,)))(pb)
    frames.append(pd.DataFrame({k: np.asarray(v) for k, v in m.items()}).assign(scheme=name))
table = pd.concat(frames, ignore_index=True)
summary = table.groupby("scheme")[["pos_iae", "pos_max", "effort", "diverged"]].mean()
print(summary)

# %%
fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
for name, d in table.groupby("scheme"):
    x = np.sort(d.pos_iae.to_numpy())
    ax.step(x, np.arange(1, len(x) + 1) / len(x), where="post", label=name)
ax.set(xlabel="pos_iae [m s]", ylabel="fraction of draws", title=f"{N_DRAWS} initial offsets")
ax.legend()
OUT.mkdir(parents=True, exist_ok=True)
fig.savefig(OUT / "02_user_scheme.png", dpi=100)
print("wrote", OUT / "02_user_scheme.png")
