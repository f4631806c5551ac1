"""Sobol indices of a sweep spec's drawn keys: which draw drives the spread of each metric.

A sweep spec with `[sensitivity] method = "sobol"` (or `nw.sobol(spec)` on any spec) runs a
Saltelli sample instead of the random draws: SALib's `sample.sobol` (a scrambled Sobol'
sequence, seeded by the spec's seed) gives N (d + 2) points of the unit cube [0, 1)^d for
d drawn keys and base sample N (`n_base`), each row of the blocks A, AB_1, ..., AB_d, B of
Saltelli et al. (2010). Each coordinate is mapped through its draw's inverse CDF, so the
indices are those of the spread that the spec's own distributions give (uniform: the box;
normal, truncnormal, lognormal: their quantiles; choice: its weights; a grid axis: its values,
equally likely). Every scheme runs every row through the sweep's compiled batch
(`box.Evaluator`), and SALib's `analyze.sobol` gives per scheme, metric and key:

- S1, the first-order index (Saltelli 2010's estimator): the share of the metric's variance
  that the key explains alone;
- ST, the total index (Jansen's estimator): its share including every interaction; a key
  with no effect has ST = 0 (each AB_i row then repeats its A row);
- their intervals: SALib's bootstrap over the N base rows (`resamples`), at the spec's
  `confidence`, a normal interval S -+ z sd (`<S>_low`, `<S>_high`; `<S>_conf` the half-width).

What a Sobol sweep writes (`SobolResult.write`): `draws.parquet` (one row per sample point and
scheme: `draw` its row, `block` A / AB.<key> / B, the drawn values, every metric, diverged),
`sobol.csv` (the indices), `sobol_<metric>.png` per analysed metric, `manifest.json` (kind
"sobol") and, from the command line, `report.html`. It does not write `summary.csv`,
`paired.csv` or `sensitivity.csv`: their statistics (bootstrap intervals, win rates, rank
correlations) assume independent draws, which the rows of a Saltelli sample are not (the
AB_i rows repeat A's columns); run the spec without [sensitivity] for them.

Limits, said rather than hidden: a scheme with a diverged (or non-finite) row has no
variance to share out, so its indices are NaN (`n_diverged` says how many rows); with sensor
noise every row uses the same noise stream (draw index 0), so the indices are those of the
drawn keys for that one realisation of the noise.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pandas as pd

from .. import __version__, budget, outdir
from .. import metrics as _metrics
from ..draws import Draw
from ..dtype import float_dtype
from ..progress import bar as progress_bar
from ..results import publish, save_figure, write_csv, write_parquet
from ..schemes import SCHEMES
from ..specs import ConfigError
from ..sweep import versions
from ..sweep_spec import SweepSpec, describe, from_any, resolve, spec_from_table
from .box import Evaluator
from .output import sobol_figure

U_EDGE = 1e-12  # unit coordinates are kept in [U_EDGE, 1 - U_EDGE] (finite normal quantiles)


def quantile(draw: Draw, u: np.ndarray) -> np.ndarray:
    """`draw`'s inverse CDF at `u` in (0, 1) (float64): the value a Sobol row gets."""
    # deferred: scipy, SALib's own dependency (the optional robust extra)
    from scipy.special import ndtr, ndtri

    u = np.clip(np.asarray(u, np.float64), U_EDGE, 1 - U_EDGE)
    a = draw.args
    if draw.dist == "uniform":
        return a["low"] + u * (a["high"] - a["low"])
    if draw.dist == "normal":
        return a["mean"] + a["std"] * ndtri(u)
    if draw.dist == "lognormal":
        return np.exp(a["mu"] + a["sigma"] * ndtri(u))
    if draw.dist == "truncnormal":
        lo, hi = (ndtr((a[k] - a["mean"]) / a["std"]) for k in ("low", "high"))
        x = a["mean"] + a["std"] * ndtri(lo + u * (hi - lo))
        return np.clip(x, a["low"], a["high"])
    values = np.asarray(draw.values, np.float64)
    if draw.dist == "choice":
        w = np.asarray(draw.weights, np.float64)
        cdf = np.cumsum(w) / w.sum()
        return values[np.minimum(np.searchsorted(cdf, u, side="right"), len(values) - 1)]
    n = len(values)  # a grid axis: each value equally likely
    return values[np.minimum((u * n).astype(np.int64), n - 1)]


def blocks(keys, n_base: int) -> np.ndarray:
    """The block of each row of SALib's sample (no second order): per base row A, AB.<key>
    for each key, B."""
    one = ["A", *(f"AB.{k}" for k in keys), "B"]
    return np.tile(np.asarray(one, dtype=object), n_base)


