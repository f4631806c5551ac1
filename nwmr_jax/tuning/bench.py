"""`nwmr bench --tune`: what a gradient costs, and which tuner wins at equal budget.

1. Gradient costs, per shipped tune spec of `COST_SPECS` at a 5 s and a 45 s horizon (its
   draws, float32, the local devices: `--devices` sets them; `nwmr tune` itself defaults to
   one): the objective (forward pass), the forward-mode and the checkpointed reverse-mode
   value-and-gradient (`gradients.py`), and the plain reverse mode at 5 s; per draw-step CPU
   time (`ledger.cpu_times`: the fastest of 7 interleaved rounds) and XLA's memory analysis
   (arguments + outputs + temp).
2. The race, on every spec of `RACE_SPECS` as shipped (the first round's two, the two the
   second round was set against, the many-gain one, and offset_pid and b_smc, written to
   check the default on problems it was not chosen on): the best objective at equal budgets
   of `BUDGETS` forward-equivalents (`ledger.py`: a candidate 1, a gradient its cost,
   measured once per spec here with interleaved CPU timings and then fixed for every run of
   that spec, so all methods and seeds pay the same price), for each method of `METHODS`,
   the stochastic ones over the search seeds `SEEDS` (`optimizer.seed`; the draws stay the
   spec's). A method whose result at budget 200 is the first 200 forward-equivalents of its
   600 run (CMA-ES without restarts or polish at tol 0, L-BFGS, adam: nothing in them
   depends on the budget) is run once, at the largest budget. The table gives each method's
   mean over the seeds and its spread (min and max), and per spec and budget the winner and
   every method's gap to it.

`python -m nwmr_jax.tuning.bench --race-only --specs gismc --budgets 200 --seeds 0 1 2
--gradient-cost gismc=3.4` runs a part of the race, with a gradient cost fixed for
reproducibility; `--methods auto --merge OLD/tune_race.csv` re-runs one method and keeps an
earlier race's rows of the others; `--crossover` races one problem at several numbers of
gains instead (`knot_specs`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..batching import local_mesh
from ..machine import machine
from ..metrics import MetricParams
from ..outdir import Lock, claim, prepare
from ..results import atomic_write, write_csv, write_json
from ..shipped import shipped_dir
from ..specs import ConfigError, read_toml
from .cmaes import make_population_value, population_size
from .gradients import make_value_and_grad
from .ledger import cpu_times, flops_ratio, measure_gradient_cost
from .loop import tune
from .objective import make_batch, make_objective, make_value
from .spec import DEFAULT_OPTIMIZER, OptimizerSettings, TuneSpec, spec_from_table

COST_SPECS = ("kanayama_pi", "gismc")
RACE_SPECS = (
    "kanayama_pi", "gismc", "mfc_ipid", "fuzzy_ifo_smc_eso", "kanayama_pi_schedule",
    "offset_pid", "b_smc",
)  # fmt: skip
BUDGETS = (200, 600)
SEEDS = (0, 1, 2)
# method -> (tune-spec changes, stochastic, budget-free: its run at a lower budget is the
# prefix of its run at the largest). tol: the spec's (1e-4 over 10 steps), the stall that
# starts a restart or the polish; plain CMA-ES and adam run to the budget (tol 0).
METHODS = {
    "cmaes": ({"optimizer": "cmaes", "restarts": 0, "polish": 0.0, "tol": 0.0}, True, True),
    "cmaes + polish": ({"optimizer": "cmaes", "restarts": 0, "polish": 0.2}, True, False),
    "ipop": ({"optimizer": "cmaes", "restarts": 9, "polish": 0.0}, True, False),
    "ipop + polish": ({"optimizer": "cmaes", "restarts": 9, "polish": 0.2}, True, False),
    "lbfgs": ({"optimizer": "lbfgs", "sigma": 0.5}, False, True),
    "adam": ({"optimizer": "adam", "learning_rate": 0.1, "clip": 1.0, "tol": 0.0}, False, True),
    # the default (`loop.choose`) at the default polish (not a shipped spec's own): seeded,
    # and run at each budget (what it runs, and so its prefix, depends on the budget)
    "auto": ({"optimizer": "auto", "polish": OptimizerSettings().polish}, True, False),
}
MODES = ("forward", "reverse")
HORIZONS = (5.0, 45.0)


def shipped(name: str, root: Path, horizon: float | None = None) -> TuneSpec:
    path = root / "tunes" / f"{name}.toml"
    table = read_toml(path)
    if horizon is not None:
        over = table.setdefault("override", {})
        over.setdefault("sim", {})["horizon"] = horizon
        t_settle = read_toml(path.parent / table["base"]).get("metrics", {}).get("t_settle")
        t_settle = MetricParams().t_settle if t_settle is None else t_settle
        if t_settle >= horizon:  # the settled-error window must start inside the run
            over.setdefault("metrics", {})["t_settle"] = 0.5 * horizon
        # fault windows after the horizon are allowed; the draws' supports stay as shipped
    return spec_from_table(table, str(path), path.parent)


ROUNDS = 7  # timed rounds; each round calls every program once, in turn


def _cpu_times(progs: dict, *args, rounds: int = ROUNDS) -> dict:
    """`ledger.cpu_times` with this bench's rounds."""
    return cpu_times(progs, *args, rounds=rounds)


