"""Gain tuning by autodiff through the jitted closed loop, with optax (`nwmr tune`).

A tune spec (`tunes/*.toml`) names a base scenario, the gains to tune by their dotted key
paths ("gains.kinematic.k_x", "gains.inner.kp_v"), an objective and the optimizer:

    base = "../configs/figure8_faults.toml"    # relative to the spec, like a sweep's base
    scheme = "kanayama_pi"                     # default: the base config's scheme
    n_draws = 8                                # robust tuning: the mean over these draws
    seed = 0
    [override]                                 # merged into the base scenario
    sim.horizon = 20.0
    [[gain]]
    key = "gains.kinematic.k_x"
    high = 20.0                                # optional tuning box inside the key's range
    [objective]                                # weighted sum of differentiable metrics
    pos_ise = 1.0
    effort = 1e-5
    [optimizer]
    name = "lbfgs"                             # the default; or cmaes, adam, sgd, rmsprop
    budget = 600                               # forward-equivalents, the whole tune
    steps = 300                                # history rows, the whole tune
    seed = 0                                   # the search's seed (not the draws')
    [[draw]]                                   # the sweep draw syntax (sweep_spec.py)
    key = "initial.dy"
    dist = "uniform"
    low = -0.3
    high = 0.3

The objective is J(gains) = sum_m w_m mean_d m_d over the draws d (the base scenario alone
when there are no draws). Draws are validated and sampled as a sweep's (`sweep_spec`'s reader
builds the configs, checks supports against key ranges and the config cross-rules, and
`draws.DrawTable` gives the common random numbers keyed by (seed, replicate, key)), so a tune spec's
draws are exactly the first `n_draws` draws of a sweep with the same seed and draws. Only
integral metrics are accepted (*_ise, *_iae, *_mse, *_mae, *_rmse, effort, *_est_rms): a
maximum (*_max, *_est_peak) has a gradient at one sample only and a detection delay is
piecewise constant in the gains, so they are rejected when the spec is read.

Parametrization: the optimizer moves z in R^n, gain i is x_i = T_i(z_i), one of
    lower bound lo only (gt or ge, e.g. gt = 0):  x = lo + exp(z)          (log)
    upper bound hi only:                           x = hi - exp(z)
    both bounds:                                   x = lo + (hi - lo) sigmoid(z)   (scaled sigmoid)
    no bound:                                      x = z
where [lo, hi] is the key's allowed range (params.leaf) narrowed by the gain's optional
`low` / `high`. The result is clipped to the closed interval the range allows (an open end
moved inwards by one normal-float step), so every value, also at z = +-1e4, is a valid config
value; a start on a bound (log or logit infinite) is rejected. A learning rate is thus a step
in log-gain (0.05: about 5 % per step for a one-sided gain).

Optimizers (docs/tuning.md): "auto" (the default, `loop.choose`: L-BFGS where a gradient
costs at most 1.25 n forward passes for n gains (the dearer of its flops and time ratios),
CMA-ES on what it leaves, else CMA-ES and the polish; what `nwmr bench --tune`'s race says),
CMA-ES (`cmaes.py`, a generation as one jitted batch, IPOP restarts with
`optimizer.restarts`, then the L-BFGS polish on `optimizer.polish` of the budget), L-BFGS
itself (`lbfgs.py`: optax's direction, a host line search that accepts only decreases), and
adam / sgd / rmsprop, with gradients by forward mode or checkpointed reverse mode
(`gradients.py`, `optimizer.gradient`). One `ledger.Ledger` counts a tune's cost across its
phases in forward-equivalents (a candidate's objective 1, a gradient its measured cost) and
caps it: `optimizer.budget` and `optimizer.steps` are the whole tune's. Every method stops
on those caps or on convergence (`optimizer.tol` over `optimizer.window`), and every tune
ends with the held-out check (`heldout.py`: `heldout_draws` fresh draws at the tune and the
base horizon, start vs tuned, paired).

The gradient loop: the jitted value and gradient of the batched objective in physical gains
is compiled once (the batch axis sharded over the local devices, padded to a multiple of
their number and masked; `nwmr tune` asks for one CPU device unless --devices says more,
since a small batch's gradient is bound by the per-step cost, not by the batch width); the
chain rule through T and the optax update are a second, tiny jitted function. A draw that
diverges makes J non-finite; such a step (or one with a non-finite gradient) is rejected:
the accepted gains and the optimizer state stay as they were, the trial point moves halfway
back to the accepted gains, and it is reported. Tuning stops after `optimizer.max_retries`
consecutive rejections. The tuned gains are those of the lowest objective evaluated (the
last update's point is evaluated too).
"""

from __future__ import annotations

from .gradients import FORWARD_MAX_GAINS, SEGMENT_STEPS, gradient_mode, make_value_and_grad
from .ledger import Ledger
from .loop import TuneState, evaluate, init_state, make_optimizer, make_update, tune
from .objective import Batch, make_batch, make_objective, make_value
from .output import dumps_toml, spent_line, tuned_table, write_outputs, write_tuned
from .param import Transform, make_transform, set_gains
from .spec import (
    GAIN_KEYS,
    GRADIENTS,
    MAX_BATCH,
    OPTIMIZER_KEYS,
    OPTIMIZERS,
    SPEC_KEYS,
    Gain,
    OptimizerSettings,
    TuneSettings,
    TuneSpec,
    differentiable,
    leaf_value,
    load_spec,
    metric_names,
    spec_from_table,
)

__all__ = [
    "Batch",
    "FORWARD_MAX_GAINS",
    "GRADIENTS",
    "SEGMENT_STEPS",
    "GAIN_KEYS",
    "Gain",
    "Ledger",
    "MAX_BATCH",
    "OPTIMIZERS",
    "OPTIMIZER_KEYS",
    "OptimizerSettings",
    "SPEC_KEYS",
    "Transform",
    "TuneSettings",
    "TuneSpec",
    "TuneState",
    "differentiable",
    "dumps_toml",
    "evaluate",
    "gradient_mode",
    "init_state",
    "leaf_value",
    "load_spec",
    "make_batch",
    "make_objective",
    "make_optimizer",
    "make_transform",
    "make_update",
    "make_value",
    "make_value_and_grad",
    "metric_names",
    "set_gains",
    "spec_from_table",
    "spent_line",
    "tune",
    "tuned_table",
    "write_outputs",
    "write_tuned",
]
