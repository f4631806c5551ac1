"""Running a sweep: in memory (`run_sweep`) or into a folder (`sweep_folder`: chunks, resume,
processes).

Both share the chunk loop (`_Runner`): each chunk of draws goes through every scheme's
compiled batch and comes back as a table of drawn values and metrics. `run_sweep(spec)` keeps
the chunks in memory and returns a `SweepResult`; `sweep_folder(spec, out)` writes each chunk to
`out/chunks/` as it finishes (so that `--resume` can skip it), merges them and writes the
same `SweepResult` with `SweepResult.write`: `draws.parquet`, `summary.csv`, `paired.csv`,
`sensitivity.csv` and `manifest.json` (with a severity axis also `curves.csv` and
`curves_paired.csv`, with requirements `margins.csv` and `pass_rates.csv`: `robust`), staged
and moved into place at the end, after an
earlier run's results were removed, under the folder's lock (`outdir`). With several
processes (`jax.distributed`), process i runs chunks i, i + P, i + 2P, ... into the shared
folder and process 0 merges.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import time
from pathlib import Path

import jax
import jaxlib
import numpy as np
import pandas as pd

from . import __version__, budget, compile_cache, metrics, outdir
from . import stats as st
from .batching import batched_scenario, compile_batch, local_mesh, metric_order
from .chunks import (
    chunk_path,
    chunk_size,
    differences,
    fingerprint,
    known_checksums,
    merge_chunks,
    resume_settings,
    sort_draws,
    state_path,
    wait_for_chunks,
)
from .diverged import masked
from .draws import DrawTable
from .dtype import float_dtype
from .progress import bar as progress_bar
from .report import write_report
from .requirements import Requirement, from_tables
from .requirements import describe as describe_requirements
from .results import publish, write_csv, write_json, write_parquet
from .robust import curves as rc
from .robust import margins as rm
from .robust.curves import Axis, cell_differences
from .robust.headline import sentences
from .schemes import SCHEMES
from .specs import ConfigError, warn
from .stats import metric_columns
from .study import study_from_manifest, with_units
from .sweep_spec import SweepSpec, describe, from_any, noise_keys, noise_values, resolve

DATA_FILES = ("draws.parquet", "summary.csv", "paired.csv", "sensitivity.csv")
DETECTION_FILES = ("detection.csv", "detection_summary.csv")  # with [detection] only
# degradation curves (with a severity axis) and tolerance margins (with requirements)
ROBUST_FILES = ("curves.csv", "curves_paired.csv", "margins.csv", "pass_rates.csv")
RESULT_FILES = (*DATA_FILES, *DETECTION_FILES, *ROBUST_FILES, "manifest.json")
# what the CLI draws from a result (removed with an earlier run's results): outdir's list


def _stored(table, key, bins, metrics):
    """The rows of a stored curves table for severity `key` (all of them for None), or None
    where they must be recomputed: other `bins` or `metrics` asked for, no table, or `key`
    not one of its axes."""
    if bins is not None or metrics is not None or table is None:
        return None
    if key is None:
        return table
    if key in set(table["axis"]):
        return table[table["axis"] == key].reset_index(drop=True)
    return None


@dataclasses.dataclass
class SweepResult:
    """A finished sweep: one row per (draw, scheme) in `draws`, the statistics, the manifest.

    With grid axes, `summary` and `paired` hold the pooled rows (`pooled` True) and one group
    of rows per grid cell (the grid values as columns; `stats.by_cell`). With a severity axis
    (a grid axis, `severity = true` or `[[curve]]`), `curves` and `curves_paired` hold the
    degradation curves; with requirements, `margins` and `pass_rates` the tolerance margins
    (`robust.curves`, `robust.margins`). The methods `curves`, `curve_pairs`, `margins`,
    `cell_paired`, `curve_figure`, `margin_figure` and `headline` give them from a notebook,
    recomputed from the draws where other settings are asked for.

    What `nwmr sweep` writes and draws, from Python: `figures()` (the figures as matplotlib
    Figures), `write(out)` (the files, the figures and report.html), `report(out)` (the
    same, returning the report's path), `SweepResult.read(out)` (a folder's result back).
    """

    draws: object  # pandas.DataFrame (pandas is imported lazily)
    summary: object
    paired: object
    sensitivity: object
    manifest: dict
    detection: object = None  # per threshold: p_fa, p_d (with [detection] only)
    detection_summary: object = None  # AUC and the operating point at detection.target_pfa
    curves_table: object = None  # curves.csv: statistics per severity bin (robust.curves)
    curves_paired: object = None  # curves_paired.csv: paired comparisons per bin
    margins_table: object = None  # margins.csv: pass rates and tolerance margins
    pass_rates: object = None  # pass_rates.csv: per bin pass rates and the isotonic fit

    @classmethod
    def read(cls, out: str | Path) -> SweepResult:
        """The result files of sweep folder `out`; `ConfigError` (one line) when a file is
        missing, cannot be read or is not the one its manifest was written with."""
        out = Path(out)
        if not (out / "manifest.json").is_file():
            raise ConfigError(
                f"{out}: has no manifest.json; is it the --out folder of `nwmr sweep`?"
            )
        manifest = outdir.read_manifest(out)
        if outdir.study_kind(out, manifest) == "comparison":
            raise ConfigError(
                f"{out}: is a tuned comparison; read its sweeps {out}/default and {out}/tuned"
            )
        if not {"schemes", "drawn", "plots"} <= set(manifest):
            raise ConfigError(f"{out}/manifest.json: cannot be read (not a sweep manifest)")
        outdir.verify(out, manifest)  # every file it lists, before any is trusted
        for f in DATA_FILES:
            if not (out / f).is_file():
                raise ConfigError(f"{out}: has no {f}; is it the --out folder of `nwmr sweep`?")
            if f not in manifest.get("files", {}):
                raise ConfigError(
                    f"{out}: manifest.json lists no checksum of {f} (written by another "
                    "version or by hand); run the sweep again"
                )
        frames = {}
        for f in DATA_FILES:
            try:
                read = pd.read_parquet if f.endswith(".parquet") else pd.read_csv
                frames[f] = read(out / f)
            except Exception as exc:  # noqa: BLE001 - pyarrow and pandas raise many kinds
                raise ConfigError(
                    f"{out}/{f}: cannot be read ({type(exc).__name__}); run the sweep again"
                ) from None
        opt = {}
        for f in (*DETECTION_FILES, *ROBUST_FILES):
            if f in manifest.get("files", {}):  # verified above; a stray copy is not read
                try:
                    opt[f] = pd.read_csv(out / f)
                except Exception as exc:  # noqa: BLE001 - pandas raises many kinds
                    raise ConfigError(
                        f"{out}/{f}: cannot be read ({type(exc).__name__}); run the sweep again"
                    ) from None
        return cls(
            frames["draws.parquet"],
            frames["summary.csv"],
            frames["paired.csv"],
            frames["sensitivity.csv"],
            manifest,
            opt.get("detection.csv"),
            opt.get("detection_summary.csv"),
            *(opt.get(f) for f in ROBUST_FILES),
        )

    def figures(self, metrics=None, bins: int | None = None) -> list[tuple[str, object]]:
        """Every figure of this sweep as (file name, matplotlib Figure) pairs, the ones `nwmr
        sweep` writes (`figures.sweep_figure_set`): per metric (default: the spec's plot
        metrics) its distribution, drawn-value and paired figures, the forest plot, and with
        [detection] the ROC and delay figures. Nothing is saved or shown."""
        # deferred: matplotlib, only when figures are drawn (sweep's top level has none)
        from .figures import sweep_figure_set

        return sweep_figure_set(self, metrics, bins)

    def report(self, out: str | Path, figures: bool = True) -> Path:
        """Write this result into folder `out` as `write` does (the files, the figures unless
        `figures` is false, report.html); the path of report.html."""
        return self.write(out, figures=figures, report=True) / "report.html"

    def write(self, out: str | Path, figures: bool = True, report: bool = True) -> Path:
        """Write the result files into `out` (staged, then moved into place, manifest last),
        then, unless asked not to, the figures (PNG, as `nwmr sweep` draws them) and
        report.html; returns `out`.

        An earlier run's results and figures are removed first, so that `out` never mixes
        two runs; the manifest records each file's SHA-256 (`outdir.verify` checks them).
        """
        out = outdir.prepare(out)
        with outdir.Lock(out, "nwmr sweep"):
            # whatever study was in `out` goes (its chunks stay: they may be this sweep's)
            outdir.claim(out, "sweep", keep=("chunks",))
            publish(out, self.manifest, self._write_files)
            if figures:
                # deferred: matplotlib, only when figures are drawn (sweep's top level has none)
                from .figures import write_sweep_figures

                write_sweep_figures(self, out)
            if report:
                write_report(out)
        return out

    def _write_files(self, stage: Path) -> list[str]:
        write_parquet(self.draws, stage / "draws.parquet")
        write_csv(self.summary, stage / "summary.csv")
        write_csv(self.paired, stage / "paired.csv")
        write_csv(self.sensitivity, stage / "sensitivity.csv")
        files = list(DATA_FILES)
        if self.detection is not None:
            write_csv(self.detection, stage / "detection.csv")
            write_csv(self.detection_summary, stage / "detection_summary.csv")
            files += DETECTION_FILES
        for name, table in zip(ROBUST_FILES, self._robust_tables(), strict=True):
            if table is not None:
                write_csv(table, stage / name)
                files.append(name)
        return files

    def _robust_tables(self) -> tuple:
        return self.curves_table, self.curves_paired, self.margins_table, self.pass_rates

    # --- robustness analysis from a notebook (robust/) ------------------------------------

    def _axes(self) -> list:
        axes = self.manifest.get("severity") or []  # none in a folder of an older version
        return [Axis(**{**a, "metrics": tuple(a["metrics"])}) for a in axes]

    def _axis(self, key: str | None, bins: int | None = None, metrics=None):
        """The severity axis `key` (a stored axis, or any drawn key), with `bins`/`metrics`."""
        axes = {a.key: a for a in self._axes()}
        if key is None:
            if not axes:
                raise ConfigError("this sweep has no severity axis; name a drawn key")
            key = next(iter(axes))
        if key in axes:
            ax = axes[key]
        elif key in self.manifest["drawn"]:
            dist = next(d["dist"] for d in self.manifest["draws"] if d["key"] == key)
            discrete = dist in ("grid", "choice")
            ax = Axis(key, discrete=discrete, grid=dist == "grid")
        else:
            drawn = ", ".join(self.manifest["drawn"]) or "none"
            raise ConfigError(f"{key!r}: not a drawn key of this sweep; drawn: {drawn}")
        if bins is not None:
            ax = dataclasses.replace(ax, bins=int(bins))
        if metrics is not None:
            ax = dataclasses.replace(ax, metrics=tuple(metrics))
        return ax

    def _stat_args(self) -> tuple:
        m = self.manifest
        return m.get("bootstrap", 200), m.get("confidence", 0.95), m["seed"]

    def _curve_metrics(self) -> list[str]:
        m = self.manifest
        return list(m.get("curve_metrics") or m["plots"]["metrics"])

    def curves(self, key: str | None = None, bins: int | None = None, metrics=None):
        """The degradation curves (`curves.csv`) as a DataFrame: all of them, or those of
        severity `key`; recomputed from the draws for `bins` equal-count bins, other
        `metrics` or a drawn key that is no severity axis of the spec."""
        stored = _stored(self.curves_table, key, bins, metrics)
        if stored is not None:
            return stored
        ax = self._axis(key, bins, metrics)
        m = self.manifest
        return rc.curves(
            self.draws, m["schemes"], m["drawn"], [ax], self._curve_metrics(), *self._stat_args()
        )

    def curve_pairs(self, key: str | None = None, bins: int | None = None, metrics=None):
        """The paired comparisons per bin (`curves_paired.csv`), as `curves` selects them."""
        stored = _stored(self.curves_paired, key, bins, metrics)
        if stored is not None:
            return stored
        ax = self._axis(key, bins, metrics)
        m = self.manifest
        return rc.curve_pairs(
            self.draws,
            m["schemes"],
            m["drawn"],
            [ax],
            self._curve_metrics(),
            *self._stat_args(),
            m["n_draws"],
            m.get("grid_keys", []),
        )

    def cell_paired(self, scheme: str, key: str, baseline: float, metrics=None):
        """Scheme `scheme` in every cell of grid axis `key` against itself at `key =
        baseline`, draw by draw (the cells share their random values), as a DataFrame."""
        m = self.manifest
        grid = m.get("grid_keys") or [d["key"] for d in m["draws"] if d["dist"] == "grid"]
        if key not in grid:
            raise ConfigError(f"{key!r}: not a grid axis of this sweep; grid: {grid or 'none'}")
        return cell_differences(
            self.draws,
            scheme,
            key,
            float(baseline),
            m["n_draws"],
            grid,
            m["drawn"],
            metrics,
            *self._stat_args(),
        )

    def margins(self, requirements=None, keys=None):
        """The tolerance margins (`margins.csv`) as a DataFrame; recomputed for other
        `requirements` (Requirement objects, or [[requirement]] tables as dicts) or severity
        `keys`."""
        if requirements is None and keys is None and self.margins_table is not None:
            return self.margins_table
        return self._margins(requirements, keys)[0]

    def _margins(self, requirements=None, keys=None):
        m = self.manifest
        if requirements is None:
            reqs = [
                Requirement(r["metric"], r["bound"], r["upper"], r["p"], r["label"])
                for r in m["requirements"]
            ]
        else:
            reqs = list(requirements)
            if reqs and isinstance(reqs[0], dict):
                names = metric_columns(self.draws, m["drawn"])
                reqs = list(from_tables(reqs, names, "requirements"))
        axes = self._axes() if keys is None else [self._axis(k) for k in keys]
        return rm.margins(self.draws, m["schemes"], reqs, axes, *self._stat_args())

    def curve_figure(self, metric: str, key: str | None = None):
        """The degradation curve of `metric` against severity `key` (default: every axis of
        the spec), as a matplotlib Figure (`curve_<metric>.png`)."""
        # deferred: matplotlib, only when a figure is drawn (sweep's top level has none)
        from .robust.plots import curve_figure

        axes = [key] if key is not None else None
        curves = self.curves(key) if key is not None else self.curves_table
        pairs = self.curve_pairs(key) if key is not None else self.curves_paired
        have = sorted(set(curves["metric"])) if curves is not None else []
        if metric not in have:
            raise ConfigError(
                f"{metric!r}: no degradation curve of it in this sweep; curves of: "
                f"{', '.join(have) or 'none (no severity axis)'}; res.curve_figure(metric, "
                "key) with `key` a drawn key computes one"
            )
        return curve_figure(
            curves,
            pairs,
            study_from_manifest(self.manifest),
            metric,
            self.manifest,
            axes,
            self.pass_rates,
        )

    def margin_figure(self):
        """The pass rates per bin, their isotonic fits and the margins (`margins.png`)."""
        # deferred: matplotlib, only when a figure is drawn (sweep's top level has none)
        from .robust.plots import margin_figure

        return margin_figure(
            self.margins(), self.pass_rates, study_from_manifest(self.manifest), self.manifest
        )

    def headline(self) -> list[str]:
        """The headline sentences (what `nwmr sweep` prints first and the report opens with)."""
        return sentences(
            self.manifest, self.summary, self.paired, self.curves_table, self.margins_table
        )


def check_runnable(spec: SweepSpec) -> None:
    """`ConfigError` for a sweep that has nothing to vary: no [[draw]] and no sensor noise
    (with noise, the draws are replicates that differ only in their noise)."""
    noisy = any(noise_keys(cfg) for cfg in spec.configs.values())
    if not spec.draws and not noisy:
        raise ConfigError(
            f"{spec.source}: has no [[draw]]: every draw would run the same scenario; add a "
            "[[draw]] (key, dist, ...) or run the scenario once with `nwmr run`"
        )


def plan(spec: SweepSpec, chunk: int | None = None) -> str:
    """What the sweep will run, in one line: draws, schemes, robot-steps, chunks, devices."""
    n_dev = jax.local_device_count()
    c = chunk_size(spec, n_dev, chunk)
    n_chunks = math.ceil(spec.n_total / c)
    steps = spec.configs[spec.schemes[0]].spec.n_steps
    pad = n_chunks * c - spec.n_total
    text = (
        f"{spec.source}: {spec.n_total} draws x {len(spec.schemes)} schemes "
        f"({', '.join(spec.schemes)}) x {steps} steps = "
        f"{spec.n_total * len(spec.schemes) * steps:.3g} robot-steps, {n_chunks} chunk(s) of "
        f"{c}, {n_dev} {jax.default_backend()} device(s), {jax.process_count()} process(es)"
    )
    if pad >= spec.n_total:
        text += f"; {pad} padding draws (more devices than draws)"
    return text


def check_sizes(spec: SweepSpec, chunk: int | None = None, itemsize: int | None = None) -> None:
    """Refuse, before compiling, a sweep whose draws table or chunk cannot fit in memory."""
    itemsize = itemsize or np.dtype(float_dtype()).itemsize
    n_dev = jax.local_device_count()
    c = chunk_size(spec, n_dev, chunk)
    cols = len(spec.keys) + 2 + max(budget.metric_count(s) for s in spec.schemes)
    table = 3 * spec.n_total * len(spec.schemes) * cols * 8
    budget.check(
        table,
        f"{spec.source}: the draws table of {spec.n_total:.3g} draws x {len(spec.schemes)} schemes",
        "use fewer draws (n_draws, fewer grid values) or split the study into several specs",
    )
    per = max(budget.batch_bytes_per_draw(cfg, itemsize) for cfg in spec.configs.values())
    limit = budget.device_bytes()
    free = limit if limit is not None else budget.available_bytes()
    fits = max(n_dev, int(budget.FRACTION * free / per) // n_dev * n_dev)
    budget.check(
        c * per,
        f"{spec.source}: a chunk of {c} draws",
        f"use a smaller chunk (--chunk {fits} or less)",
        limit,
    )


class _Runner:
    """The chunk loop's core: chunk i of the spec's draws through every scheme's batch."""

    def __init__(self, spec: SweepSpec, chunk: int | None):
        if spec.tuned:
            raise ConfigError(
                f"{spec.source}: has a [tune] table: a tuned comparison runs with `nwmr sweep` "
                "(or nwmr_jax.compare.run), which tunes every scheme first"
            )
        compile_cache.enable()  # a notebook's first sweep: the CLI has turned it on already
        self.spec = spec
        self.mesh = local_mesh()
        self.chunk = chunk_size(spec, self.mesh.devices.size, chunk)
        self.n_chunks = math.ceil(spec.n_total / self.chunk)
        self.table = DrawTable(spec)
        self.row = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("batch"))
        self.steps = spec.configs[spec.schemes[0]].spec.n_steps
        self.compiled: dict = {}
        self.compile_s: dict[str, float] = {}
        self.run_s = 0.0
        self.draws_run = 0

    def frame(self, i: int):
        """Chunk i as a DataFrame: draw, scheme, the drawn values, every metric."""
        spec, c = self.spec, self.chunk
        lo, hi = i * c, min((i + 1) * c, spec.n_total)
        idx = np.arange(lo, lo + c)
        idx[hi - lo :] = hi - 1  # pad the last chunk with copies of its last draw
        vals = self.table.values(idx)
        on_devices = {k: jax.device_put(v, self.row) for k, v in vals.items()}
        for cfg in spec.configs.values():  # each draw's noise stream: its global draw index
            for k, v in noise_values(cfg, idx).items():
                on_devices.setdefault(k, jax.device_put(v, self.row))
        frames = []
        for name, cfg in spec.configs.items():
            keys = spec.keys + noise_keys(cfg)
            p = batched_scenario(cfg.scenario, {k: on_devices[k] for k in keys})
            if name not in self.compiled:
                t0 = time.perf_counter()
                self.compiled[name] = compile_batch(cfg, keys, self.mesh, p)
                self.compile_s[name] = time.perf_counter() - t0
            t0 = time.perf_counter()
            m = self.compiled[name](p)
            m = {k: np.asarray(m[k])[: hi - lo] for k in metric_order(m)}
            m = masked(m)  # a diverged draw's metrics are NaN, not its frozen sums
            self.run_s += time.perf_counter() - t0
            cols = {"draw": idx[: hi - lo], "scheme": name}
            cols.update({k: v[: hi - lo] for k, v in vals.items()})
            cols.update(m)
            frames.append(pd.DataFrame(cols))
        self.draws_run += hi - lo
        return pd.concat(frames, ignore_index=True)

    def rate(self) -> str:
        steps = self.draws_run * len(self.spec.schemes) * self.steps
        return f"{steps / max(self.run_s, 1e-9):.3g} robot-steps/s"

    def info(self, chunks_run: int) -> dict:
        return {
            "chunk": self.chunk,
            "n_chunks": self.n_chunks,
            "chunks_run": chunks_run,
            "devices": [str(d) for d in self.mesh.devices.flat],
            "process_index": jax.process_index(),
            "process_count": jax.process_count(),
            "compile_s": {k: round(v, 3) for k, v in self.compile_s.items()},
            "run_s": self.run_s,
            "robot_steps": self.draws_run * len(self.spec.schemes) * self.steps,
        }


