"""The loop: the phases of a tune (CMA-ES and its restarts, the polish, a gradient method),
one running cost (`ledger.Ledger`) through all of them, rejected steps, the best gains."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..batching import local_mesh
from ..config import RunConfig
from ..dtype import float_dtype
from ..progress import bar as progress_bar
from ..specs import ConfigError
from .cmaes import search
from .gradients import gradient_mode, make_value_and_grad
from .lbfgs import minimize
from .ledger import Ledger, flops_ratio, measure_gradient_cost
from .objective import make_batch, make_value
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
    # deferred: optax, only a gradient phase needs it (as in lbfgs.py)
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


# optimizer.name = "auto" (the default): chosen by what a gradient costs against finite
# differences, n / r (n gains; r the dearer of the value-and-gradient's flops over the forward
# pass's, XLA's cost analysis, and its charged CPU-time ratio: forward differences cost n + 1
# passes). Flops, because the same program's CPU-time ratio moved by 19-26 % between two
# races on one machine and its flops do not; time too, because reverse mode is bound by its
# kernels, not its flops (4.6 in flops, 16-20 in time for the 24-gain schedule). The
# threshold is the race's (`nwmr bench --tune`, docs/tuning.md "The default"): n / r was
# 0.64-0.66 where CMA-ES won (fuzzy_ifo_smc_eso, gismc), 1.0-1.3 where L-BFGS did.
AUTO_LBFGS = 0.8  # n / r at or above: L-BFGS from the start; below: CMA-ES and the polish
AUTO_RESTARTS = 9  # IPOP restarts of the CMA-ES that takes over from auto's L-BFGS


class Choice(NamedTuple):
    """What `optimizer.name = "auto"` ran: the method, the polish's share and why."""

    method: str  # "lbfgs" or "cmaes"
    polish: float  # the share of the budget kept for the polish (cmaes)
    advantage: float  # n / r: finite differences' price over the gradient's
    reason: str


def choose(
    n_gains: int, flops: float | None, cost: float, polish: float = 0.2, budget: float = 0.0
) -> Choice:
    """The method of `optimizer.name = "auto"` for `n_gains` gains at a gradient of r forward
    passes, the dearer of its `flops` ratio (`ledger.flops_ratio`; None: unknown) and its
    charged `cost`: L-BFGS where n / r is at least `AUTO_LBFGS`, else CMA-ES with `polish` of
    the budget kept for the L-BFGS polish where that pays for at least n gradients at their
    charged cost (fewer cannot give L-BFGS the curvature it is for; without a budget,
    always), else CMA-ES alone."""
    price = max(flops or 0.0, cost)
    a = n_gains / price
    why = f"{n_gains} gains, a gradient of {price:.2f} forward passes: n / r = {a:.2f}"
    if a >= AUTO_LBFGS:
        return Choice("lbfgs", 0.0, a, f"lbfgs ({why} >= {AUTO_LBFGS:g})")
    why = f"{why} < {AUTO_LBFGS:g}"
    if polish and budget and polish * budget < n_gains * cost:
        short = f"the polish's {polish * budget:.0f} forward-equivalents < {n_gains} gradients"
        return Choice("cmaes", 0.0, a, f"cmaes ({why}, and {short})")
    return Choice("cmaes", polish, a, f"cmaes + polish ({why})")


def polish_reserve(spec: TuneSpec) -> tuple[float, int]:
    """(forward-equivalents, rows) CMA-ES leaves for the polish: `optimizer.polish` of the
    budget and of the step cap (none without a polish)."""
    s = spec.settings
    if spec.optimizer != "cmaes" or not s.polish:
        return 0.0, 0
    return s.polish * s.budget, math.ceil(s.polish * s.steps)


