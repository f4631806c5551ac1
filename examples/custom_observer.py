# ---
# jupyter:
#   jupytext:
#     formats: py:percent
# ---

# %% [markdown]
# # A new observer in an existing scheme
#
# `kanayama_smc_eso` (section 3.3) is a cascade: the IFO-compensated Kanayama law, the
# PI-surface SMC (3.54) inner loop, and two observers, the IFO (2.37) for the velocity faults
# and the fal-ESO (2.50) for the lumped disturbance the SMC cancels. Here we write a *linear*
# ESO (Gao 2003, both poles of each channel at -omega_o) as an `Observer` and put it in the
# ESO's place: one argument of `cascade`. Then we run both schemes on a short piece of
# chapter 3.3's case 2 (figure-eight, velocity fault, disturbance (3.78)).

# %%
import tomllib
from typing import NamedTuple

import jax
from jax import Array

from nwmr_jax import config
from nwmr_jax.controllers.pi_smc import PI_SMC
from nwmr_jax.observers import Observer, ifo
from nwmr_jax.params import leaf, pytree_dataclass
from nwmr_jax.reproduce import config_dir
from nwmr_jax.schemes import register
from nwmr_jax.schemes.cascade import cascade
from nwmr_jax.schemes.common import KANAYAMA
from nwmr_jax.sim import make_rollout

# %% [markdown]
# ## The observer: parameters, state, and three functions
#
# `init(params, ctx)`, `estimate(params, state, ctx) -> dict`, `update(params, state, ctx,
# cmd)`. `ctx` carries the nominal model, the measurement and dt; `cmd` the applied inputs.
# The estimate names are the simulator's (`v`, `w`, `Dv`, `Dw`), so the SMC reads `Dv`, `Dw`
# and the run records each beside its truth.


# %%
@pytree_dataclass
class LESOParams:
    """Linear ESO bandwidths: a double pole at -omega_o per channel."""

    omega_v: float = leaf(60.0, "bandwidth of the v channel", gt=0, unit="rad/s")
    omega_w: float = leaf(60.0, "bandwidth of the omega channel", gt=0, unit="rad/s")


class LESOState(NamedTuple):
    v: Array
    w: Array
    Dv: Array
    Dw: Array


def leso_init(p, ctx):
    zero = 0.0 * ctx.meas.v
    return LESOState(ctx.meas.v + zero, ctx.meas.w + zero, zero, zero)


def leso_estimate(p, s, ctx):
    return {"v": s.v, "w": s.w, "Dv": s.Dv, "Dw": s.Dw}


def leso_update(p, s, ctx, cmd):
    """v_hat' = k1 u1 + k2 v + D_hat + 2 w_o (v - v_hat), D_hat' = w_o^2 (v - v_hat)."""
    k1, k2, k3, k4 = ctx.model.coefficients()
    m, dt = ctx.meas, ctx.dt
    ev, ew = m.v - s.v, m.w - s.w
    return LESOState(
        s.v + dt * (k1 * cmd.u1 + k2 * m.v + s.Dv + 2.0 * p.omega_v * ev),
        s.w + dt * (k3 * cmd.u2 + k4 * m.w + s.Dw + 2.0 * p.omega_w * ew),
        s.Dv + dt * p.omega_v**2 * ev,
        s.Dw + dt * p.omega_w**2 * ew,
    )


LESO = Observer(leso_init, leso_estimate, leso_update, LESOParams, ("v", "w", "Dv", "Dw"))

# %% [markdown]
# ## The scheme: kanayama_smc_eso with the linear ESO
#
# The gains class (`kinematic`, `observer`, `eso`, `compensate`, `smc`) is built from the
# parts, so the new scheme's gains have their keys and docs like any built-in one.

# %%
scheme = register(
    cascade(
        KANAYAMA,
        PI_SMC,
        {"observer": ifo.IFO, "eso": LESO},
        inner_key="smc",
        name="kanayama_smc_leso",
        doc="kanayama_smc_eso with a linear ESO in place of the fal-ESO",
    )
)
print(scheme.gains())

# %% [markdown]
# ## A short run of both
#
# Chapter 3.3's case 2 config, 12 s (the fault acts from 10 s), float32.

# %%
with open(config_dir() / "ch3_3_case2.toml", "rb") as f:
    table = tomllib.load(f)
table["sim"]["horizon"] = 12.0


def run(name: str) -> dict:
    cfg = config.from_table({**table, "scheme": name}, f"<{name}>")
    metrics, _ = jax.jit(make_rollout(cfg.spec))(cfg.scenario)
    return {k: float(v) for k, v in metrics.items()}


rows = {name: run(name) for name in ("kanayama_smc_eso", "kanayama_smc_leso")}
print(f"{'metric':<14}" + "".join(f"{n:>20}" for n in rows))
for k in ("pos_rmse", "pos_max", "effort", "Dv_est_rms", "Dw_est_rms", "dv_est_rms"):
    print(f"{k:<14}" + "".join(f"{r[k]:>20.4g}" for r in rows.values()))
assert all(r["diverged"] == 0.0 for r in rows.values())
