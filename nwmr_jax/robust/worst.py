"""Worst-case search: the point of the drawn box that is worst for each scheme (`nwmr worst`).

What is worst is the [worst] table's objective: the largest value of a metric, or the
smallest margin of a [[requirement]] (`requirements.Requirement.margin`: bound - value for
an upper bound; a diverged draw has margin -inf and is the worst possible point, so a search
that finds one stops). The box is `box.from_spec` (each draw's support; normal and lognormal
draws a quantile range; grid and choice draws their values); undrawn keys stay fixed.

Per scheme, with a budget of B simulations (the same for every scheme):

1. random baseline: B points uniform on the box (numpy's PCG64 seeded by the spec's seed, the
   same points for every scheme), the comparison the search must win;
2. the search's initial batch is the first `initial` of those points (common random numbers:
   the search and the baseline share them, and the budget counts them once for each);
3. CMA-ES (`cmaes.CMA`, ask/tell on the host, each generation of `population` candidates one
   compiled batch) from the initial batch's worst point with step `sigma` (a fraction of
   each side), over coordinates z in [-MARGIN, 1 + MARGIN] per side (CMA-ES resamples a
   candidate outside) that run at u = clip(z, 0, 1): every run is inside the box, and a
   candidate beyond a face runs on the face itself, so a worst point on a face or a corner
   of the box (a metric monotone in the fault size) is found exactly, where a search inside
   the box only approaches it (measured on `tests/probe_scheme.py`: folding z back into the
   box ended 0.03 short of the face after 320 runs). When CMA-ES stops (`should_stop`:
   converged or degenerate) it restarts from the next-worst point of the initial batch;
4. optionally `gradient_steps` steps of forward-mode gradient ascent from the best point
   (`jax.jvp` with one tangent per continuous side, one pass), each a normalised step in u
   projected onto the box, accepted when it is worse and halving the step otherwise; each
   counts as 1 + d simulations (the primal and d tangents), so only for a metric that is
   smooth in the drawn keys (an RMSE, an IAE), not for a max over time or a diverged edge.

The search stops when its next generation would exceed B, so it runs at most B simulations,
and says how many it used. Sensor noise, where the spec has it, is part of each point (its
draw index): random point i uses stream i, the search's own j-th simulation stream B + j,
gradient steps the stream of the point they start from; the written scenario sets
`sensors.draw`, so `nwmr run` replays the point exactly.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from .. import __version__, outdir
from .. import config as _cfg
from .. import metrics as _metrics
from ..batching import batched_scenario
from ..dtype import float_dtype
from ..progress import bar as progress_bar
from ..requirements import Requirement
from ..results import publish, save_figure, signals_frame, write_csv, write_parquet
from ..schemes import SCHEMES
from ..sim import make_rollout
from ..specs import ConfigError, read_toml, set_path
from ..sweep import versions
from ..sweep_spec import NOISE_DRAW, SweepSpec, from_any, noise_keys, resolve, spec_from_table
from ..tuning.output import dumps_toml
from .box import Box, Evaluator, from_spec
from .output import worst_figure
from .settings import WorstSettings


@dataclasses.dataclass(frozen=True)
class Objective:
    """What is worst: the largest `metric`, or the smallest margin of `requirement`."""

    metric: str
    requirement: Requirement | None = None

    @property
    def label(self) -> str:
        return self.requirement.label if self.requirement else self.metric

    @property
    def sense(self) -> str:
        return "min margin" if self.requirement else "max metric"

    def badness(self, m: dict) -> np.ndarray:
        """Larger is worse: the metric, or minus the margin; +inf for a diverged draw or a
        value that is not finite."""
        v = np.asarray(m[self.metric], np.float64)
        div = np.asarray(m["diverged"], bool)
        if self.requirement is not None:
            return -self.requirement.margin(v, div)
        return np.where(div | ~np.isfinite(v), np.inf, v)

    def shown(self, badness: float) -> float:
        """The objective in its own terms: the metric, or the margin."""
        return -badness if self.requirement is not None else badness

    def traced(self, m: dict):
        """`badness` of one traced run (for gradients; divergence is checked on the host)."""
        v = m[self.metric]
        q = self.requirement
        if q is None:
            return v
        return v - q.bound if q.upper else q.bound - v


def objective_of(spec: SweepSpec, s: WorstSettings) -> Objective:
    if s.requirement:
        q = next(q for q in spec.requirements if q.label == s.requirement)
        return Objective(q.metric, q)
    return Objective(s.metric)


def with_settings(spec: SweepSpec, **kw) -> SweepSpec:
    """`spec` with the [worst] keys `kw` (those not None) set, read again as a spec file
    would be, so that a bad value is the same one-line ConfigError naming worst.<key>
    (`metric` replaces a `requirement` of the table and the other way round)."""
    kw = {k: v for k, v in kw.items() if v is not None}
    if not kw:
        return spec
    worst = dict(spec.table.get("worst") or {})
    for a, b in (("metric", "requirement"), ("requirement", "metric")):
        if a in kw:
            worst.pop(b, None)
    table = {**spec.table, "worst": {**worst, **kw}}
    new = spec_from_table(table, spec.source, spec.root)
    given = {**spec.overrides, **{f"worst.{k}": v for k, v in kw.items()}}
    return dataclasses.replace(new, overrides=given, tune=spec.tune)


def check_runnable(spec: SweepSpec) -> None:
    """`ConfigError` for a spec the search cannot run: a tuned comparison, nothing drawn."""
    if spec.tuned:
        raise ConfigError(
            f"{spec.source}: has a [tune] table: the worst-case search runs at the spec's "
            "gains; remove [tune] (or tune first and search the tuned scenario)"
        )
    if not spec.draws:
        raise ConfigError(
            f"{spec.source}: has no [[draw]]: the worst-case search needs a box of drawn keys"
        )


def settings(spec: SweepSpec) -> WorstSettings:
    """The spec's [worst] settings (the defaults, validated against the spec, without one)."""
    return spec.worst or with_settings(spec, budget=WorstSettings.budget).worst


