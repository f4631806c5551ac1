"""CMA-ES over the tuned gains (`optimizer.name = "cmaes"`), a generation as one jitted batch.

The library is `cmaes` (CyberAgent AI Lab, MIT, pure NumPy, ask/tell, actively maintained,
a few hundred lines): it installs with this project's jax and numpy, where evosax 0.3 pulls
its own jax-ecosystem pins (flax/chex) and `cma` (pycma) is a large package whose extras we
would not use. The search proposes on the host (a few microseconds per candidate); what
costs is the objective, and a whole generation's candidates x draws is evaluated as ONE
jitted batch: `jax.vmap` of the objective over the candidates (the objective itself vmaps
over the draws, which stay sharded over the local devices, so it runs on every device).

The search runs in the optimizer's unconstrained coordinates z (`param.Transform`: log /
scaled-sigmoid of each gain), from T^-1(start) with step `optimizer.sigma`; every candidate
is T(z), inside its box by construction. A candidate whose batch diverges (objective not
finite) is rejected: it is told +inf, so it ranks last. history.csv has a row per
generation (step 0: the start alone): the generation's best and mean (finite candidates),
the best candidate's gains and terms, the number rejected, and the objective evaluations so
far. Stops on `optimizer.steps` generations or on convergence (`optimizer.tol` over
`optimizer.window` generations).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..dtype import float_dtype
from ..progress import bar as progress_bar
from ..specs import ConfigError
from .objective import Batch, make_objective
from .param import make_transform
from .spec import TuneSpec
from .stopping import converged


def population_size(spec: TuneSpec) -> int:
    """`optimizer.population`, or CMA-ES's default 4 + floor(3 ln n)."""
    n = len(spec.gains)
    return spec.settings.population or 4 + int(3 * math.log(n))


def make_population_value(spec: TuneSpec, batch: Batch, mesh) -> Callable:
    """jit of `J` vmapped over candidates: `(x[P, n], values, mask) -> (J[P], (terms, n_div))`."""
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    J = jax.vmap(make_objective(spec), in_axes=(0, None, None))
    if not spec.sweep.draws:
        return jax.jit(J)
    shard = {k: row for k in batch.values}
    return jax.jit(J, in_shardings=(rep, shard, row), out_shardings=rep)


def search(
    spec: TuneSpec, batch: Batch, mesh, progress: bool = False, value=None, on_accept=None
) -> dict:
    """Run CMA-ES; the result dict of `loop.tune` (history, best, stop reason, ...).

    value: the population objective (default `make_population_value`, compiled here)."""
    from cmaes import CMA

    dtype = float_dtype()
    s = spec.settings
    pop = population_size(spec)
    t0 = time.perf_counter()
    transform = make_transform(spec.gains, dtype)
    to_x = jax.jit(jax.vmap(transform.forward))
    start = np.asarray([g.start for g in spec.gains], np.float64)
    probe = jnp.zeros((pop, len(start)), dtype)
    if value is None:
        value = make_population_value(spec, batch, mesh)
        value = value.lower(probe, batch.values, batch.mask).compile()
    compile_s = time.perf_counter() - t0
    z0 = transform.inverse(start)
    opt = CMA(mean=z0, sigma=s.sigma, population_size=pop, seed=spec.sweep.settings.seed)
    rows, bests, rejected = [], [], []
    best, stop, evals = None, "steps", 0
    bar = progress_bar(progress, s.steps + 1, "tune", "step")
    t_run = time.perf_counter()
    for gen in range(s.steps + 1):
        if gen == 0:  # the start itself (padded to the compiled population), as adam's step 0
            zs = np.repeat(z0[None], pop, axis=0)
            xs = np.repeat(start[None], pop, axis=0)
        else:
            zs = np.stack([opt.ask() for _ in range(pop)])
            xs = np.asarray(to_x(jnp.asarray(zs, dtype)), np.float64)
        j, (terms, n_div) = value(jnp.asarray(xs, dtype), batch.values, batch.mask)
        j = np.asarray(j, np.float64)
        evals += 1 if gen == 0 else pop
        ok = np.isfinite(j)
        if gen == 0 and not ok[0]:
            if bar is not None:
                bar.close()
            raise ConfigError(
                f"{spec.source}: the objective at the start gains is not finite "
                f"({int(n_div[0])} of {batch.n} draws diverged): start from gains that keep "
                "every draw bounded (override.gains...)"
            )
        if gen:
            opt.tell([(z, float(v) if f else math.inf) for z, v, f in zip(zs, j, ok, strict=True)])
        i = int(np.argmin(np.where(ok, j, np.inf))) if ok.any() else 0
        row = {
            "step": gen,
            "phase": "cmaes",
            "objective": float(j[i]),
            "mean": float(np.mean(j[ok])) if ok.any() else math.nan,
            **{k: float(v) for k, v in zip(spec.keys, xs[i], strict=True)},
            "accepted": bool(ok[i]),
            "n_rejected": 0 if gen == 0 else int(np.sum(~ok)),
            "n_diverged": int(np.asarray(n_div)[i]),
            "evaluations": evals,
            "wall_s": time.perf_counter() - t_run,
            # a diverged candidate's terms are its frozen sums: NaN (the step is rejected)
            **{
                f"term.{m}": math.nan if int(np.asarray(n_div)[i]) else float(np.asarray(v)[i])
                for m, v in terms.items()
            },
        }
        rows.append(row)
        if not ok.any():
            rejected.append(gen)
        elif best is None or row["objective"] < best["objective"]:
            best = row
            if on_accept is not None:
                on_accept(row["step"], best, rows)
        bests.append(best["objective"])
        if bar is not None:
            bar.set_postfix_str(f"J={row['objective']:.5g} best={best['objective']:.5g}", False)
            bar.update(1)
        if converged(bests, s.tol, s.window):
            stop = "converged"
            break
    if bar is not None:
        bar.close()
    return {
        "history": rows,
        "rejected": rejected,
        "stopped_early": len(rows) < s.steps + 1,
        "stop_reason": stop,
        "gradient": None,
        "population": pop,
        "initial": rows[0],
        "best": best,
        "evaluations": evals,
        "compile_s": compile_s,
        "run_s": time.perf_counter() - t_run,
        "devices": [str(d) for d in mesh.devices.flat],
    }
