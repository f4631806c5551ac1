"""Tuned comparisons: a sweep spec with a [tune] table tunes every compared scheme first.

Is A better than B, or only better tuned? With a [tune] table, `nwmr sweep` (1) tunes each
compared scheme's listed gains on training draws, with the same objective, optimizer and
budget for every scheme, (2) runs the sweep at the default gains into `OUT/default/` and at
the tuned gains into `OUT/tuned/` (each a complete sweep output: draws, summary, paired,
sensitivity, figures), and (3) writes `OUT/comparison.csv` (per scheme and metric: the
mean at default and at tuned gains; per pair: the win rate at default and tuned gains),
`OUT/tuned_gains.toml` and `OUT/manifest.json` (the tuned gains, every tune's result).

    [tune]
    n_draws = 8                  # training draws of the sweep's [[draw]] distributions
    seed = 104                   # must differ from the sweep's seed
    heldout_draws = 0            # optional: each tune's own held-out check (default 0 here)
    override = { sim = { horizon = 30.0 } }   # optional: merged into the tune scenario only
    objective = { pos_iae = 1.0, effort = 1e-6 }
    optimizer = { name = "cmaes", steps = 12 }
    [tune.gains]                 # per compared scheme: its [[gain]] tables (key, low, high)
    gismc = [{ key = "gains.gismc.kappa0" }, { key = "gains.gismc.kappa2" }]
    asmc = [{ key = "gains.asmc.lam" }]

Training draws are disjoint from the sweep's: another seed, and replicate indices after the
sweep's (replicates n_draws ... n_draws + tune.n_draws - 1 of the tune seed; `TuneSpec.
first_replicate`). Equal budget: `optimizer.tol` is set to 0 (every scheme runs all its
steps) and a CMA-ES population defaults to that of the scheme with the most gains.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import outdir
from . import tuning as T
from .results import atomic_write, write_csv, write_json
from .specs import ConfigError, check_keys, merge, set_path
from .sweep import SweepResult, sweep_folder
from .sweep_spec import asked_metrics, asking, read, spec_from_table, warn_notes
from .tuning import spec_from_table as tune_spec_from_table
from .tuning.cmaes import population_size
from .tuning.output import _short, dumps_toml

TUNE_KEYS = {
    "gains": "per compared scheme, its tuned gains: scheme = [{ key = ..., low, high }, ...]",
    "objective": "table of metric = weight (the tune-spec objective), the same for every scheme",
    "optimizer": "the tune-spec optimizer table, the same budget for every scheme",
    "override": "a table merged into the tune scenario only (e.g. a shorter sim.horizon)",
    "n_draws": "training draws (the sweep's [[draw]] distributions, another seed)",
    "seed": "seed of the training draws: must differ from the sweep's seed",
    "heldout_draws": "each tune's own held-out check (default 0: the sweep is the check)",
    "heldout_seed": "seed of that check",
}


@dataclasses.dataclass(frozen=True)
class TunePlan:
    """The validated [tune] table of a sweep spec: one TuneSpec per compared scheme."""

    table: dict
    specs: dict[str, Any]  # scheme -> tune.TuneSpec
    root: str


def _where(msg: str, source: str, scheme: str) -> str:
    """A tune-spec error's key path, rewritten as the sweep spec's [tune] path."""
    rest = msg[len(source) + 2 :] if msg.startswith(f"{source}: ") else msg
    if rest.startswith("gain."):
        rest = f"tune.gains.{scheme}." + rest[len("gain.") :]
    elif rest.startswith("gain:"):
        rest = f"tune.gains.{scheme}:" + rest[len("gain:") :]
    elif not rest.startswith(("tune.", "draw.")):
        rest = "tune." + rest
    return f"{source}: {rest} (scheme {scheme})"


def plan(table: dict, sweep, source: str, root) -> TunePlan:
    """Validate a sweep spec's [tune] table against its parsed sweep (one-line ConfigError)."""

    raw = table.get("tune")
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: tune = {raw!r}: must be a table ([tune])")
    check_keys(raw, TUNE_KEYS, "tune", source)
    gains = raw.get("gains")
    if not isinstance(gains, dict) or not gains:
        raise ConfigError(
            f"{source}: tune.gains: missing; add [tune.gains] with, per compared scheme, "
            f"scheme = [{{ key = 'gains.<group>.<name>' }}, ...] ({', '.join(sweep.schemes)})"
        )
    for name in gains:
        if name not in sweep.schemes:
            raise ConfigError(
                f"{source}: tune.gains.{name}: not one of the compared schemes "
                f"{', '.join(sweep.schemes)}"
            )
    missing = [s for s in sweep.schemes if s not in gains]
    if missing:
        raise ConfigError(
            f"{source}: tune.gains: no gains for {', '.join(missing)}; every compared scheme "
            "is tuned (same objective and budget) or the comparison is not fair"
        )
    if not sweep.draws:
        raise ConfigError(f"{source}: tune: a tuned comparison needs [[draw]] tables")
    seed = raw.get("seed", sweep.settings.seed + 1)
    if seed == sweep.settings.seed:
        raise ConfigError(
            f"{source}: tune.seed = {seed!r}: equals the sweep's seed; the training draws need "
            "another seed than the compared draws"
        )
    over = raw.get("override", {})
    if not isinstance(over, dict):
        raise ConfigError(f"{source}: tune.override = {over!r}: must be a table of keys")
    specs = {}
    for name in sweep.schemes:
        t = {
            "base": table["base"],
            "scheme": name,
            "override": merge(
                merge(table.get("override", {}), table.get("scheme_override", {}).get(name, {})),
                over,
            ),
            "gain": gains[name],
            "draw": table.get("draw", []),
            "seed": seed,
            "heldout_draws": raw.get("heldout_draws", 0),
            **{
                k: raw[k] for k in ("objective", "optimizer", "n_draws", "heldout_seed") if k in raw
            },
        }
        try:
            spec = tune_spec_from_table(t, source, root)
        except ConfigError as exc:
            raise ConfigError(_where(str(exc), source, name)) from None
        specs[name] = dataclasses.replace(
            spec.with_overrides(tol=0.0), first_replicate=sweep.settings.n_draws
        )
    if any(s.optimizer == "cmaes" for s in specs.values()):
        pop = max(population_size(s) for s in specs.values())
        specs = {k: s.with_overrides(population=pop) for k, s in specs.items()}
    return TunePlan(raw, specs, str(root))


