"""The loop: optax updates in the unconstrained coordinates, rejected steps, the best gains."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..batch import local_mesh
from ..config import RunConfig
from ..dtype import float_dtype
from ..progress import bar as progress_bar
from ..specs import ConfigError
from .cmaes import search
from .gradients import gradient_mode, make_value_and_grad
from .objective import make_batch
from .param import Transform, make_transform
from .spec import OptimizerSettings, TuneSpec, leaf_value
from .stopping import converged

# --- the optimizer step --------------------------------------------------------------------


class TuneState(NamedTuple):
    z: jax.Array  # the trial point (evaluated next)
    opt: Any  # the optax state
    z_good: jax.Array  # the accepted point the trial point came from
    fails: jax.Array  # consecutive rejected steps


def make_optimizer(name: str, s: OptimizerSettings):
    import optax

    if name == "adam":
        tx = optax.adam(s.learning_rate)
    elif name == "sgd":
        tx = optax.sgd(s.learning_rate, momentum=s.momentum or None)
    else:
        tx = optax.rmsprop(s.learning_rate)
    return optax.chain(optax.clip_by_global_norm(s.clip), tx) if s.clip > 0 else tx


def init_state(tx, z0: jax.Array) -> TuneState:
    return TuneState(z0, tx.init(z0), z0, jnp.zeros((), jnp.int32))


def make_update(tx, transform: Transform) -> Callable:
    """`update(state, value, grad_x) -> (state, grad_z, ok)`, the chain rule through T and
    the optax update; a non-finite value or gradient leaves the accepted gains and the
    optimizer state unchanged and moves the trial point halfway back to the accepted one."""

    def update(state: TuneState, value, grad_x):
        z = state.z
        _, dxdz = jax.jvp(transform.forward, (z,), (jnp.ones_like(z),))
        gz = grad_x * dxdz
        ok = jnp.isfinite(value) & jnp.all(jnp.isfinite(gz))
        safe = jnp.where(ok, gz, 0.0)
        upd, opt = tx.update(safe, state.opt, z)
        z_next = jnp.where(ok, z + upd, 0.5 * (z + state.z_good))
        opt = jax.tree.map(lambda new, old: jnp.where(ok, new, old), opt, state.opt)
        z_good = jnp.where(ok, z, state.z_good)
        fails = jnp.where(ok, 0, state.fails + 1)
        return TuneState(z_next, opt, z_good, fails), gz, ok

    return jax.jit(update)


# --- the loop ------------------------------------------------------------------------------


def evaluate(spec: TuneSpec, cfg: RunConfig | None = None, vg=None, batch=None) -> dict:
    """The objective (and its terms) of `spec` at the gains of `cfg` (default: the start)."""
    mesh = local_mesh()
    batch = batch or make_batch(spec, mesh)
    vg = vg or make_value_and_grad(spec, batch, mesh)
    scen = (cfg or spec.config).scenario
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    x = jnp.asarray([leaf_value(scen, k) for k in spec.keys], float_dtype())
    x = jax.device_put(x, rep)
    (value, (terms, n_div)), _ = vg(x, batch.values, batch.mask)
    return {
        "objective": float(value),
        "terms": {k[len("term.") :]: v for k, v in _terms(terms, n_div).items()},
        "n_diverged": int(n_div),
    }


def tune(
    spec: TuneSpec, progress: bool = True, vg=None, batch=None, value=None, on_accept=None
) -> dict:
    """Run the optimizer; return the history and the best gains (nothing is written).

    `on_accept(step, best, history)`, if given, is called whenever an accepted step (or
    generation) is the new best (`best` is its history row): `nwmr tune` writes tuned.toml
    there, so that an interrupted or failed tune keeps its best gains.

    Gradient methods (adam, sgd, rmsprop) run `_descend`; cmaes runs `cmaes.search` and then,
    with `optimizer.polish = N`, N adam steps from its best point. The stop reason is
    "converged" (`optimizer.tol` over `optimizer.window`), "steps" or "max_retries".
    vg, value: stand-ins for the compiled value-and-gradient and population objective.
    """
    t_start = time.perf_counter()
    mesh = local_mesh()
    batch = batch or make_batch(spec, mesh)
    s = spec.settings
    if spec.optimizer == "cmaes":
        res = search(spec, batch, mesh, progress, value, on_accept)
        if s.polish:
            start = np.asarray([res["best"][k] for k in spec.keys], np.float64)
            pol = _descend(
                spec,
                batch,
                mesh,
                "adam",
                s.polish,
                progress,
                vg,
                x_start=start,
                first_step=len(res["history"]),
                evals=res["evaluations"],
                on_accept=_after(on_accept, res["history"]),
            )
            res = _join(res, pol)
    else:
        res = _descend(
            spec, batch, mesh, spec.optimizer, s.steps, progress, vg, on_accept=on_accept
        )
    res["wall_s"] = time.perf_counter() - t_start
    res["t_start"] = t_start
    return res


def _after(on_accept, earlier: list):
    """`on_accept` for the polish phase: its history follows the search's."""
    if on_accept is None:
        return None
    return lambda step, best, rows: on_accept(step, best, earlier + rows)