def run_sweep(
    spec: SweepSpec | str | Path | dict, progress: bool = True, chunk: int | None = None
) -> SweepResult:
    """Run every draw of `spec` (a SweepSpec, a spec file or its table) in memory (no files);
    the draws, statistics and manifest.

    >>> import nwmr_jax as nw
    >>> spec = nw.load_sweep_spec({
    ...     "base": "configs/circle_kinematic.toml", "schemes": ["kanayama"], "n_draws": 4,
    ...     "bootstrap": 0,
    ...     "override": {"sim": {"horizon": 0.5}, "metrics": {"t_settle": 0.2}, "faults": []},
    ...     "draw": [{"key": "initial.dy", "dist": "uniform", "low": -0.1, "high": 0.1}],
    ... })
    >>> res = nw.run_sweep(spec, progress=False)
    >>> len(res.draws), res.manifest["n_total"], bool(res.draws["diverged"].any())
    (4, 4, False)
    """
    spec = from_any(spec)
    check_runnable(spec)
    check_sizes(spec, chunk)
    t0 = time.perf_counter()
    r = _Runner(spec, chunk)
    bar = progress_bar(progress, spec.n_total, "sweep", "draw")
    frames = []
    try:
        for i in range(r.n_chunks):
            frames.append(r.frame(i))
            if bar is not None:
                bar.update(min(r.chunk, spec.n_total - i * r.chunk))
                bar.set_postfix_str(r.rate())
    finally:
        if bar is not None:
            bar.close()
    df = sort_draws(spec, pd.concat(frames, ignore_index=True))
    return result_of(spec, df, r.info(r.n_chunks), t0, resumed=False)