def tune(
    spec: TuneSpec,
    progress: bool = True,
    vg=None,
    batch=None,
    value=None,
    on_accept=None,
    gradient_cost: float | None = None,
    flops: float | None = None,
) -> dict:
    """Run the optimizer; return the history, the best gains and the cost (nothing is written).

    `on_accept(step, best, history)`, if given, is called whenever an accepted step (or
    generation) is the new best (`best` is its history row): `nwmr tune` writes tuned.toml
    there, so that an interrupted or failed tune keeps its best gains.

    cmaes runs `cmaes.search` (with `optimizer.restarts` IPOP restarts) and then, with
    `optimizer.polish > 0`, L-BFGS (`lbfgs.py`) from its best point in the coordinates of its
    final step size and covariance, on what is left of the budget; lbfgs runs L-BFGS from the
    start; adam, sgd and rmsprop run `_descend`; auto measures the gradient's cost and runs
    what `choose` says; where that is L-BFGS and it stops early (converged or stalled), CMA-ES
    from its best gains, with IPOP restarts, gets what is left, and where it is CMA-ES alone,
    a stall hands what is left to the polish. Every phase draws on one
    `Ledger`: the budget (`optimizer.budget` forward-equivalents) and the step cap
    (`optimizer.steps` rows) are the whole tune's. A gradient is charged `gradient_cost`
    forward passes (default: `optimizer.gradient_cost`, or measured once here when that is
    0).
    vg, value: stand-ins for the compiled value-and-gradient and population objective.
    flops: the value-and-gradient's flops over the forward pass's that auto reads (default:
    `ledger.flops_ratio` of the compiled programs).
    """
    t_start = time.perf_counter()
    mesh = local_mesh()
    batch = batch or make_batch(spec, mesh)
    s = spec.settings
    ledger = Ledger(s.budget, s.steps)
    ledger.t0 = t_start
    grads, choice = None, None
    if spec.optimizer == "auto":  # the gradient's cost decides (`choose`)
        grads = _Gradients(spec, batch, mesh, vg, ledger, gradient_cost, flops is None)
        flops = flops or grads.flops_ratio
        choice = choose(len(spec.gains), flops, ledger.gradient_cost, s.polish, s.budget)
        spec = dataclasses.replace(spec, optimizer=choice.method)
        spec = spec.with_overrides(polish=choice.polish)
        s = spec.settings
    if spec.optimizer == "cmaes":
        res = search(spec, batch, mesh, progress, value, on_accept, ledger, polish_reserve(spec))
        # auto's CMA-ES alone hands what a stall leaves to the polish
        stalled = choice is not None and res["stop_reason"] == "converged"
        if (s.polish or stalled) and ledger.refusal() == "":
            grads = grads or _Gradients(spec, batch, mesh, vg, ledger, gradient_cost)
            pol = _quasi_newton(
                spec,
                grads,
                res["best_z"],
                res["scale"],
                "polish",
                len(res["history"]),
                progress,
                _after(on_accept, res["history"]),
            )
            res = _join(res, pol)
        else:
            res["stop_reason"] = f"cmaes: {res['stop_reason']}"
    else:
        grads = grads or _Gradients(spec, batch, mesh, vg, ledger, gradient_cost)
        if spec.optimizer == "lbfgs":
            start = np.asarray([g.start for g in spec.gains], np.float64)
            z0 = grads.transform.inverse(start)
            scale = s.sigma * np.eye(len(z0))
            res = _quasi_newton(spec, grads, z0, scale, "lbfgs", 0, progress, on_accept, start)
            if choice is not None and res["stopped_early"] and ledger.refusal() == "":
                # auto's L-BFGS hands what it leaves to CMA-ES from its best gains, with IPOP
                # restarts (from there, the population doubled) while the budget lasts
                best = res["best"]
                gains = tuple(dataclasses.replace(g, start=best[g.key]) for g in spec.gains)
                again = dataclasses.replace(spec, gains=gains).with_overrides(
                    restarts=AUTO_RESTARTS
                )
                after = _after(on_accept, res["history"])
                first = len(res["history"])
                more = search(again, batch, mesh, progress, value, after, ledger, (0.0, 0), first)
                res = _join(res, more, ("lbfgs", "cmaes"))
        else:
            res = _descend(spec, grads, spec.optimizer, progress, on_accept)
    if choice is not None:
        res["auto"] = choice._asdict()
        res["stop_reason"] = f"auto chose {choice.reason}; {res['stop_reason']}"
    res["batch"] = batch
    res["cost"] = ledger.report()
    res["evaluations"] = ledger.candidates + ledger.gradients
    res["rejected_candidates"] = int(sum(r.get("n_rejected", 0) for r in res["history"]))
    res["wall_s"] = time.perf_counter() - t_start
    res["t_start"] = t_start
    return res


def _after(on_accept, earlier: list):
    """`on_accept` for the polish phase: its history follows the search's."""
    if on_accept is None:
        return None
    return lambda step, best, rows: on_accept(step, best, earlier + rows)