def plan(spec: SweepSpec) -> str:
    """What the search will run, in one line."""
    s = settings(spec)
    obj = objective_of(spec, s)
    steps = spec.configs[spec.schemes[0]].spec.n_steps
    runs = len(spec.schemes) * (2 * s.budget - s.initial)
    return (
        f"{spec.source}: worst case of {obj.label} ({obj.sense}) over {len(spec.draws)} drawn "
        f"key(s), {len(spec.schemes)} scheme(s) ({', '.join(spec.schemes)}) x {s.budget} "
        f"simulations for the search and as many for random sampling ({s.initial} shared) = "
        f"{runs} runs x {steps} steps = {runs * steps:.3g} robot-steps, batches of "
        f"{s.population}, {jax.local_device_count()} {jax.default_backend()} device(s)"
    )


MARGIN = 0.1  # how far beyond each face (a fraction of the side) CMA-ES's coordinates reach


def to_box(z: np.ndarray) -> np.ndarray:
    """CMA-ES's coordinates (in [-MARGIN, 1 + MARGIN]) as the point that runs: clipped onto
    the box, so that a candidate beyond a face runs on the face."""
    return np.clip(z, 0.0, 1.0)


# --- the search --------------------------------------------------------------------------


@dataclasses.dataclass
class WorstResult:
    """A finished worst-case search: `table` (worst.csv: per scheme the worst point, its
    objective, the worst of the initial batch and of random sampling at the same budget),
    `history` (best so far against simulations, search and random), `scenarios` (scheme ->
    the scenario table of its worst point, worst_<scheme>.toml) and `manifest`."""

    table: Any  # pandas.DataFrame
    history: Any
    scenarios: dict[str, dict]
    manifest: dict
    runs: Any = None  # every simulation: scheme, method, draw, drawn values, objective
    replays: dict = dataclasses.field(default_factory=dict)  # scheme -> (metrics, signals, cfg)

    def replay(self) -> dict:
        """Run each worst scenario once, recorded, as `nwmr run` would (its file's table);
        {scheme: (metrics, signals DataFrame)}; adds a `replayed` column to `table`."""
        vals = []
        for scheme, table in self.scenarios.items():
            if scheme not in self.replays:
                cfg = _cfg.from_table(table, f"worst_{scheme}.toml", quiet=True)
                m, sig = jax.jit(make_rollout(cfg.spec, record=True))(cfg.scenario)
                metrics = {k: np.asarray(v).item() for k, v in m.items()}
                self.replays[scheme] = (metrics, signals_frame(sig), cfg)
            metric = self.table.loc[self.table.scheme == scheme, "metric"].iloc[0]
            vals.append(self.replays[scheme][0][metric])
        self.table["replayed"] = vals
        return {s: r[:2] for s, r in self.replays.items()}

    def figures(self) -> list[tuple[str, object]]:
        """(file name, Figure): the progress figure and, after `replay()`, each worst run."""
        # deferred: matplotlib, only when figures are drawn
        from ..plots import run_figure, run_info

        figs = [("worst_progress.png", worst_figure(self.table, self.history, self.manifest))]
        for scheme, (_, traj, cfg) in self.replays.items():
            title = f"{scheme}: worst case of {self.manifest['objective']['label']}"
            figs.append((f"worst_{scheme}.png", run_figure(traj, run_info(cfg, title))))
        return figs

    def write(self, out: str | Path, figures: bool = True) -> Path:
        """worst.csv, worst_history.csv, worst_runs.parquet (every simulation),
        worst_<scheme>.toml, the figures (with `figures`) and manifest.json into `out`,
        staged and moved into place, manifest last; an earlier search's files are removed
        first."""
        out = outdir.prepare(out)
        with outdir.Lock(out, "nwmr worst"):
            outdir.claim(out, "worst")  # whatever study was there goes (with a warning)

            def files(stage: Path) -> list[str]:
                write_csv(self.table, stage / "worst.csv")
                write_csv(self.history, stage / "worst_history.csv")
                names = ["worst.csv", "worst_history.csv"]
                if self.runs is not None:
                    write_parquet(self.runs, stage / "worst_runs.parquet")
                    names.append("worst_runs.parquet")
                for scheme, table in self.scenarios.items():
                    name = f"worst_{scheme}.toml"
                    (stage / name).write_text(self._toml(scheme, table))
                    names.append(name)
                for name, fig in self.figures() if figures else ():
                    save_figure(fig, stage / name)
                    names.append(name)
                return names

            publish(out, self.manifest, files)
        return out

    def _toml(self, scheme: str, table: dict) -> str:
        r = self.table[self.table.scheme == scheme].iloc[0]
        man = self.manifest
        head = [
            f"# The worst case of {man['objective']['label']} ({man['objective']['sense']}) "
            f"for {scheme} found by `nwmr worst {man['spec']}`",
            f"# (nwmr_jax {__version__}, {man['dtype']}): the spec's base scenario with its "
            "override and the worst point written in.",
            f"# {r['metric']} = {r['value']:.6g}"
            + (f", margin {r['worst']:.6g}" if man["objective"]["requirement"] else "")
            + f"; the worst of {int(r['random_evaluations'])} random draws: "
            f"{r['random_worst']:.6g}. Replay: nwmr run <this file>"
            + (" --x64" if man["dtype"] == "float64" else ""),
        ]
        head += [f"#   {k} = {float(r[k])!r}" for k in man["drawn"]]
        return "\n".join(head) + "\n\n" + dumps_toml(table)


