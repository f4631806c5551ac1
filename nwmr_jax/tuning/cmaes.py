"""CMA-ES over the tuned gains (`optimizer.name = "cmaes"`), a generation as jitted batches,
with IPOP restarts (`optimizer.restarts`).

The library is `cmaes` (CyberAgent AI Lab, MIT, pure NumPy, ask/tell, actively maintained,
a few hundred lines): it installs with this project's jax and numpy, where evosax 0.3 pulls
its own jax-ecosystem pins (flax/chex) and `cma` (pycma) is a large package whose extras we
would not use. The search proposes on the host (a few microseconds per candidate); what
costs is the objective, and `population_size(spec)` candidates x draws are evaluated as ONE
jitted batch: `jax.vmap` of the objective over the candidates (the objective itself vmaps
over the draws, which stay sharded over the local devices, so it runs on every device). A
restart's larger population is evaluated as several such batches of the same compiled
program, so a restart compiles nothing.

The search runs in the optimizer's unconstrained coordinates z (`param.Transform`: log /
scaled-sigmoid of each gain), from T^-1(start) with step `optimizer.sigma`; every candidate
is T(z), inside its box by construction. A candidate whose batch diverges (objective not
finite) is rejected: it is told +inf, so it ranks last. The search's random numbers come
from `optimizer.seed` (restart r: the seed sequence (seed, r)), never from the draws' seed,
so re-seeding the search leaves the objective as it is.

Restarts (IPOP, Auger & Hansen 2005): when a run stalls (the best objective of the run
improved by less than `optimizer.tol` over `optimizer.window` generations, or the library's
own stopping rules: a flat fitness history, a step below its tolerance, a covariance
condition above 1e14), the search starts again from the start with the population doubled,
up to `optimizer.restarts` times, while the budget leaves room for a generation.

history.csv has a row per generation (step 0: the start alone): the generation's best and
mean (finite candidates), the best candidate's gains and terms, `restart` (0: the first
run), `population`, the number rejected, and the running cost (`ledger.Ledger`).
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
from .ledger import Ledger
from .objective import Batch, make_objective
from .param import make_transform
from .spec import TuneSpec
from .stopping import converged


def population_size(spec: TuneSpec) -> int:
    """`optimizer.population`, or CMA-ES's default 4 + floor(3 ln n)."""
    n = len(spec.gains)
    return spec.settings.population or 4 + int(3 * math.log(n))


def run_seed(seed: int, restart: int) -> int:
    """The search seed of run `restart` (0: the first) from `optimizer.seed`."""
    return int(np.random.SeedSequence([seed, restart]).generate_state(1)[0])


def make_population_value(spec: TuneSpec, batch: Batch, mesh) -> Callable:
    """jit of `J` vmapped over candidates: `(x[P, n], values, mask) -> (J[P], (terms, n_div))`."""
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    J = jax.vmap(make_objective(spec), in_axes=(0, None, None))
    if not spec.sweep.draws:
        return jax.jit(J)
    shard = {k: row for k in batch.values}
    return jax.jit(J, in_shardings=(rep, shard, row), out_shardings=rep)


def scale_of(opt) -> np.ndarray:
    """sigma B D of a CMA state (C = B D^2 B^T): z = mean + scale @ y with y ~ N(0, I).

    The library keeps sigma and C private (`_sigma`, `_eigen_decomposition`), and has no
    public accessor; the polish needs them."""
    B, D = opt._eigen_decomposition()
    return float(opt._sigma) * (B * D[None, :])