def _join(first: dict, then: dict, names=("cmaes", "polish")) -> dict:
    """Two phases, one after the other (CMA-ES and its polish; auto's L-BFGS and CMA-ES after
    it): one history, the best of both, the gradient of the one that took gradients."""
    out = {**first, **{k: v for k, v in then.items() if v is not None}}
    out["history"] = first["history"] + then["history"]
    out["initial"] = first["initial"]
    best = [r for r in (first["best"], then["best"]) if r is not None]
    out["best"] = min(best, key=lambda r: r["objective"])
    out["rejected"] = first["rejected"] + then["rejected"]
    out["stop_reason"] = f"{names[0]}: {first['stop_reason']}; {names[1]}: {then['stop_reason']}"
    out["compile_s"] = first["compile_s"] + then["compile_s"]
    out["run_s"] = first["run_s"] + then["run_s"]
    search = first if names[0] == "cmaes" else then
    out["population"], out["restarts"] = search["population"], search["restarts"]
    return out


class _Gradients:
    """The compiled value-and-gradient of a tune, its measured cost and the parametrization."""

    def __init__(self, spec, batch, mesh, vg, ledger: Ledger, cost, flops: bool = False):
        t0 = time.perf_counter()
        dtype = float_dtype()
        self.spec, self.batch, self.mesh, self.ledger = spec, batch, mesh, ledger
        self.mode = gradient_mode(spec)
        self.rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
        start = [g.start for g in spec.gains]
        x0 = jax.device_put(jnp.asarray(start, dtype), self.rep)
        vg = vg or make_value_and_grad(spec, batch, mesh)
        if hasattr(vg, "lower"):  # compiled here, once, for the timing; reused for every step
            vg = vg.lower(x0, batch.values, batch.mask).compile()
        self.vg = vg
        cost = cost or spec.settings.gradient_cost
        self.measured = not cost
        fwd, self.flops_ratio = None, None
        if not cost or flops:  # the forward pass: the cost's measure and auto's price
            fwd = make_value(spec, batch, mesh).lower(x0, batch.values, batch.mask).compile()
            self.flops_ratio = flops_ratio(fwd, vg) if flops else None
        if not cost:  # the value-and-gradient against the forward pass, on this run
            cost = measure_gradient_cost(fwd, vg, x0, batch.values, batch.mask)
        ledger.gradient_cost = float(cost)
        self.transform = make_transform(spec.gains, dtype)
        tr = self.transform
        self.forward = jax.jit(tr.forward, out_shardings=self.rep)
        self.x_and_slope = jax.jit(lambda z: jax.jvp(tr.forward, (z,), (jnp.ones_like(z),)))
        self.compile_s = time.perf_counter() - t0

    def __call__(self, x):
        (value, (terms, n_div)), gx = self.vg(x, self.batch.values, self.batch.mask)
        return value, terms, n_div, gx

    def row(self, step, phase, value, x, gz, ok, terms, n_div) -> dict:
        """A history row of one gradient evaluation, charged to `phase`."""
        cost = self.ledger.charge(phase, gradients=1)
        xs = np.asarray(x, np.float64)
        return {
            "step": step,
            "objective": float(value),
            **{k: float(v) for k, v in zip(self.spec.keys, xs, strict=True)},
            "grad_norm": float(np.sqrt(np.sum(np.asarray(gz, np.float64) ** 2))),
            "accepted": bool(ok),
            "phase": phase,
            "n_rejected": int(not ok),
            "n_diverged": int(n_div),
            **cost,
            **_terms(terms, n_div),
        }

    def result(self, rows, rejected, best, stop, t_run) -> dict:
        return {
            "history": rows,
            "rejected": rejected,
            "stopped_early": stop not in ("steps", "budget"),
            "stop_reason": stop,
            "gradient": self.mode,
            "gradient_cost_measured": self.measured,
            "initial": rows[0],
            "best": best,
            "compile_s": self.compile_s,
            "run_s": time.perf_counter() - t_run,
            "devices": [str(d) for d in self.mesh.devices.flat],
            "vg": self.vg,
        }


def _not_finite_at_start(spec, n_div, n, bar) -> ConfigError:
    if bar is not None:
        bar.close()
    return ConfigError(
        f"{spec.source}: the objective at the start gains is not finite ({int(n_div)} of {n} "
        "draws diverged): start from gains that keep every draw bounded (override.gains...)"
    )