def _join(search: dict, polish: dict) -> dict:
    """CMA-ES followed by its polish: one history; the best of both."""
    out = dict(polish)
    out["history"] = search["history"] + polish["history"]
    out["initial"] = search["initial"]
    best = [r for r in (search["best"], polish["best"]) if r is not None]
    out["best"] = min(best, key=lambda r: r["objective"])
    out["rejected"] = search["rejected"] + polish["rejected"]
    out["stop_reason"] = f"{search['stop_reason']}; polish: {polish['stop_reason']}"
    out["compile_s"] = search["compile_s"] + polish["compile_s"]
    out["run_s"] = search["run_s"] + polish["run_s"]
    return out


def _descend(
    spec,
    batch,
    mesh,
    name,
    steps,
    progress,
    vg=None,
    x_start=None,
    first_step=0,
    evals=0,
    on_accept=None,
) -> dict:
    """Gradient steps of optimizer `name` from the start gains (or `x_start`)."""
    dtype = float_dtype()
    t0 = time.perf_counter()
    mode = gradient_mode(spec)
    vg = vg or make_value_and_grad(spec, batch, mesh)
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    start = [g.start for g in spec.gains] if x_start is None else list(x_start)
    x0 = jax.device_put(jnp.asarray(start, dtype), rep)
    if hasattr(vg, "lower"):  # compiled here, once, for the timing; reused for every step
        vg = vg.lower(x0, batch.values, batch.mask).compile()
    compile_s = time.perf_counter() - t0
    transform = make_transform(spec.gains, dtype)
    forward = jax.jit(transform.forward, out_shardings=rep)
    tx = make_optimizer(name, spec.settings)
    update = make_update(tx, transform)
    z0 = jax.device_put(jnp.asarray(transform.inverse(start), dtype), rep)
    state = init_state(tx, z0)
    s = spec.settings
    rows, rejected, bests = [], [], []
    best = None
    stop = "steps"
    bar = progress_bar(progress, steps + 1, "tune", "step")
    t_run = time.perf_counter()
    for k in range(steps + 1):
        x = x0 if k == 0 else forward(state.z)  # the start exactly, not T(T^-1(start))
        (value, (terms, n_div)), gx = vg(x, batch.values, batch.mask)
        new, gz, ok = update(state, value, gx)
        ok = bool(ok)
        evals += 1
        xs = np.asarray(x, np.float64)
        gz_np = np.asarray(gz, np.float64)
        row = {
            "step": first_step + k,
            "objective": float(value),
            **{key: float(v) for key, v in zip(spec.keys, xs, strict=True)},
            "grad_norm": float(np.sqrt(np.sum(gz_np**2))),
            "accepted": ok,
            "phase": "polish" if first_step else name,
            "n_diverged": int(n_div),
            "gradient_evaluations": evals,
            "wall_s": time.perf_counter() - t_run,
            **_terms(terms, n_div),
        }
        rows.append(row)
        if ok and (best is None or row["objective"] < best["objective"]):
            best = row
            if on_accept is not None:
                on_accept(first_step + k, best, rows)
        if not ok:
            rejected.append(first_step + k)
            if k == 0:
                if bar is not None:
                    bar.close()
                raise ConfigError(
                    f"{spec.source}: the objective at the start gains is not finite "
                    f"({int(n_div)} of {batch.n} draws diverged): start from gains that keep "
                    "every draw bounded (override.gains...)"
                )
        bests.append(best["objective"])
        if bar is not None:
            bar.set_postfix_str(f"J={row['objective']:.5g} best={best['objective']:.5g}", False)
            bar.update(1)
        state = new
        if int(state.fails) > s.max_retries:
            stop = "max_retries"
            break
        if converged(bests, s.tol, s.window):
            stop = "converged"
            break
    if bar is not None:
        bar.close()
    run_s = time.perf_counter() - t_run
    return {
        "history": rows,
        "rejected": rejected,
        "stopped_early": len(rows) < steps + 1,
        "stop_reason": stop,
        "gradient": mode,
        "initial": rows[0],
        "best": best,
        "evaluations": evals,
        "compile_s": compile_s,
        "run_s": run_s,
        "devices": [str(d) for d in mesh.devices.flat],
        "vg": vg,
        "batch": batch,
    }


def _terms(terms: dict, n_div) -> dict[str, float]:
    """The history's term.<metric> columns: each objective metric's mean over the draws, NaN
    where a draw diverged (its frozen accumulators are no value; the step is rejected)."""
    bad = int(n_div) > 0
    return {f"term.{m}": math.nan if bad else float(v) for m, v in terms.items()}