def load(obj, root=".", overrides: dict | None = None):
    """A sweep spec (a SweepSpec, a path or a table) read and validated, a [tune] table
    included (`planned`), then its notes shown as warnings: what `nwmr sweep` and
    `nwmr_jax.load_sweep_spec` read specs with."""
    return warn_notes(planned(read(obj, root, overrides)))


def planned(sweep):
    """`sweep` with its [tune] table validated into a `TunePlan` (`sweep.tune`); a spec
    without one, or already planned, as it is. Every reader of a sweep spec that may be a
    tuned comparison (nwmr_jax.load_sweep_spec, `nwmr sweep`) goes through here, so a bad
    [tune] fails with one line before anything runs."""
    if not sweep.tuned or sweep.tune is not None:
        return sweep
    return dataclasses.replace(sweep, tune=plan(sweep.table, sweep, sweep.source, sweep.root))


def tuned_spec(sweep, gains: dict[str, dict[str, float]]):
    """The sweep spec at the tuned gains (scheme_override.<scheme>.gains...), no [tune], with
    the metrics of the default sweep (its [tune] objective may ask for com_*)."""

    t = {k: v for k, v in sweep.table.items() if k != "tune"}
    per = dict(t.get("scheme_override", {}))
    for name, g in gains.items():
        o = per.get(name, {})
        for k, v in g.items():
            o = set_path(o, k, v)
        per[name] = o
    t["scheme_override"] = per
    return asking(spec_from_table(t, sweep.source, sweep.tune.root), asked_metrics(sweep))


def default_spec(sweep):
    return dataclasses.replace(
        sweep, tune=None, table={k: v for k, v in sweep.table.items() if k != "tune"}
    )