def _bytes(c) -> int:
    m = c.memory_analysis()
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)


def gradient_costs(root: Path, progress=print) -> list[dict]:
    rows = []
    mesh = local_mesh()
    for name in COST_SPECS:
        for h in HORIZONS:
            try:
                spec = shipped(name, root, h)
            except ConfigError as exc:  # a horizon the spec's draws do not allow: say so
                progress(f"{name} at {h:g} s: skipped ({exc})")
                continue
            batch = make_batch(spec, mesh)
            x0 = jnp.asarray([g.start for g in spec.gains], jnp.float32)
            args = (x0, batch.values, batch.mask)
            progs = {"forward pass": jax.jit(make_objective(spec))}
            for mode in ("forward", "reverse") + (("plain_reverse",) if h <= 5 else ()):
                progs[f"value+grad {mode}"] = make_value_and_grad(spec, batch, mesh, mode)
            compiled = {what: f.lower(*args).compile() for what, f in progs.items()}
            times = _cpu_times(compiled, *args)
            base = times["forward pass"]
            for what, c in compiled.items():
                t = times[what]
                n = batch.n * spec.config.spec.n_steps
                rows.append(
                    {
                        "spec": name,
                        "gains": len(spec.gains),
                        "draws": batch.n,
                        "horizon_s": h,
                        "program": what,
                        "cpu_s": t,
                        "us_per_draw_step": 1e6 * t / n,
                        "x_forward": t / base,
                        "xla_mb": _bytes(c) / 2**20,
                    }
                )
                r = rows[-1]
                progress(
                    f"{name} {h:g} s {what:<24} {r['us_per_draw_step']:.3f} us/draw-step "
                    f"{r['x_forward']:.2f}x forward, {r['xla_mb']:.2f} MB"
                )
    return rows


def _with(spec: TuneSpec, changes: dict, **settings) -> TuneSpec:
    ch = dict(changes)
    name = ch.pop("optimizer")
    return dataclasses.replace(spec, optimizer=name).with_overrides(**ch, **settings)