def run_chunks(
    spec: SweepSpec,
    out: str | Path,
    chunk: int | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict:
    """Run every chunk of `spec` not yet finished into `out/chunks/`; return run info.

    `stop_after` stops after that many chunks of this call (to simulate an interruption).
    A resumed chunk file that is missing, has no recorded checksum or does not match it is
    recomputed (with a warning). Merging and statistics are `sweep_folder`'s job.
    """
    out = Path(out)
    r = _Runner(spec, chunk)
    c, n_chunks = r.chunk, r.n_chunks
    settings = resume_settings(spec, c)
    fp = fingerprint(spec, c)
    state = state_path(out)
    pid, pcount = jax.process_index(), jax.process_count()
    old = _read_state(state) if resume and state.exists() else {}
    if old:
        check_resume(spec, out, chunk)
    elif pid == 0:
        if (out / "chunks").is_dir():
            for f in (out / "chunks").glob("chunk_*.parquet"):
                f.unlink()
            for f in (out / "chunks").glob("sweep.p*.json"):
                f.unlink()
        write_json({"fingerprint": fp, "chunk": c, "n_chunks": n_chunks,
                    "settings": settings, "checksums": {}}, state)  # fmt: skip
    mine = [i for i in range(n_chunks) if i % pcount == pid]
    sums = known_checksums(out) if old else {}
    todo = [i for i in mine if not (resume and _chunk_ok(out, i, sums))]
    own_state = state_path(out, pid)
    own = _read_state(own_state) if own_state.exists() else {}
    own.setdefault("checksums", {})
    bar = progress_bar(
        progress, spec.n_total, "sweep", "draw", min((len(mine) - len(todo)) * c, spec.n_total)
    )
    run_now = 0
    try:
        for count, i in enumerate(todo):
            if stop_after is not None and count >= stop_after:
                break
            path = write_parquet(r.frame(i), chunk_path(out, i))
            own["checksums"][str(i)] = outdir.sha256(path)
            write_json(own, own_state)
            run_now += 1
            if bar is not None:
                bar.update(min(c, spec.n_total - i * c))
                bar.set_postfix_str(r.rate())
    finally:
        if bar is not None:
            bar.close()
    return r.info(run_now)


def check_resume(spec: SweepSpec, out: Path, chunk: int | None = None) -> None:
    """`ConfigError` naming the differing settings if `out`'s chunks are of another sweep."""
    state = state_path(out)
    if not state.exists():
        return
    c = chunk_size(spec, jax.local_device_count(), chunk)
    old = _read_state(state)
    if old and old.get("fingerprint") != fingerprint(spec, c):
        settings = resume_settings(spec, c)
        diff = differences(old.get("settings"), settings) if "settings" in old else []
        why = "; ".join(diff) if diff else "written by another version of nwmr_jax"
        raise ConfigError(
            f"--resume {out}: its chunks are of a different sweep ({why}); run without "
            "--resume, or resume with the settings it was started with"
        )


def _read_state(path: Path) -> dict:
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError):
        state = None
    if not isinstance(state, dict):
        warn(f"{path}: cannot be read; every chunk is recomputed")
        return {}
    return state


