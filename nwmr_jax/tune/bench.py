"""`nwmr bench --tune`: what a gradient costs, and which tuner wins at equal budget.

1. Gradient costs, per shipped tune spec at a 5 s and a 45 s horizon (its draws, float32,
   the local devices: `--devices` sets them; `nwmr tune` itself defaults to one): the
   objective (forward pass), the forward-mode and the checkpointed reverse-mode
   value-and-gradient (`gradients.py`), and the plain reverse mode at 5 s; per draw-step CPU
   time (`_cpu_times`: the fastest of 7 interleaved rounds) and XLA's memory analysis
   (arguments + outputs + temp).
2. The race, on each shipped spec as shipped: objective vs budget in forward-equivalent
   evaluations (a gradient charged at its measured cost in forward passes, a CMA-ES
   generation at its number of candidates) and in wall time, for adam with each gradient
   mode, CMA-ES and CMA-ES + polish (half the budget each), `tol = 0` so every method spends
   the whole budget (720 forward-equivalents for kanayama_pi, 128 for gismc, the budgets
   the issue measured CMA-ES at).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from ..batch import local_mesh
from ..metrics import MetricParams
from ..specs import ConfigError, read_toml
from .cmaes import population_size
from .gradients import make_value_and_grad
from .loop import tune
from .objective import make_batch, make_objective
from .spec import TuneSpec, spec_from_table

SPECS = {"kanayama_pi": 720, "gismc": 128}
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
    """CPU time (all threads) of each compiled program on `args`: the fastest of `rounds`
    rounds after a warm-up call each, the programs interleaved within a round, so that a
    slow stretch of a shared machine slows every program alike instead of one ratio."""
    for f in progs.values():
        jax.block_until_ready(f(*args))
    best = dict.fromkeys(progs, math.inf)
    for _ in range(rounds):
        for name, f in progs.items():
            t = time.process_time()
            jax.block_until_ready(f(*args))
            best[name] = min(best[name], time.process_time() - t)
    return best


def _bytes(c) -> int:
    m = c.memory_analysis()
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)


def gradient_costs(root: Path, progress=print) -> list[dict]:
    rows = []
    mesh = local_mesh()
    for name in SPECS:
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


def race(root: Path, progress=print) -> list[dict]:
    rows = []
    mesh = local_mesh()
    for name, budget in SPECS.items():
        spec = shipped(name, root)
        spec = spec.with_overrides(tol=0.0)
        batch = make_batch(spec, mesh)
        x0 = jnp.asarray([g.start for g in spec.gains], jnp.float32)
        args = (x0, batch.values, batch.mask)
        fwd = jax.jit(make_objective(spec)).lower(*args).compile()
        vgs = {m: make_value_and_grad(spec, batch, mesh, m).lower(*args).compile() for m in MODES}
        times = _cpu_times({"fwd": fwd, **vgs}, *args)
        pop = population_size(spec)
        methods = []
        for mode in MODES:
            vg = vgs[mode]
            cost = times[mode] / times["fwd"]
            # adam whatever the shipped spec's method (the shipped default is CMA-ES + polish)
            s = dataclasses.replace(spec, optimizer="adam", gradient=mode)
            s = s.with_overrides(steps=max(1, int(budget / cost) - 1), polish=0)
            methods.append((f"adam ({mode})", s, cost, vg))
        gens = max(1, (budget - 1) // pop)
        cm = dataclasses.replace(spec, optimizer="cmaes").with_overrides(steps=gens, polish=0)
        methods.append(("cmaes", cm, 1.0, None))
        cost_f = next(c for m, _, c, _ in methods if m == "adam (forward)")
        half = max(1, (budget // 2) // pop)
        pol = max(1, int((budget - 1 - half * pop) / cost_f) - 1)
        cp = dataclasses.replace(spec, optimizer="cmaes", gradient="forward")
        methods.append(("cmaes + polish", cp.with_overrides(steps=half, polish=pol), cost_f, None))
        for label, s, cost, vg in methods:
            t0 = time.perf_counter()
            r = tune(s, progress=False, vg=vg, batch=batch)
            wall = time.perf_counter() - t0
            spent, best, curve = 0.0, math.inf, []
            for h in r["history"]:  # a CMA-ES row counts its candidates, a gradient its cost
                spent = h["evaluations"] if h["phase"] == "cmaes" else spent + cost
                if h["accepted"]:
                    best = min(best, h["objective"])
                curve.append((spent, best, h["wall_s"]))
            at = {
                q: min((b for e, b, _ in curve if e <= q * budget), default=math.nan)
                for q in (0.25, 0.5, 1.0)
            }
            rows.append(
                {
                    "spec": name,
                    "method": label,
                    "budget": budget,
                    "grad_cost_x_forward": round(cost, 2),
                    "population": pop if "cmaes" in label else None,
                    "best_at_25pct": at[0.25],
                    "best_at_50pct": at[0.5],
                    "best_at_budget": at[1.0],
                    "spent": curve[-1][0],
                    "wall_s": wall,
                    "initial": r["initial"]["objective"],
                }
            )
            progress(
                f"{name} {label:<16} J {r['initial']['objective']:.5g} -> {at[1.0]:.5g} "
                f"(25 %: {at[0.25]:.5g}, 50 %: {at[0.5]:.5g}) in {curve[-1][0]:.0f} "
                f"forward-equivalents, {wall:.1f} s"
            )
    return rows


def markdown(costs: list[dict], races: list[dict], info: dict) -> str:
    lines = [
        f"Measured on {info['cpu']} ({info['usable_cores']} cores, {info['platform']}, "
        f"jax {info['jax']}), float32, {len(info['devices'])} device(s); CPU time of all "
        f"threads, the fastest of {ROUNDS} rounds with the programs interleaved. The race "
        "charges each gradient its measured cost, so its budgets move with the timings.",
        "",
        "| spec | gains | draws | horizon s | program | us / draw-step | x forward | XLA MB |",
        "| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |",
    ]
    for r in costs:
        lines.append(
            f"| {r['spec']} | {r['gains']} | {r['draws']} | {r['horizon_s']:g} | {r['program']} "
            f"| {r['us_per_draw_step']:.3f} | {r['x_forward']:.2f} | {r['xla_mb']:.2f} |"
        )
    lines += [
        "",
        "| spec | method | cost of a gradient (x fwd) | J start | best at 25 % | 50 % | budget "
        "(fwd-equiv.) | J at budget | wall s |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in races:
        lines.append(
            f"| {r['spec']} | {r['method']} | {r['grad_cost_x_forward']:.2f} | "
            f"{r['initial']:.5g} | {r['best_at_25pct']:.5g} | {r['best_at_50pct']:.5g} | "
            f"{r['budget']} | {r['best_at_budget']:.5g} | {r['wall_s']:.1f} |"
        )
    return "\n".join(lines)


def main(args) -> int:
    from ..machine import machine
    from ..shipped import config_dir

    root = config_dir().parent  # tunes/ beside configs/
    if args.out:  # checked before the bench runs, not after
        from ..outdir import prepare

        prepare(args.out)

    costs = gradient_costs(root)
    races = race(root)
    info = machine()
    table = markdown(costs, races, info)
    print("\n" + table)
    if args.out:
        import pandas as pd

        from ..outdir import Lock, claim, prepare
        from ..results import atomic_write, write_csv, write_json

        out = prepare(args.out)
        with Lock(out, "nwmr bench --tune"):
            claim(out, "bench")  # an earlier study's files never sit beside the bench's
            write_csv(pd.DataFrame(costs), out / "tune_gradients.csv")
            write_csv(pd.DataFrame(races), out / "tune_race.csv")
            blob = {"machine": info, "gradients": costs, "race": races}
            write_json(blob, out / "tune_bench.json")
            atomic_write(out / "tune_bench.md", lambda tmp: Path(tmp).write_text(table + "\n"))
        print(f"wrote {out}/tune_gradients.csv, tune_race.csv, tune_bench.json, tune_bench.md")
    return 0