@dataclasses.dataclass
class SobolResult:
    """A finished Sobol study: `indices` (sobol.csv), `draws` (draws.parquet), `manifest`."""

    indices: Any  # pandas.DataFrame
    draws: Any
    manifest: dict

    def figure(self, metric: str):
        """The Figure of `metric`'s indices (sobol_<metric>.png)."""
        return sobol_figure(self.indices, self.manifest, metric)

    def figures(self) -> list[tuple[str, object]]:
        return [(f"sobol_{m}.png", self.figure(m)) for m in self.manifest["sobol"]["metrics"]]

    def write(self, out: str | Path, figures: bool = True) -> Path:
        """draws.parquet, sobol.csv, the figures (with `figures`) and manifest.json into
        `out`, staged and moved into place, manifest last; an earlier sweep's or Sobol
        study's results and figures are removed first."""
        out = outdir.prepare(out)
        with outdir.Lock(out, "nwmr sweep (sobol)"):
            outdir.claim(out, "sobol")  # whatever study was there goes (with a warning)

            def files(stage: Path) -> list[str]:
                write_parquet(self.draws, stage / "draws.parquet")
                write_csv(self.indices, stage / "sobol.csv")
                names = ["draws.parquet", "sobol.csv"]
                for name, fig in self.figures() if figures else ():
                    save_figure(fig, stage / name)
                    names.append(name)
                return names

            publish(out, self.manifest, files)
        return out


def with_settings(spec: SweepSpec, **kw) -> SweepSpec:
    """`spec` with [sensitivity] method = "sobol" and the keys `kw` (those not None) set,
    read again as a spec file would be (a bad value is a one-line ConfigError)."""
    kw = {k: (list(v) if isinstance(v, tuple) else v) for k, v in kw.items() if v is not None}
    if spec.sobol is not None and not kw:
        return spec
    sens = {**(spec.table.get("sensitivity") or {}), "method": "sobol", **kw}
    new = spec_from_table({**spec.table, "sensitivity": sens}, spec.source, spec.root)
    return dataclasses.replace(new, overrides=spec.overrides, tune=spec.tune)


def require_salib(source: str) -> None:
    """`ConfigError` (one line) where SALib, an optional dependency, is not installed."""
    if importlib.util.find_spec("SALib") is None:
        raise ConfigError(
            f"{source}: [sensitivity] method = 'sobol' needs SALib, an optional dependency: "
            "pip install 'nwmr_jax[robust]' (or pip install SALib)"
        )


def batch_size(spec: SweepSpec, chunk: int | None = None) -> int:
    """The batch of a Sobol study: the rows split into equal batches of at most `chunk`
    (default: the spec's chunk), so that the last one is not mostly padding."""
    rows = spec.sobol.n_base * (len(spec.draws) + 2)
    return math.ceil(rows / math.ceil(rows / (chunk or spec.settings.chunk)))


def check_sizes(spec: SweepSpec, chunk: int | None = None) -> None:
    """Refuse, before compiling, a study whose draws table or batch cannot fit in memory
    (`budget`, as `sweep.check_sizes` does for a sweep)."""
    rows = spec.sobol.n_base * (len(spec.draws) + 2)
    cols = len(spec.keys) + 3 + max(budget.metric_count(s) for s in spec.schemes)
    budget.check(
        3 * rows * len(spec.schemes) * cols * 8,
        f"{spec.source}: the draws table of {rows} Sobol rows x {len(spec.schemes)} schemes",
        "use a smaller sensitivity.n_base or fewer schemes",
    )
    itemsize = np.dtype(float_dtype()).itemsize
    per = max(budget.batch_bytes_per_draw(cfg, itemsize) for cfg in spec.configs.values())
    budget.check(
        batch_size(spec, chunk) * per,
        f"{spec.source}: a batch of {batch_size(spec, chunk)} rows",
        "use a smaller chunk (--chunk)",
        budget.device_bytes(),
    )


def sobol(
    spec: SweepSpec | str | Path | dict,
    *,
    metrics=None,
    n_base: int | None = None,
    resamples: int | None = None,
    chunk: int | None = None,
    progress: bool = False,
) -> SobolResult:
    """Sobol first-order and total indices, with intervals, of `spec`'s drawn keys for every
    scheme and metric (a SweepSpec, a spec file or its table).

    `metrics`, `n_base`, `resamples` override the spec's [sensitivity] table (a spec without
    one runs with its defaults: the plot metrics, base sample 1024); `chunk` the batch
    size (default: the spec's chunk). Returns a `SobolResult`: `.indices` and `.draws` are
    DataFrames, `.figure(metric)` a Figure, `.write(out)` what `nwmr sweep` writes.
    """
    t0 = time.perf_counter()
    spec = from_any(spec)
    require_salib(spec.source)
    # deferred: SALib, an optional extra (require_salib says how to install it)
    from SALib.analyze import sobol as analyze
    from SALib.sample import sobol as sample

    if spec.tuned:
        raise ConfigError(
            f"{spec.source}: has a [tune] table: a Sobol study runs at the spec's gains; "
            "remove [tune] or [sensitivity]"
        )
    if not spec.draws:
        raise ConfigError(f"{spec.source}: has no [[draw]]: Sobol indices need drawn keys")
    spec = with_settings(spec, metrics=metrics, n_base=n_base, resamples=resamples)
    s = spec.sobol
    keys = list(spec.keys)
    d, n = len(keys), s.n_base
    problem = {"num_vars": d, "names": keys, "bounds": [[0.0, 1.0]] * d}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SALib's note on N and skip_values: N is a power of 2
        u = sample.sample(problem, n, calc_second_order=False, seed=spec.settings.seed)
    rows = len(u)
    values = {k: quantile(dr, u[:, j]).astype(float_dtype()) for j, (k, dr) in
              enumerate(zip(keys, spec.draws, strict=True))}  # fmt: skip
    check_sizes(spec, chunk)
    ev = Evaluator(spec, batch_size(spec, chunk))
    bar = progress_bar(progress, rows * len(spec.schemes), "sobol", "run")
    frames, out = [], []
    block = blocks(keys, n)
    try:
        for scheme in spec.schemes:
            m = {}
            for lo in range(0, rows, ev.size):
                hi = min(lo + ev.size, rows)
                part = ev(scheme, {k: v[lo:hi] for k, v in values.items()}, np.zeros(hi - lo))
                for k, v in part.items():
                    m.setdefault(k, []).append(v)
                if bar is not None:
                    bar.update(hi - lo)
            m = {k: np.concatenate(v) for k, v in m.items()}
            frames.append(pd.DataFrame({"draw": np.arange(rows), "scheme": scheme,
                                        "block": block, **values, **m}))  # fmt: skip
            out += _indices(analyze, problem, scheme, m, s, spec)
    finally:
        if bar is not None:
            bar.close()
    indices = pd.DataFrame(out)
    manifest = _manifest(spec, ev, rows, time.perf_counter() - t0)
    return SobolResult(indices, pd.concat(frames, ignore_index=True), manifest)