def _chunk_ok(out: Path, i: int, sums: dict[str, str]) -> bool:
    path = chunk_path(out, i)
    if not path.exists():
        if str(i) in sums:  # finished once, then deleted
            warn(f"{path}: missing, though chunks/sweep.json has its checksum; recomputing it")
        return False
    if str(i) not in sums:
        warn(f"{path}: no checksum in chunks/sweep.json (cut off while written?); recomputing it")
        return False
    if outdir.sha256(path) != sums[str(i)]:
        warn(f"{path}: does not match its checksum in chunks/sweep.json (damaged); recomputing it")
        return False
    return True


def init_distributed() -> bool:
    """Join a multi-host run when the usual cluster variables are set; True if joined.

    JAX_COORDINATOR_ADDRESS (host:port), JAX_NUM_PROCESSES and JAX_PROCESS_ID set explicitly;
    otherwise `jax.distributed.initialize()` auto-detects SLURM and Open MPI when
    SLURM_NTASKS or OMPI_COMM_WORLD_SIZE is above 1.
    """
    env = os.environ
    if env.get("JAX_COORDINATOR_ADDRESS"):
        jax.distributed.initialize(
            coordinator_address=env["JAX_COORDINATOR_ADDRESS"],
            num_processes=_env_int("JAX_NUM_PROCESSES", 1),
            process_id=_env_int("JAX_PROCESS_ID", 0),
        )
        return True
    if _env_int("SLURM_NTASKS", 1) > 1 or _env_int("OMPI_COMM_WORLD_SIZE", 1) > 1:
        jax.distributed.initialize()
        return True
    return False


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise ConfigError(f"{name}={raw!r}: must be an integer") from None