def comparison(default_dir: Path, tuned_dir: Path) -> pd.DataFrame:
    """Per scheme and metric the default and tuned mean; per pair the two win rates (from the
    two sweeps' files, each checked against its manifest first: `SweepResult.read`)."""
    rows = []
    d_res, t_res = SweepResult.read(default_dir), SweepResult.read(tuned_dir)
    sd, st = d_res.summary, t_res.summary
    for (_, a), (_, b) in zip(sd.iterrows(), st.iterrows(), strict=True):
        rows.append(
            {
                "kind": "scheme",
                "scheme": a["scheme"],
                "other": "",
                "metric": a["metric"],
                "default": a["mean"],
                "tuned": b["mean"],
                "change": (b["mean"] - a["mean"]) / a["mean"] if a["mean"] else math.nan,
            }
        )
    pd_, pt = d_res.paired, t_res.paired
    for (_, a), (_, b) in zip(pd_.iterrows(), pt.iterrows(), strict=True):
        rows.append(
            {
                "kind": "win_rate",
                "scheme": a["scheme_a"],
                "other": a["scheme_b"],
                "metric": a["metric"],
                "default": a["win_rate_a"],
                "tuned": b["win_rate_a"],
                "change": b["win_rate_a"] - a["win_rate_a"],
            }
        )
    return pd.DataFrame(rows)


def run(sweep, out: str | Path, chunk=None, progress: bool = True, figures=None) -> dict:
    """Tune every scheme, run the sweep at default and tuned gains, write the comparison."""

    t0 = time.perf_counter()
    out = outdir.prepare(out)
    with outdir.Lock(out, f"nwmr sweep {sweep.source}"):  # the CLI's lock already (nested)
        # the folder is this comparison's from the start: an interrupted run leaves no
        # earlier comparison.csv, tuned_gains.toml or manifest.json beside its new sweeps
        outdir.claim(out, "comparison")
        return _run(sweep, out, chunk, progress, figures, t0)


def _run(sweep, out: Path, chunk, progress: bool, figures, t0: float) -> dict:
    gains, tunes = {}, {}
    for name, spec in sweep.tune.specs.items():
        if progress:
            print(f"tune {name}: {len(spec.gains)} gains, {spec.n_total} training draws")
        r = T.tune(spec, progress=progress)
        best = r["best"]
        dtype = np.dtype(T.loop.float_dtype())
        gains[name] = {k: _short(best[k], dtype) for k in spec.keys}
        tunes[name] = {
            "gains": [
                {"key": g.key, "initial": g.start, "tuned": gains[name][g.key]} for g in spec.gains
            ],
            "objective_start": r["initial"]["objective"],
            "objective_tuned": best["objective"],
            "stop_reason": r["stop_reason"],
            "evaluations": r["evaluations"],
            "training_seed": spec.sweep.settings.seed,
            "training_replicates": [
                spec.first_replicate,
                spec.first_replicate + spec.sweep.settings.n_draws,
            ],
            "wall_s": round(r["wall_s"], 3),
        }
    mans = {}
    for kind, s in (("default", default_spec(sweep)), ("tuned", tuned_spec(sweep, gains))):
        mans[kind] = sweep_folder(s, out / kind, chunk, progress=progress)
        if figures is not None:
            figures(out / kind, s)
    table = comparison(out / "default", out / "tuned")
    write_csv(table, out / "comparison.csv")
    text = "# tuned gains of the comparison (scheme_override tables)\n\n" + dumps_toml(
        {"scheme_override": {k: _nest(v) for k, v in gains.items()}}
    )

    atomic_write(out / "tuned_gains.toml", lambda tmp: Path(tmp).write_text(text))
    files = ("comparison.csv", "tuned_gains.toml", "default/manifest.json", "tuned/manifest.json")
    manifest = {
        "kind": "comparison",
        "spec": sweep.source,
        "spec_table": sweep.table,
        "schemes": list(sweep.schemes),
        "tuned_gains": gains,
        "tunes": tunes,
        "default": "default/manifest.json",
        "tuned": "tuned/manifest.json",
        "wall_s": round(time.perf_counter() - t0, 3),
        # the two sweeps' manifests hold their own files' checksums: a chain of trust
        "files": outdir.checksums(out, files),
    }
    write_json(manifest, out / "manifest.json")
    return manifest


def _nest(flat: dict[str, float]) -> dict:
    t: dict = {}
    for k, v in flat.items():
        t = set_path(t, k, v)
    return t