def _indices(analyze, problem: dict, scheme: str, m: dict, s, spec: SweepSpec) -> list[dict]:
    keys, conf = problem["names"], spec.settings.confidence
    div = np.asarray(m["diverged"], bool)
    rows = []
    for metric in s.metrics:
        y = np.asarray(m[metric], np.float64)
        bad = div | ~np.isfinite(y)
        spread = bool(np.ptp(y[~bad]) > 0) if (~bad).any() else False
        if bad.any() or not spread:
            res = {k: np.full(len(keys), np.nan) for k in ("S1", "S1_conf", "ST", "ST_conf")}
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                # seed + 1: SALib takes seed 0 for "no seed" (its global generator)
                res = analyze.analyze(problem, y, calc_second_order=False,
                                      num_resamples=s.resamples, conf_level=conf,
                                      seed=spec.settings.seed + 1)  # fmt: skip
        for j, k in enumerate(keys):
            row = {"scheme": scheme, "metric": metric, "key": k}
            for idx in ("S1", "ST"):
                v, h = float(res[idx][j]), float(res[f"{idx}_conf"][j])
                row.update({idx: v, f"{idx}_conf": h, f"{idx}_low": v - h, f"{idx}_high": v + h})
            ok = y[~bad]
            row["mean"] = float(np.mean(ok)) if len(ok) else math.nan
            row["std"] = float(np.std(ok)) if len(ok) else math.nan
            row.update({"n_base": s.n_base, "runs": len(y), "n_diverged": int(bad.sum())})
            rows.append(row)
    return rows


def _manifest(spec: SweepSpec, ev: Evaluator, rows: int, wall: float) -> dict:
    s = spec.sobol
    cfg0 = spec.configs[spec.schemes[0]]
    return {
        "kind": "sobol",
        "spec": spec.source,
        "spec_table": spec.table,
        "base": spec.base,
        "schemes": list(spec.schemes),
        "draws": describe(spec),
        "drawn": list(spec.keys),
        "n_total": rows,
        "seed": spec.settings.seed,
        "sobol": {
            "n_base": s.n_base,
            "runs_per_scheme": rows,
            "resamples": s.resamples,
            "confidence": spec.settings.confidence,
            "metrics": list(s.metrics),
            "second_order": False,
            "noise_draw": 0,
        },
        "dt": cfg0.spec.dt,
        "n_steps": cfg0.spec.n_steps,
        "t_settle": float(cfg0.scenario.metrics.t_settle),
        "dtype": str(np.dtype(float_dtype())),
        "inputs": {
            n: _metrics.input_kind(SCHEMES[c.spec.scheme].plant, c.scenario.model)
            for n, c in spec.configs.items()
        },
        "drawn_units": {k: resolve(cfg0.scenario, k, k, spec.source)["unit"] for k in spec.keys},
        "plots": {"metrics": list(s.metrics), "bins": spec.bins},
        "versions": versions(__version__),
        "platform": jax.default_backend(),
        **ev.info(),
        "robot_steps_run": rows * len(spec.schemes) * cfg0.spec.n_steps,
        "wall_s": round(wall, 3),
        "overrides": spec.overrides,
    }


def read(out: str | Path) -> SobolResult:
    """The Sobol study in folder `out`, its files checked against the manifest."""
    out = Path(out)
    try:
        man = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{out}/manifest.json: cannot be read ({exc})") from None
    if man.get("kind") != "sobol":
        raise ConfigError(f"{out}: is not the --out folder of a Sobol sweep")
    outdir.verify(out, man)
    return SobolResult(pd.read_csv(out / "sobol.csv"), pd.read_parquet(out / "draws.parquet"), man)