def sweep_folder(
    spec: SweepSpec,
    out: str | Path,
    chunk: int | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict | None:
    """Run `spec` into `out` and write every output file; the manifest (None if unfinished).

    Writes `chunks/*.parquet` as chunks finish, then (process 0 only) the `SweepResult`
    files. Figures are the CLI's (`plots.sweep_figures`). Process 0 holds `out`'s lock for
    the whole run and removes an earlier run's results before the first chunk.
    """
    check_runnable(spec)
    check_sizes(spec, chunk)
    out = outdir.prepare(out)
    first = jax.process_index() == 0
    with outdir.Lock(out, "nwmr sweep") if first else contextlib.nullcontext():
        if first:
            if resume:
                check_resume(spec, out, chunk)  # before anything of the old run is removed
            # whatever study was in `out` goes, before the first chunk (run_chunks keeps or
            # clears chunks/ itself: --resume reuses them)
            outdir.claim(out, "sweep", keep=("chunks",))
        t0 = time.perf_counter()
        info = run_chunks(spec, out, chunk, resume, progress, stop_after)
        if stop_after is not None and info["chunks_run"] < info["n_chunks"]:
            if not all(chunk_path(out, i).exists() for i in range(info["n_chunks"])):
                return None
        if not first:
            return None
        if info["process_count"] > 1:
            wait_for_chunks(out, info["n_chunks"])
        df = merge_chunks(spec, out, info["n_chunks"])
        result = result_of(spec, df, info, t0, resume)
        result.write(out, figures=False, report=False)  # the CLI draws them (--no-plot)
    return result.manifest


def result_of(spec: SweepSpec, df, info: dict, t0: float, resumed: bool) -> SweepResult:
    """The statistics and manifest of merged draws `df`."""
    s = spec.settings
    keys, schemes = list(spec.keys), list(spec.schemes)
    cfg0 = spec.configs[schemes[0]]
    manifest = {
        "kind": "sweep",  # whose folder this is (outdir.claim, nwmr report)
        "spec": spec.source,
        "spec_table": spec.table,
        "base": spec.base,
        # where the base scenario was read from, absolute: a report made from another
        # working directory still finds it
        "base_path": str((Path(spec.root) / spec.base).resolve()),
        "schemes": schemes,
        "draws": describe(spec),
        "drawn": keys,
        "n_draws": s.n_draws,
        "grid_shape": list(spec.grid_shape),
        "n_total": spec.n_total,
        "seed": s.seed,
        "chunk": info["chunk"],
        "n_chunks": info["n_chunks"],
        "resumed": resumed,
        "dt": cfg0.spec.dt,
        "n_steps": cfg0.spec.n_steps,
        "dtype": str(np.dtype(float_dtype())),
        "versions": versions(__version__),
        "devices": info["devices"],
        "platform": jax.default_backend(),
        "process_count": info["process_count"],
        "compile_s": info["compile_s"],
        "compile_cache": compile_cache.status(),
        "run_s": round(info["run_s"], 3),
        "wall_s": 0.0,
        "chunks_run": info["chunks_run"],
        "robot_steps_run": info["robot_steps"],
        "robot_steps_per_s": round(info["robot_steps"] / info["run_s"]) if info["run_s"] else 0,
        "plots": {"metrics": list(spec.plot_metrics), "bins": spec.bins},
        # what each scheme's inputs are (effort's unit) and the settling time of *_max
        "inputs": {
            n: metrics.input_kind(SCHEMES[c.spec.scheme].plant, c.scenario.model)
            for n, c in spec.configs.items()
        },
        "t_settle": float(cfg0.scenario.metrics.t_settle),
        "drawn_units": {k: resolve(cfg0.scenario, k, k, spec.source)["unit"] for k in keys},
        "drawn_docs": {k: resolve(cfg0.scenario, k, k, spec.source)["doc"] for k in keys},
        "plants": {n: SCHEMES[c.spec.scheme].plant for n, c in spec.configs.items()},
        "sensors": {n: dataclasses.asdict(c.spec.sensors) for n, c in spec.configs.items()},
        "noise": {n: noise_settings(c.scenario.sensors) for n, c in spec.configs.items()},
        "detection": None,
        "requirements": describe_requirements(spec.requirements),
        "overrides": spec.overrides,
    }
    manifest |= robust_entries(spec)
    det, det_summary, manifest["detection"] = detection_tables(spec, df)
    by = manifest["grid_keys"]
    t1 = time.perf_counter()
    args = (schemes, keys, s.bootstrap, s.confidence, s.seed)
    study = study_from_manifest(manifest)  # the unit column of every per-metric table
    result = SweepResult(
        draws=df,
        summary=with_units(st.by_cell(st.summary, df, by, *args), study),
        paired=with_units(st.by_cell(st.paired, df, by, *args), study),
        sensitivity=st.sensitivity(df, schemes, keys),
        manifest=manifest,
        detection=det,
        detection_summary=det_summary,
    )
    t2 = time.perf_counter()
    robust_tables(spec, result)
    t3 = time.perf_counter()
    manifest["stats_s"] = {"tables": round(t2 - t1, 3), "robust": round(t3 - t2, 3)}
    manifest["wall_s"] = round(time.perf_counter() - t0, 3)
    return result


def curve_metrics(spec: SweepSpec) -> list[str]:
    """The metrics that get degradation curves by default: the plot metrics, then the
    metrics the requirements bound."""
    return list(dict.fromkeys([*spec.plot_metrics, *(r.metric for r in spec.requirements)]))


def robust_entries(spec: SweepSpec) -> dict:
    """What the manifest records for the robustness analysis: the grid axes, the severity
    axes, the default curve metrics, the statistics' settings and each drawn key's doc."""
    cfg0 = spec.configs[spec.schemes[0]]
    return {
        "grid_keys": [d.key for d in spec.grid_draws],
        "severity": [dataclasses.asdict(a) for a in spec.curves],
        "curve_metrics": curve_metrics(spec),
        "bootstrap": spec.settings.bootstrap,
        "confidence": spec.settings.confidence,
        "drawn_docs": {
            k: resolve(cfg0.scenario, k, k, spec.source).get("doc", "") for k in spec.keys
        },
    }


def robust_tables(spec: SweepSpec, result: SweepResult) -> None:
    """Fill `result`'s curves (with a severity axis) and margins (with requirements)."""
    s, df = spec.settings, result.draws
    schemes, keys, axes = list(spec.schemes), list(spec.keys), list(spec.curves)
    args = (s.bootstrap, s.confidence, s.seed)
    if axes:
        ms = curve_metrics(spec)
        result.curves_table = rc.curves(df, schemes, keys, axes, ms, *args)
        grid = [d.key for d in spec.grid_draws]
        result.curves_paired = rc.curve_pairs(df, schemes, keys, axes, ms, *args, s.n_draws, grid)
    if spec.requirements:
        result.margins_table, result.pass_rates = rm.margins(
            df, schemes, spec.requirements, axes, *args
        )


def detection_grids(spec: SweepSpec) -> dict[str, dict[str, tuple]]:
    """{scheme: {estimate: ROC thresholds}} of the schemes with a [detection] table."""
    return {
        n: dict(zip(c.spec.detection.estimates, c.spec.detection.grids, strict=True))
        for n, c in spec.configs.items()
        if c.spec.detection is not None
    }


def detection_tables(spec: SweepSpec, df):
    """(detection, detection_summary, manifest entry) of the draws `df`: per scheme, grid
    cell, estimate and threshold p_fa, p_d with Wilson intervals, delay median / p95; and the
    AUC and the operating point at detection.target_pfa. (None, None, None) without
    [detection]. The grid axes are the cells."""
    grids = detection_grids(spec)
    if not grids:
        return None, None, None
    by = [d.key for d in spec.grid_draws]
    table = st.detection(df, grids, spec.settings.confidence, by)
    for col, what, fix in (
        ("n_fault_free", "no fault-free draw, so p_fa is undefined",
         "draw a fault magnitude with dist = 'choice' and a value 0"),
        ("n_fault", "no draw with a fault, so p_d is undefined",
         "draw a fault magnitude that is not always 0"),
    ):  # fmt: skip
        empty = table.loc[table[col] == 0, "scheme"].unique()
        if len(empty):
            warn(f"{spec.source}: detection: {', '.join(empty)} has {what} (among the draws "
                 f"that did not diverge{', in some grid cell' if by else ''}); {fix}")  # fmt: skip
    target = next(c.spec.detection.target_pfa for n, c in spec.configs.items() if n in grids)
    ops = st.operating_points(table, target, by)
    entry = {"target_pfa": target, "by": by, "estimates": {n: list(g) for n, g in grids.items()}}
    entry["alarms"] = {n: alarm_settings(c) for n, c in spec.configs.items() if n in grids}
    return table, ops, entry


def noise_settings(sensors) -> dict[str, float]:
    """The numbers of a scheme's measurement model (`sensors.SensorParams`, not the seeds),
    for the manifest: what the report's study table says about the noise."""
    return {
        f.name: float(getattr(sensors, f.name))
        for f in dataclasses.fields(sensors)
        if f.name not in ("seed", "draw")
    }


def alarm_settings(cfg) -> dict[str, dict]:
    """Per watched estimate of a config with [detection]: hold, window (None: unbounded) and
    t_start in s, and the ROC threshold grid (low, high, n), for the manifest."""
    det = cfg.spec.detection
    out = {}
    for est, grid, p in zip(det.estimates, det.grids, cfg.scenario.detection, strict=True):
        window = float(p.window)
        out[est] = {
            "hold": float(p.hold),
            "window": window if math.isfinite(window) else None,
            "t_start": float(p.t_start),
            "low": float(min(grid)),
            "high": float(max(grid)),
            "n": len(grid),
        }
    return out


def versions(own: str) -> dict:
    return {
        "nwmr_jax": own,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