def worst_case(
    spec: SweepSpec | str | Path | dict,
    *,
    metric: str | None = None,
    requirement: str | None = None,
    budget: int | None = None,
    progress: bool = False,
    **kw: Any,
) -> WorstResult:
    """The worst point of `spec`'s drawn box for each of its schemes, and what random
    sampling found with the same number of simulations.

    `spec`: a SweepSpec, a spec file or its table. `metric` (maximised) or `requirement` (a
    [[requirement]]'s label or name: its margin minimised), `budget` and the other keys of the
    [worst] table (`initial`, `population`, `sigma`, `gradient_steps`, `tail`) override the
    spec's [worst] table. Returns a `WorstResult`: `.table` and `.history` are DataFrames,
    `.write(out)` writes what `nwmr worst` writes, `.figures()` the figures.
    """
    t0 = time.perf_counter()
    spec = from_any(spec)
    check_runnable(spec)
    spec = with_settings(spec, metric=metric, requirement=requirement, budget=budget, **kw)
    s = settings(spec)
    obj = objective_of(spec, s)
    box = from_spec(spec, s.tail)
    ev = Evaluator(spec, s.population)
    seed = spec.settings.seed
    rng = np.random.default_rng(seed)
    u_random = rng.random((s.budget, box.d))
    rows, history, scenarios, runs = [], [], {}, []
    total = len(spec.schemes) * (2 * s.budget - s.initial)
    bar = progress_bar(progress, total, "worst", "run")
    try:
        for scheme in spec.schemes:
            found = _search(spec, ev, box, obj, s, scheme, u_random, bar)
            rows.append(found["row"])
            history += found["history"]
            runs.append(found["runs"])
            scenarios[scheme] = scenario_table(spec, scheme, found["values"], found["index"])
    finally:
        if bar is not None:
            bar.close()
    table = pd.DataFrame(rows)
    manifest = _manifest(spec, s, obj, box, ev, time.perf_counter() - t0)
    return WorstResult(
        table, pd.DataFrame(history), scenarios, manifest, pd.concat(runs, ignore_index=True)
    )