def race(
    root: Path,
    specs=RACE_SPECS,
    budgets=BUDGETS,
    seeds=SEEDS,
    methods=None,
    costs: dict[str, float] | None = None,
    progress=print,
) -> tuple[list[dict], dict[str, float]]:
    """Every method on every spec at every budget (and seed): a row per run and budget with
    the best objective within that budget; and the gradient cost charged per spec."""
    rows, charged = [], {}
    mesh = local_mesh()
    top = max(budgets)
    for name in specs:
        name, spec = (name, shipped(name, root)) if isinstance(name, str) else name
        batch = make_batch(spec, mesh)
        x0 = jnp.asarray([g.start for g in spec.gains], jnp.float32)
        args = (x0, batch.values, batch.mask)
        vg = make_value_and_grad(spec, batch, mesh).lower(*args).compile()
        fwd = make_value(spec, batch, mesh).lower(*args).compile()
        cost = (costs or {}).get(name) or measure_gradient_cost(fwd, vg, *args, rounds=ROUNDS)
        flops = flops_ratio(fwd, vg)  # auto reads it with the cost (`loop.choose`)
        charged[name] = cost
        progress(
            f"{name}: {len(spec.gains)} gains, a gradient charged {cost:.2f} forward passes "
            f"({flops:.2f} in flops)"
        )
        pop = population_size(spec)
        probe = jnp.zeros((pop, len(spec.gains)), jnp.float32)
        value = make_population_value(spec, batch, mesh)
        value = value.lower(probe, batch.values, batch.mask).compile()
        for label in methods or METHODS:
            changes, stochastic, prefix = METHODS[label]
            for seed in seeds if stochastic else (None,):
                for b in (top,) if prefix else budgets:
                    s = _with(
                        spec, changes, budget=float(b), steps=100000, gradient_cost=cost,
                        **({"seed": seed} if seed is not None else {}),
                    )  # fmt: skip
                    t0 = time.perf_counter()
                    r = tune(s, progress=False, vg=vg, batch=batch, value=value, flops=flops)
                    wall = time.perf_counter() - t0
                    hist = r["history"]
                    for q in budgets if prefix else (b,):
                        upto = [h for h in hist if h["forward_equivalents"] <= q + 1e-9]
                        ok = [h["objective"] for h in upto if h["accepted"]]
                        rows.append(
                            {
                                "spec": name,
                                "gains": len(spec.gains),
                                "method": label,
                                "seed": seed,
                                "budget": q,
                                "best": min(ok),
                                "initial": r["initial"]["objective"],
                                "spent": upto[-1]["forward_equivalents"],
                                "wall_s": upto[-1]["wall_s"] if prefix else wall,
                                "gradient_cost": cost,
                                "flops_ratio": flops,
                                "restarts": r.get("restarts", 0),
                                "chose": r["auto"]["reason"].split(" (")[0]
                                if r.get("auto")
                                else "",
                                "stop_reason": r["stop_reason"],
                            }
                        )
                        progress(
                            f"  {label:<15} seed {seed} budget {q}: {rows[-1]['best']:.6g} "
                            f"(spent {rows[-1]['spent']:.0f}, {rows[-1]['wall_s']:.1f} s; "
                            f"{r['stop_reason']})"
                        )
    return rows, charged


KNOTS = {3: (3,), 6: (2, 5), 12: (0, 2, 4, 6), 24: tuple(range(8))}  # the crossover's
CROSSOVER_METHODS = ("cmaes", "cmaes + polish", "lbfgs", "auto")


def knot_specs(root: Path, sizes=tuple(KNOTS)) -> list[tuple[str, TuneSpec]]:
    """The many-gain spec (tunes/kanayama_pi_schedule.toml) with n of its 24 knots tuned
    (`KNOTS[n]` of each of k_x, k_y, k_theta; the others stay at their defaults): one problem
    at several numbers of gains, for where gradients start to win."""
    path = root / "tunes" / "kanayama_pi_schedule.toml"
    out = []
    for n in sizes:
        table = read_toml(path)
        table["gain"] = [{"key": f"gains.schedule.{k}_{i}"} for k in ("k_x", "k_y", "k_theta")
                         for i in KNOTS[n]]  # fmt: skip
        out.append((f"schedule_{n}", spec_from_table(table, str(path), path.parent)))
    return out


def summary(rows: list[dict]) -> list[dict]:
    """Per spec, budget and method: the mean, min and max best objective over the seeds, and
    its gap to the best mean of that spec and budget."""
    out = []
    keys = sorted({(r["spec"], r["budget"]) for r in rows}, key=lambda k: (k[1], k[0]))
    order = {s: i for i, s in enumerate(RACE_SPECS + tuple(f"schedule_{n}" for n in KNOTS))}
    keys.sort(key=lambda k: (order.get(k[0], 99), k[1]))
    for spec, budget in keys:
        group = [r for r in rows if r["spec"] == spec and r["budget"] == budget]
        per = {}
        for r in group:
            per.setdefault(r["method"], []).append(r)
        means = {m: float(np.mean([r["best"] for r in rs])) for m, rs in per.items()}
        top = min(means.values())
        for m, rs in per.items():
            b = [r["best"] for r in rs]
            out.append(
                {
                    "spec": spec,
                    "gains": rs[0]["gains"],
                    "budget": budget,
                    "method": m,
                    "runs": len(rs),
                    "mean": means[m],
                    "min": float(np.min(b)),
                    "max": float(np.max(b)),
                    "gap_pct": 100 * (means[m] - top) / abs(top),
                    "wall_s": float(np.mean([r["wall_s"] for r in rs])),
                    "initial": rs[0]["initial"],
                    "gradient_cost": rs[0]["gradient_cost"],
                    "chose": rs[0].get("chose", ""),
                }
            )
    return out