def _quasi_newton(
    spec, grads: _Gradients, z0, scale, phase, first_step, progress, on_accept, x_start=None
) -> dict:
    """L-BFGS (`lbfgs.minimize`) in u, z = z0 + scale @ u, from u = 0: every trial point one
    value-and-gradient, one history row, charged to `phase`."""
    dtype = float_dtype()
    ledger = grads.ledger
    z0 = np.asarray(z0, np.float64)
    scale = np.asarray(scale, np.float64)
    rows, rejected = [], []
    state = {"best": None}
    bar = progress_bar(progress, int(min(ledger.steps_left(), 10**6)) + 1, "tune", "step")
    t_run = time.perf_counter()

    def point(u):
        z = z0 + scale @ u
        zj = jax.device_put(jnp.asarray(z, dtype), grads.rep)
        x, slope = grads.x_and_slope(zj)
        if x_start is not None and not np.any(u):  # the start exactly, not T(T^-1(start))
            x = jax.device_put(jnp.asarray(x_start, dtype), grads.rep)
        value, terms, n_div, gx = grads(x)
        gz = np.asarray(gx, np.float64) * np.asarray(slope, np.float64)
        gu = scale.T @ gz
        ok = bool(np.isfinite(float(value)) and np.all(np.isfinite(gu)))
        step = first_step + len(rows)
        row = grads.row(step, phase, value, x, gz, ok, terms, n_div)
        rows.append(row)
        best = state["best"]
        if ok and (best is None or row["objective"] < best["objective"]):
            state["best"] = row
            if on_accept is not None:
                on_accept(step, row, rows)
        if not ok:
            rejected.append(step)
        if bar is not None:
            b = state["best"]["objective"] if state["best"] else math.nan
            bar.set_postfix_str(f"J={row['objective']:.5g} best={b:.5g}", False)
            bar.update(1)
        return float(value), gu, ok

    f0, g0, ok = point(np.zeros_like(z0))
    s = spec.settings
    if not ok and first_step == 0:
        raise _not_finite_at_start(spec, rows[0]["n_diverged"], grads.batch.n, bar)
    if not ok:
        stop = "not finite at its start"
    else:
        stop = minimize(
            point, lambda: ledger.refusal(gradients=1), f0, g0, s.tol, s.window, s.max_retries
        )
    if bar is not None:
        bar.close()
    return grads.result(rows, rejected, state["best"], stop, t_run)


def _descend(spec, grads: _Gradients, name, progress, on_accept=None) -> dict:
    """Gradient steps of the optax optimizer `name` from the start gains."""
    dtype = float_dtype()
    ledger = grads.ledger
    start = [g.start for g in spec.gains]
    x0 = jax.device_put(jnp.asarray(start, dtype), grads.rep)
    transform = grads.transform
    tx = make_optimizer(name, spec.settings)
    update = make_update(tx, transform)
    z0 = jax.device_put(jnp.asarray(transform.inverse(start), dtype), grads.rep)
    state = init_state(tx, z0)
    s = spec.settings
    rows, rejected, bests = [], [], []
    best = None
    stop = "steps"
    bar = progress_bar(progress, s.steps + 1, "tune", "step")
    t_run = time.perf_counter()
    for k in range(s.steps + 1):
        if k and (reason := ledger.refusal(gradients=1)):
            stop = reason
            break
        x = x0 if k == 0 else grads.forward(state.z)  # the start exactly, not T(T^-1(start))
        value, terms, n_div, gx = grads(x)
        new, gz, ok = update(state, value, gx)
        row = grads.row(k, name, value, x, gz, bool(ok), terms, n_div)
        rows.append(row)
        if row["accepted"] and (best is None or row["objective"] < best["objective"]):
            best = row
            if on_accept is not None:
                on_accept(k, best, rows)
        if not row["accepted"]:
            rejected.append(k)
            if k == 0:
                raise _not_finite_at_start(spec, n_div, grads.batch.n, bar)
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
    return grads.result(rows, rejected, best, stop, t_run)


def _terms(terms: dict, n_div) -> dict[str, float]:
    """The history's term.<metric> columns: each objective metric's mean over the draws, NaN
    where a draw diverged (its frozen accumulators are no value; the step is rejected)."""
    bad = int(n_div) > 0
    return {f"term.{m}": math.nan if bad else float(v) for m, v in terms.items()}