def _search(spec, ev, box: Box, obj: Objective, s: WorstSettings, scheme: str, u_random, bar):
    """The random baseline and the search of one scheme: its worst.csv row, history and
    every run."""
    # deferred: cmaes, as in tuning/cmaes.py: only the search needs it
    from cmaes import CMA

    B, P, n0 = s.budget, ev.size, s.initial
    hist: list[dict] = []

    runs: list = []

    def record(method, u, index, m, b):
        vals = box.values(u)
        runs.append(pd.DataFrame({"scheme": scheme, "method": method, "draw": index, **vals,
                                  "objective": obj.shown(b), obj.metric: m[obj.metric],
                                  "diverged": m["diverged"]}))  # fmt: skip

    def run(u, index, method):
        m = ev(scheme, box.values(u), index)
        if bar is not None:
            bar.update(len(index))
        b = obj.badness(m)
        record(method, u, index, m, b)
        return m, b

    # 1. the random baseline (its first n0 points are the search's initial batch)
    m_rand, b_rand = run(u_random, np.arange(B), "random")
    for n in range(P, B + P, P):
        n = min(n, B)
        hist.append({"scheme": scheme, "method": "random", "evaluations": n,
                     "best": obj.shown(float(np.max(b_rand[:n])))})  # fmt: skip
    # 2. the initial batch
    b0 = b_rand[:n0]
    order = np.argsort(-b0, kind="stable")
    best = {"b": float(b0[order[0]]), "u": u_random[order[0]], "index": int(order[0]),
            "by": "initial", "m": {k: v[order[0]] for k, v in m_rand.items()}}  # fmt: skip
    evals = n0
    hist.append({"scheme": scheme, "method": "search", "evaluations": evals,
                 "best": obj.shown(best["b"])})  # fmt: skip
    # 3. CMA-ES, restarted from the next-worst initial point when it stops
    d_c = sum(not a.discrete for a in box.axes)
    grad_cost = (1 + d_c) * s.gradient_steps if d_c else 0
    gens = restarts = 0
    opt = None
    next_index = B
    while math.isfinite(best["b"]) and evals + P + grad_cost <= B:
        if opt is None or opt.should_stop():
            if opt is not None:
                restarts += 1
            start = u_random[order[restarts % n0]]
            bounds = np.tile([-MARGIN, 1 + MARGIN], (box.d, 1))
            opt = CMA(mean=start.astype(np.float64), sigma=s.sigma, bounds=bounds,
                      population_size=P, seed=spec.settings.seed + restarts)  # fmt: skip
        z = np.stack([opt.ask() for _ in range(P)])
        u = to_box(z)
        index = np.arange(next_index, next_index + P)
        next_index += P
        m, b = run(u, index, "cmaes")
        evals += P
        gens += 1
        i = int(np.argmax(b))
        if b[i] > best["b"]:
            best = {"b": float(b[i]), "u": u[i], "index": int(index[i]), "by": "cmaes",
                    "m": {k: v[i] for k, v in m.items()}}  # fmt: skip
        hist.append({"scheme": scheme, "method": "search", "evaluations": evals,
                     "best": obj.shown(best["b"])})  # fmt: skip
        if not np.all(np.isfinite(b)):
            break  # a diverged (or non-finite) point: nothing is worse
        opt.tell([(zi, -float(bi)) for zi, bi in zip(z, b, strict=True)])
    # 4. forward-mode gradient ascent from the best point
    if s.gradient_steps and d_c and math.isfinite(best["b"]):
        best, used, trials = _ascend(spec, box, obj, s, scheme, best)
        for u, b, m in trials:
            record("gradient", u[None], np.array([best["index"]]), m, np.array([b]))
        evals += used
        hist.append({"scheme": scheme, "method": "search", "evaluations": evals,
                     "best": obj.shown(best["b"])})  # fmt: skip
    values = {k: v[0].item() for k, v in box.values(best["u"][None]).items()}
    r_i = int(np.argmax(b_rand))
    r_vals = {k: v[0].item() for k, v in box.values(u_random[r_i][None]).items()}
    worst, rand = obj.shown(best["b"]), obj.shown(float(b_rand[r_i]))
    gain = _gain(best["b"], float(b_rand[r_i]))
    row = {
        "scheme": scheme,
        "objective": obj.label,
        "sense": obj.sense,
        "worst": worst,
        "metric": obj.metric,
        "value": float(best["m"][obj.metric]),
        "diverged": bool(best["m"]["diverged"]),
        "initial_worst": obj.shown(float(b0[order[0]])),
        "random_worst": rand,
        "random_value": float(m_rand[obj.metric][r_i]),
        "random_diverged": bool(m_rand["diverged"][r_i]),
        "worse_than_random_by": gain,
        "search_wins": bool(gain > 0),
        "found_by": best["by"],
        "budget": B,
        "evaluations": evals,
        "random_evaluations": B,
        "generations": gens,
        "restarts": restarts,
        "draw_index": best["index"],
        **values,
        **{f"random.{k}": v for k, v in r_vals.items()},
    }
    runs = pd.concat(runs, ignore_index=True)
    return {"row": row, "history": hist, "values": values, "index": best["index"], "runs": runs}