def default_method(n_gains: int) -> str:
    """The race's label of the default method (`spec.DEFAULT_OPTIMIZER`) for `n_gains`."""
    return "cmaes + polish" if DEFAULT_OPTIMIZER == "cmaes" else DEFAULT_OPTIMIZER


def targets(table: list[dict]) -> list[dict]:
    """Per spec and budget: the default's mean against the best mean (issue 22's target:
    best or within 0.1 %), and whether a gradient method beat every gradient-free one."""
    out = []
    for w in winners(table):
        rows = [r for r in table if (r["spec"], r["budget"]) == (w["spec"], w["budget"])]
        d = next(r for r in rows if r["method"] == default_method(r["gains"]))
        grad = min(r["mean"] for r in rows if r["method"] in GRADIENT_METHODS)
        free = min(r["mean"] for r in rows if r["method"] in FREE_METHODS)
        out.append(
            {
                "spec": w["spec"],
                "gains": w["gains"],
                "budget": w["budget"],
                "best": w["method"],
                "default": d["method"],
                "default_gap_pct": d["gap_pct"],
                "met": d["gap_pct"] <= 0.1,
                "gradient_beats_free": grad < free,
            }
        )
    return out


def winners(table: list[dict]) -> list[dict]:
    """Per spec and budget: the method of the best mean."""
    best = {}
    for r in table:
        k = (r["spec"], r["budget"])
        if k not in best or r["mean"] < best[k]["mean"]:
            best[k] = r
    return list(best.values())


GRADIENT_METHODS = ("lbfgs", "adam")  # the polish uses gradients too, after CMA-ES
FREE_METHODS = ("cmaes", "ipop")  # auto is one of the others