def search(
    spec: TuneSpec,
    batch: Batch,
    mesh,
    progress: bool = False,
    value=None,
    on_accept=None,
    ledger: Ledger | None = None,
    reserve: tuple[float, int] = (0.0, 0),
    first_step: int = 0,
) -> dict:
    """Run CMA-ES (and its restarts); the result dict of `loop.tune` (history, best, stop
    reason, ...) plus `best_z` and `scale` (sigma B D of the run that found the best), which
    the polish starts from.

    value: the population objective (default `make_population_value`, compiled here).
    ledger: the tune's running cost (default: a new one with the spec's caps). reserve:
    (forward-equivalents, rows) the search leaves for a later phase (the polish).
    first_step: the history's step of its first row (a search after an earlier phase).
    """
    from cmaes import CMA  # deferred: only a cmaes tune needs it

    dtype = float_dtype()
    s = spec.settings
    ledger = ledger or Ledger(s.budget, s.steps)
    pop0 = population_size(spec)
    t0 = time.perf_counter()
    transform = make_transform(spec.gains, dtype)
    to_x = jax.jit(jax.vmap(transform.forward))
    start = np.asarray([g.start for g in spec.gains], np.float64)
    probe = jnp.zeros((pop0, len(start)), dtype)
    if value is None:
        value = make_population_value(spec, batch, mesh)
        value = value.lower(probe, batch.values, batch.mask).compile()
    compile_s = time.perf_counter() - t0
    z0 = transform.inverse(start)
    slack_fe, slack_rows = reserve

    def evaluate(zs, xs):
        """The objective of every candidate, in batches of the compiled population."""
        out_j, out_terms, out_div = [], [], []
        for i in range(0, len(xs), pop0):
            part = xs[i : i + pop0]
            pad = pop0 - len(part)
            if pad:
                part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
            j, (terms, n_div) = value(jnp.asarray(part, dtype), batch.values, batch.mask)
            keep = pop0 - pad
            out_j.append(np.asarray(j, np.float64)[:keep])
            out_terms.append({m: np.asarray(v)[:keep] for m, v in terms.items()})
            out_div.append(np.asarray(n_div)[:keep])
        terms = {m: np.concatenate([t[m] for t in out_terms]) for m in out_terms[0]}
        return np.concatenate(out_j), terms, np.concatenate(out_div)

    rows, rejected = [], []
    best, best_z, best_run, best_scale = None, z0, -1, None
    stop, restart, pop = "steps", 0, pop0
    opt = CMA(mean=z0, sigma=s.sigma, population_size=pop, seed=run_seed(s.seed, 0))
    run_bests: list[float] = []
    total = s.steps if s.steps else None
    bar = progress_bar(progress, (total or 0) + 1, "tune", "step")
    t_run = time.perf_counter()
    gen = 0
    while True:
        if gen:
            if reason := ledger.refusal(pop, slack=slack_fe, slack_rows=slack_rows):
                stop = reason
                break
            zs = np.stack([opt.ask() for _ in range(pop)])
            xs = np.asarray(to_x(jnp.asarray(zs, dtype)), np.float64)
        else:  # the start itself, as a gradient method's step 0
            zs, xs = z0[None], start[None]
        j, terms, n_div = evaluate(zs, xs)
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
        cost = ledger.charge(f"cmaes.{restart}" if restart else "cmaes", candidates=len(j))
        row = {
            "step": first_step + gen,
            "phase": "cmaes",
            "restart": restart,
            "population": len(j),
            "objective": float(j[i]),
            "mean": float(np.mean(j[ok])) if ok.any() else math.nan,
            **{k: float(v) for k, v in zip(spec.keys, xs[i], strict=True)},
            "accepted": bool(ok[i]),
            "n_rejected": 0 if gen == 0 else int(np.sum(~ok)),
            "n_diverged": int(n_div[i]),
            **cost,
            # a diverged candidate's terms are its frozen sums: NaN (the step is rejected)
            **{f"term.{m}": math.nan if int(n_div[i]) else float(v[i]) for m, v in terms.items()},
        }
        rows.append(row)
        if not ok.any():
            rejected.append(gen)
        elif best is None or row["objective"] < best["objective"]:
            best, best_z, best_run = row, zs[i], restart
            if on_accept is not None:
                on_accept(row["step"], best, rows)
        run_bests.append(min(run_bests[-1], row["objective"]) if run_bests else row["objective"])
        if bar is not None:
            bar.set_postfix_str(f"J={row['objective']:.5g} best={best['objective']:.5g}", False)
            bar.update(1)
        gen += 1
        # the library's own stopping rules count where a stall means something: tol > 0, or
        # a restart to start (tol = 0 without restarts runs to the caps, as documented)
        done = s.tol > 0 or s.restarts > restart
        if gen > 1 and (converged(run_bests, s.tol, s.window) or (done and opt.should_stop())):
            if best_run == restart:  # the polish starts from this run's final sigma and C
                best_scale = scale_of(opt)
            if restart >= s.restarts:
                stop = "converged"
                break
            restart, pop = restart + 1, 2 * pop
            opt = CMA(mean=z0, sigma=s.sigma, population_size=pop, seed=run_seed(s.seed, restart))
            run_bests = []
    if bar is not None:
        bar.close()
    if best_run == restart and gen > 1:
        best_scale = scale_of(opt)
    if best_scale is None:  # the start was the best: the initial step, isotropic
        best_scale = s.sigma * np.eye(len(z0))
    return {
        "history": rows,
        "rejected": rejected,
        "stopped_early": stop == "converged",
        "stop_reason": stop,
        "gradient": None,
        "population": pop0,
        "restarts": restart,
        "initial": rows[0],
        "best": best,
        "best_z": np.asarray(best_z, np.float64),
        "scale": best_scale,
        "evaluations": int(sum(r["population"] for r in rows)),
        "compile_s": compile_s,
        "run_s": time.perf_counter() - t_run,
        "devices": [str(d) for d in mesh.devices.flat],
    }