def _gain(b_search: float, b_random: float) -> float:
    """How much worse the search's point is than random's (objective units; 0 when both
    diverged, inf when only the search's did)."""
    if math.isinf(b_search) and math.isinf(b_random):
        return 0.0
    return b_search - b_random


def _ascend(spec, box: Box, obj: Objective, s: WorstSettings, scheme: str, best: dict):
    """Forward-mode gradient ascent over the continuous sides from `best`; (best, runs)."""
    cfg = spec.configs[scheme]
    dtype = float_dtype()
    cont = [j for j, a in enumerate(box.axes) if not a.discrete]
    fixed = {k: v[0] for k, v in box.values(best["u"][None]).items()}
    lo = jnp.asarray([box.axes[j].low for j in cont], dtype)
    span = jnp.asarray([box.axes[j].high - box.axes[j].low for j in cont], dtype)
    rollout = make_rollout(cfg.spec, record=False)
    noise = {NOISE_DRAW: jnp.asarray(best["index"], jnp.int32)} if noise_keys(cfg) else {}

    def f(uc):
        x = lo + uc * span
        vals = {k: jnp.asarray(v, dtype) for k, v in fixed.items()}
        vals.update({box.axes[j].key: x[i] for i, j in enumerate(cont)})
        m, _ = rollout(batched_scenario(cfg.scenario, {**vals, **noise}))
        return obj.traced(m), m["diverged"], m

    def vg(uc):
        def along(t):
            return jax.jvp(lambda u_: f(u_)[0], (uc,), (t,))

        val, dval = jax.vmap(along)(jnp.eye(len(cont), dtype=dtype))
        _, div, m = f(uc)
        return val[0], dval, div, m

    vg = jax.jit(vg)
    u = np.asarray(best["u"], np.float64).copy()
    uc = u[cont]
    val, g, div, m = vg(jnp.asarray(uc, dtype))
    used, eta = len(cont) + 1, s.sigma / 2
    here = float(val)
    trials = [(u.copy(), here, {k: np.asarray(v)[None] for k, v in m.items()})]
    for _ in range(s.gradient_steps - 1):
        g = np.asarray(g, np.float64)
        norm = float(np.linalg.norm(g))
        if not (math.isfinite(norm) and norm > 0) or eta < 1e-9:
            break
        trial = np.clip(uc + eta * g / norm, 0.0, 1.0)
        v2, g2, div2, m2 = vg(jnp.asarray(trial, dtype))
        used += len(cont) + 1
        b2 = math.inf if bool(div2) or not math.isfinite(float(v2)) else float(v2)
        tried = u.copy()
        tried[cont] = trial
        trials.append((tried, b2, {k: np.asarray(v)[None] for k, v in m2.items()}))
        if b2 > here:
            uc, here, g, eta = trial, b2, g2, eta * 1.5
            u[cont] = uc
            mb = {k: np.asarray(v) for k, v in m2.items()}
            if b2 > best["b"]:
                best = {"b": b2, "u": u.copy(), "index": best["index"], "by": "gradient", "m": mb}
            if math.isinf(b2):
                break
        else:
            eta *= 0.5
    return best, used, trials