def markdown(costs: list[dict], table: list[dict], info: dict) -> str:
    lines = [
        f"Measured on {info['cpu']} ({info['usable_cores']} cores, {info['platform']}, "
        f"jax {info['jax']}), float32, {len(info['devices'])} device(s), load average "
        f"{info.get('load', '?')}; CPU time of all threads, the fastest of {ROUNDS} rounds "
        "with the programs interleaved.",
    ]
    if costs:
        lines += [
            "",
            "| spec | gains | draws | horizon s | program | us / draw-step | x forward | XLA MB |",
            "| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |",
        ]
        for r in costs:
            lines.append(
                f"| {r['spec']} | {r['gains']} | {r['draws']} | {r['horizon_s']:g} | "
                f"{r['program']} | {r['us_per_draw_step']:.3f} | {r['x_forward']:.2f} | "
                f"{r['xla_mb']:.2f} |"
            )
    if table:
        lines += [
            "",
            "| spec (gains, gradient cost) | budget | method | runs | J start | mean best J | "
            "min | max | gap to best mean | wall s |",
            "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        tops = {(w["spec"], w["budget"]): w["method"] for w in winners(table)}
        for r in table:
            win = tops[(r["spec"], r["budget"])] == r["method"]
            mean = f"**{r['mean']:.6g}**" if win else f"{r['mean']:.6g}"
            method = (
                r["method"]
                + (f": {r['chose']}" if r.get("chose") else "")
                + (" (default)" if r["method"] == default_method(r["gains"]) else "")
            )
            lines.append(
                f"| {r['spec']} ({r['gains']}, {r['gradient_cost']:.1f}x) | {r['budget']} | "
                f"{method} | {r['runs']} | {r['initial']:.6g} | {mean} | {r['min']:.6g} | "
                f"{r['max']:.6g} | {r['gap_pct']:+.2f} % | {r['wall_s']:.1f} |"
            )
        lines += [
            "",
            "| spec | budget | best mean | the default | its gap | within 0.1 % | a gradient "
            "method beats every gradient-free one |",
            "| --- | ---: | --- | --- | ---: | --- | --- |",
        ]
        for t in targets(table):
            lines.append(
                f"| {t['spec']} | {t['budget']} | {t['best']} | {t['default']} | "
                f"{t['default_gap_pct']:+.2f} % | {'yes' if t['met'] else 'no'} | "
                f"{'yes' if t['gradient_beats_free'] else 'no'} |"
            )
    return "\n".join(lines)


def merged(rows: list[dict], earlier: list[dict]) -> list[dict]:
    """`rows` with the rows of an earlier race (its tune_race.csv) whose (spec, method) this
    race did not run; an earlier row charged another gradient cost for the spec is refused
    (its budget would mean something else)."""
    ran = {(r["spec"], r["method"]) for r in rows}
    cost = {r["spec"]: r["gradient_cost"] for r in rows}
    out = list(rows)
    for r in earlier:
        if (r["spec"], r["method"]) in ran:
            continue
        if r["spec"] in cost and not math.isclose(r["gradient_cost"], cost[r["spec"]]):
            raise ConfigError(
                f"--merge: {r['spec']} was charged a gradient of {r['gradient_cost']:.6g} "
                f"forward passes there and {cost[r['spec']]:.6g} here; fix it with "
                f"--gradient-cost {r['spec']}={r['gradient_cost']!r}"
            )
        out.append(r)
    return out


def read_race(paths) -> list[dict]:
    """The rows of earlier races' tune_race.csv files (`--merge`)."""
    rows = []
    for path in paths or ():
        frame = pd.read_csv(path, keep_default_na=False, na_values={"seed": [""]})
        for r in frame.to_dict("records"):
            r["seed"] = None if pd.isna(r["seed"]) else int(r["seed"])
            r.setdefault("chose", "")
            rows.append(r)
    return rows


def main(
    args, specs=RACE_SPECS, budgets=BUDGETS, seeds=SEEDS, costs=None, race_only=False,
    methods=None, merge=(), crossover=False,
):  # fmt: skip
    root = shipped_dir("tunes").parent
    if getattr(args, "out", None):  # checked before the bench runs, not after
        prepare(args.out)
    load0 = " ".join(f"{x:.1f}" for x in os.getloadavg())
    earlier = read_race(merge)
    costs = {**{r["spec"]: r["gradient_cost"] for r in earlier}, **(costs or {})}
    gcosts = [] if race_only else gradient_costs(root)
    if crossover:  # one problem at 3 to 24 gains instead of the shipped specs
        specs = knot_specs(root)
        methods = methods or CROSSOVER_METHODS
    rows, charged = race(root, specs, budgets, seeds, methods, costs=costs)
    rows = merged(rows, earlier)
    table = summary(rows)
    info = machine()
    info["load"] = f"{load0} at the start, {info['load']} at the end (1, 5, 15 min)"
    text = markdown(gcosts, table, info)
    print("\n" + text)
    if getattr(args, "out", None):
        out = prepare(args.out)
        with Lock(out, "nwmr bench --tune"):
            claim(out, "bench")  # an earlier study's files never sit beside the bench's
            if gcosts:
                write_csv(pd.DataFrame(gcosts), out / "tune_gradients.csv")
            write_csv(pd.DataFrame(rows), out / "tune_race.csv")
            write_csv(pd.DataFrame(table), out / "tune_race_summary.csv")
            write_json(
                {"machine": info, "gradients": gcosts, "race": rows, "summary": table,
                 "gradient_cost": charged},
                out / "tune_bench.json",
            )  # fmt: skip
            atomic_write(out / "tune_bench.md", lambda tmp: Path(tmp).write_text(text + "\n"))
        print(f"wrote {out}/tune_race.csv, tune_race_summary.csv, tune_bench.json, tune_bench.md")
    return 0


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser(prog="python -m nwmr_jax.tuning.bench", description=__doc__)
    p.add_argument("--out", metavar="DIR")
    p.add_argument("--specs", nargs="+", default=list(RACE_SPECS))
    p.add_argument("--budgets", nargs="+", type=int, default=list(BUDGETS))
    p.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    p.add_argument("--race-only", action="store_true", help="skip the gradient-cost table")
    p.add_argument(
        "--gradient-cost", nargs="+", default=[], metavar="SPEC=X",
        help="fix a spec's gradient cost (forward-equivalents) instead of measuring it",
    )  # fmt: skip
    p.add_argument("--methods", nargs="+", choices=list(METHODS), help="race these only")
    p.add_argument(
        "--merge", nargs="+", default=[], metavar="CSV",
        help="add an earlier race's rows (its tune_race.csv) of the methods this one did not "
        "run; each spec keeps the gradient cost it was charged there",
    )  # fmt: skip
    p.add_argument(
        "--crossover", action="store_true",
        help="race on the many-gain spec with 3, 6, 12 and 24 of its knots tuned instead",
    )  # fmt: skip
    a = p.parse_args()
    fixed = {k: float(v) for k, v in (c.split("=", 1) for c in a.gradient_cost)}
    code = main(a, a.specs, a.budgets, a.seeds, fixed, a.race_only, a.methods, a.merge, a.crossover)
    raise SystemExit(code)
