"""What a tune writes: tuned.toml (loadable as a config), history.csv, manifest, figures."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import tomli_w

from .. import __version__, outdir
from .. import config as _cfg
from ..dtype import float_dtype
from ..results import atomic_write, save_figure, signals_deferred, write_csv, write_json
from ..specs import set_path
from ..sweep import versions
from ..sweep_spec import describe
from .heldout import heldout
from .spec import TuneSpec

# --- outputs -------------------------------------------------------------------------------


def tuned_table(spec: TuneSpec, gains: dict[str, float]) -> dict:
    """The base config with the override and `gains` written in (a scenario table)."""
    t = dict(spec.config.table)
    t["scheme"] = spec.config.spec.scheme
    for k, v in gains.items():
        t = set_path(t, k, v)
    return t


def _short(v: float, dtype) -> float:
    """The shortest decimal that reads back as the same `dtype` value."""
    return float(str(np.dtype(dtype).type(v)))


def write_tuned(spec: TuneSpec, best: dict, history: list[dict], out: str | Path):
    """Write tuned.toml (the best gains) and history.csv atomically; the tuned config.

    Called after every new best step (`tune(on_accept=...)`) and at the end."""
    out = Path(out)
    init = history[0]
    gains = {k: _short(best[k], float_dtype()) for k in spec.keys}
    table = tuned_table(spec, gains)
    cfg = _cfg.from_table(table, str(out / "tuned.toml"), quiet=True)  # it must load
    head = [
        f"# Tuned by `nwmr tune {spec.source}` (nwmr_jax {__version__}): the base config",
        f"# {spec.base} with the spec's override and the tuned gains written in.",
        f"# objective {init['objective']:.6g} -> {best['objective']:.6g} "
        f"(best at step {best['step']})",
    ]
    head += [f"#   {k}: {init[k]:.6g} -> {gains[k]:.6g}" for k in spec.keys]
    text = "\n".join(head) + "\n\n" + dumps_toml(table)
    frame = pd.DataFrame(history)
    # the pair together: an interrupt between them left tuned.toml a step ahead of
    # history.csv (the test of SIGTERM during a tune caught it)
    with signals_deferred():
        atomic_write(out / "tuned.toml", lambda tmp: Path(tmp).write_text(text))
        write_csv(frame, out / "history.csv")
    return cfg


def write_outputs(spec: TuneSpec, result: dict, out: str | Path, plot: bool = True) -> dict:
    """Write tuned.toml, history.csv, heldout.csv (the held-out check, `heldout.py`, run
    here unless `result` has it), manifest.json (and figures); return the manifest."""
    out = Path(out)
    dtype = float_dtype()
    best, init = result["best"], result["initial"]
    gains = {k: _short(best[k], dtype) for k in spec.keys}
    cfg = write_tuned(spec, best, result["history"], out)
    hist = pd.DataFrame(result["history"])
    held = result.get("heldout")
    if held is None:
        x0 = [init[k] for k in spec.keys]
        held = heldout(spec, x0, [gains[k] for k in spec.keys])
    files = ["tuned.toml", "history.csv"]
    if len(held):
        write_csv(held, out / "heldout.csv")
        files.append("heldout.csv")
    figures = []
    if plot:
        # deferred: matplotlib, only when figures are drawn
        from .plots import tune_figures

        figures = [save_figure(fig, out / name) for name, fig in tune_figures(spec, cfg, hist)]
    manifest = {
        "kind": "tune",  # whose folder this is (outdir.claim, nwmr report)
        "spec": spec.source,
        "spec_table": spec.table,
        "base": spec.base,
        "base_path": str((Path(spec.sweep.root) / spec.base).resolve()),
        "scheme": spec.config.spec.scheme,
        "gains": [
            {
                "key": g.key,
                "range": g.box(),
                "parametrization": g.kind,
                "initial": g.start,
                "final": gains[g.key],
                "unit": g.unit,
            }
            for g in spec.gains
        ],
        "objective": spec.objective,
        "optimizer": {
            "name": spec.optimizer,
            "gradient": spec.gradient,
            **dataclasses.asdict(spec.settings),
        },
        "gradient_mode": result.get("gradient"),
        "draws": describe(spec.sweep),
        "n_draws": spec.n_total,
        "seed": spec.sweep.settings.seed,
        "search_seed": spec.settings.seed,
        "dt": spec.config.spec.dt,
        "n_steps": spec.config.spec.n_steps,
        "dtype": str(np.dtype(dtype)),
        "versions": versions(__version__),
        "devices": result["devices"],
        "platform": jax.default_backend(),
        "initial_objective": init["objective"],
        "final_objective": best["objective"],
        "initial_terms": {m: init[f"term.{m}"] for m in spec.objective},
        "final_terms": {m: best[f"term.{m}"] for m in spec.objective},
        "best_step": best["step"],
        "history_rows": len(result["history"]),
        "rejected_steps": result["rejected"],
        "rejected_candidates": result["rejected_candidates"],
        "stopped_early": result["stopped_early"],
        "stop_reason": result["stop_reason"],
        # optimizer.name = "auto": the method it ran, its polish share, n / r and why
        "auto": result.get("auto"),
        # forward-equivalents, candidates, gradients, wall time: the totals and each phase's
        "cost": result["cost"],
        "objective_evaluations": result["evaluations"],
        "restarts": result.get("restarts", 0),
        "heldout": {
            "n_draws": spec.heldout_draws,
            "seed": spec.heldout_seed,
            "rows": held.to_dict(orient="records"),
        },
        "compile_s": round(result["compile_s"], 3),
        "run_s": round(result["run_s"], 3),
        "tune_s": round(result["wall_s"], 3),
        "wall_s": round(time.perf_counter() - result["t_start"], 3),
        "figures": [Path(f).name for f in figures],
        # the SHA-256 of every file above, checked by `nwmr report` before it reads one
        "files": outdir.checksums(out, [*files, *(Path(f).name for f in figures)]),
    }
    write_json(manifest, out / "manifest.json")
    return manifest


def dumps_toml(table: dict) -> str:
    """A TOML document of `table` (tomli-w: nested tables, arrays of tables, numbers, strings,
    bools; `tomllib.loads` reads it back as the same table)."""
    return tomli_w.dumps(table)


def spent_line(man: dict) -> str:
    """What the tune spent (the printed summary's line): forward-equivalents against the
    budget, candidates, gradients at their cost, rejected candidates, per phase."""
    c = man["cost"]
    cap = f" of the budget {c['budget']:g}" if c["budget"] else ""
    phases = ", ".join(f"{k} {v['forward_equivalents']:.0f}" for k, v in c["phases"].items())
    grad = (
        f", {c['gradients']} gradient(s) at {c['gradient_cost_x_forward']:.2f}x forward"
        if c["gradients"]
        else ""
    )
    return (
        f"spent {c['forward_equivalents']:.0f} forward-equivalents{cap} ({phases}): "
        f"{c['candidates']} candidate(s){grad}, {man['history_rows'] - 1} step(s) of the cap "
        f"{c['steps']}; {man['rejected_candidates']} rejected (non-finite) candidate(s)"
    )