def scenario_table(spec: SweepSpec, scheme: str, values: dict, index: int) -> dict:
    """The scenario table of a point (the scheme's table of the spec, the values written in,
    the noise stream of its draw index where it has sensor noise); it loads as a config."""
    cfg = spec.configs[scheme]
    t = dict(cfg.table)
    t["scheme"] = cfg.spec.scheme
    for k, v in values.items():
        t = set_path(t, k, _short(v))
    if noise_keys(cfg):
        t = set_path(t, "sensors.seed", spec.settings.seed)
        t = set_path(t, "sensors.draw", int(index))
    _cfg.from_table(t, f"worst_{scheme}.toml", quiet=True)  # it must load
    return t


def _short(v: float) -> float:
    """The shortest decimal that reads back as the same value in the run's float type."""
    return float(str(np.dtype(float_dtype()).type(v)))


def _manifest(spec, s: WorstSettings, obj: Objective, box: Box, ev: Evaluator, wall: float):
    cfg0 = spec.configs[spec.schemes[0]]
    info = ev.info()
    q = obj.requirement
    return {
        "kind": "worst",
        "spec": spec.source,
        "spec_table": spec.table,
        "base": spec.base,
        "schemes": list(spec.schemes),
        "objective": {
            "label": obj.label,
            "metric": obj.metric,
            "sense": obj.sense,
            "requirement": None
            if q is None
            else {"metric": q.metric, "bound": q.bound, "upper": q.upper, "p": q.p},
        },  # fmt: skip
        "settings": dataclasses.asdict(s),
        "box": box.describe(),
        "drawn": list(box.keys),
        "seed": spec.settings.seed,
        "dt": cfg0.spec.dt,
        "n_steps": cfg0.spec.n_steps,
        "t_settle": float(cfg0.scenario.metrics.t_settle),
        "dtype": str(np.dtype(float_dtype())),
        "inputs": {
            n: _metrics.input_kind(SCHEMES[c.spec.scheme].plant, c.scenario.model)
            for n, c in spec.configs.items()
        },
        "drawn_units": {k: resolve(cfg0.scenario, k, k, spec.source)["unit"] for k in box.keys},
        "versions": versions(__version__),
        "platform": jax.default_backend(),
        **info,
        "wall_s": round(wall, 3),
        "overrides": spec.overrides,
    }


def read(out: str | Path) -> WorstResult:
    """The worst-case search in folder `out` (worst.csv, worst_history.csv, manifest.json),
    its files checked against the manifest; a ConfigError when it is not one."""
    out = Path(out)
    try:
        man = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{out}/manifest.json: cannot be read ({exc})") from None
    if man.get("kind") != "worst":
        raise ConfigError(f"{out}: is not the --out folder of `nwmr worst`")
    outdir.verify(out, man)
    scen = {s: read_toml(out / f"worst_{s}.toml") for s in man["schemes"]}
    runs = out / "worst_runs.parquet"
    return WorstResult(
        pd.read_csv(out / "worst.csv"),
        pd.read_csv(out / "worst_history.csv"),
        scen,
        man,
        pd.read_parquet(runs) if runs.is_file() else None,
    )
