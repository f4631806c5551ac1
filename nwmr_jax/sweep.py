"""Running a sweep: chunks of draws through the compiled batch, resume, several processes.

`sweep(spec, out)` runs every chunk into `out/chunks/`, merges them (process 0) and writes
`draws.parquet`, `summary.csv`, `paired.csv`, `sensitivity.csv` and `manifest.json`. With
several processes (`jax.distributed`), process i runs chunks i, i + P, i + 2P, ... into the
shared output folder and process 0 merges.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

import jax
import numpy as np

from . import metrics
from .batch import batched_scenario, compile_batch, local_mesh, metric_order
from .chunks import chunk_path, chunk_size, fingerprint, merge_chunks, wait_for_chunks
from .draws import DrawTable
from .schemes import SCHEMES
from .sim import float_dtype
from .specs import ConfigError
from .sweep_spec import NOISE_DRAW, SweepSpec, describe, noise_keys, resolve


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    chunk: int | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict:
    """Run every chunk of `spec` not yet finished into `out/chunks/`; return run info.

    `stop_after` stops after that many chunks of this call (to simulate an interruption).
    Merging and statistics are `finish_sweep`'s job.
    """
    import pandas as pd

    from .results import write_json, write_parquet

    out = Path(out)
    mesh = local_mesh()
    n_dev = mesh.devices.size
    c = chunk_size(spec, n_dev, chunk)
    n_chunks = math.ceil(spec.n_total / c)
    fp = fingerprint(spec, c)
    state = out / "chunks" / "sweep.json"
    pid, pcount = jax.process_index(), jax.process_count()
    if resume and state.exists():
        old = json.loads(state.read_text())
        if old.get("fingerprint") != fp:
            raise ConfigError(
                f"--resume {out}: holds chunks of a different sweep (spec, dtype or chunk size "
                f"differ: chunk was {old.get('chunk')}, now {c}); run without --resume"
            )
    elif pid == 0:
        if (out / "chunks").is_dir():
            for f in (out / "chunks").glob("chunk_*.parquet"):
                f.unlink()
        write_json({"fingerprint": fp, "chunk": c, "n_chunks": n_chunks}, state)
    mine = [i for i in range(n_chunks) if i % pcount == pid]
    todo = [i for i in mine if not (resume and chunk_path(out, i).exists())]

    table = DrawTable(spec)
    noisy = any(noise_keys(cfg) for cfg in spec.configs.values())
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    steps = spec.configs[spec.schemes[0]].spec.n_steps
    compiled, compile_s = {}, {}
    bar = _bar(progress, spec.n_total, len(mine) - len(todo), c, spec.n_total)
    t_run, done_draws = 0.0, 0
    for count, i in enumerate(todo):
        if stop_after is not None and count >= stop_after:
            break
        lo, hi = i * c, min((i + 1) * c, spec.n_total)
        idx = np.arange(lo, lo + c)
        idx[hi - lo :] = hi - 1  # pad the last chunk with copies of its last draw
        vals = table.values(idx)
        on_devices = {k: jax.device_put(v, row) for k, v in vals.items()}
        if noisy:  # the noise stream of each draw is its global draw index
            on_devices[NOISE_DRAW] = jax.device_put(idx.astype(np.int32), row)
        frames = []
        for name, cfg in spec.configs.items():
            keys = spec.keys + noise_keys(cfg)
            p = batched_scenario(cfg.scenario, {k: on_devices[k] for k in keys})
            if name not in compiled:
                t0 = time.perf_counter()
                compiled[name] = compile_batch(cfg, keys, mesh, p)
                compile_s[name] = time.perf_counter() - t0
            t0 = time.perf_counter()
            m = compiled[name](p)
            m = {k: np.asarray(m[k])[: hi - lo] for k in metric_order(m)}
            t_run += time.perf_counter() - t0
            cols = {"draw": idx[: hi - lo], "scheme": name}
            cols.update({k: v[: hi - lo] for k, v in vals.items()})
            cols.update(m)
            frames.append(pd.DataFrame(cols))
        write_parquet(pd.concat(frames, ignore_index=True), chunk_path(out, i))
        done_draws += hi - lo
        if bar is not None:
            bar.update(hi - lo)
            bar.set_postfix_str(
                f"{done_draws * len(spec.schemes) * steps / max(t_run, 1e-9):.3g} robot-steps/s"
            )
    if bar is not None:
        bar.close()
    return {
        "chunk": c,
        "n_chunks": n_chunks,
        "chunks_run": min(len(todo), stop_after if stop_after is not None else len(todo)),
        "devices": [str(d) for d in mesh.devices.flat],
        "process_index": pid,
        "process_count": pcount,
        "compile_s": {k: round(v, 3) for k, v in compile_s.items()},
        "run_s": t_run,
        "robot_steps": done_draws * len(spec.schemes) * steps,
    }


def _bar(progress: bool, total: int, done_chunks: int, c: int, n_total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total, initial=min(done_chunks * c, n_total), unit="draw", unit_scale=True,
        desc="sweep", dynamic_ncols=True,
    )  # fmt: skip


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
            num_processes=int(env.get("JAX_NUM_PROCESSES", "1")),
            process_id=int(env.get("JAX_PROCESS_ID", "0")),
        )
        return True
    if int(env.get("SLURM_NTASKS", "1")) > 1 or int(env.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
        jax.distributed.initialize()
        return True
    return False


def sweep(
    spec: SweepSpec,
    out: str | Path,
    chunk: int | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict | None:
    """Run `spec` into `out` and write every output file; the manifest (None if unfinished).

    Writes `chunks/*.parquet` as chunks finish, then (process 0 only) `draws.parquet`,
    `summary.csv`, `paired.csv`, `sensitivity.csv` and `manifest.json`. Figures are the
    CLI's (`plots.sweep_figures`).
    """
    from . import __version__
    from . import stats as st
    from .results import write_csv, write_json, write_parquet

    out = Path(out)
    t0 = time.perf_counter()
    info = run_sweep(spec, out, chunk, resume, progress, stop_after)
    if stop_after is not None and info["chunks_run"] < info["n_chunks"]:
        if not all(chunk_path(out, i).exists() for i in range(info["n_chunks"])):
            return None
    if info["process_index"] != 0:
        return None
    if info["process_count"] > 1:
        wait_for_chunks(out, info["n_chunks"])
    df = merge_chunks(spec, out, info["n_chunks"])
    s = spec.settings
    keys, schemes = list(spec.keys), list(spec.schemes)
    write_parquet(df, out / "draws.parquet")
    write_csv(st.summary(df, schemes, keys, s.bootstrap, s.confidence, s.seed), out / "summary.csv")
    write_csv(st.paired(df, schemes, keys, s.bootstrap, s.confidence, s.seed), out / "paired.csv")
    write_csv(st.sensitivity(df, schemes, keys), out / "sensitivity.csv")
    detection = detection_outputs(spec, df, out)
    cfg0 = spec.configs[schemes[0]]
    manifest = {
        "spec": spec.source,
        "spec_table": spec.table,
        "base": spec.base,
        "schemes": schemes,
        "draws": describe(spec),
        "drawn": keys,
        "n_draws": s.n_draws,
        "grid_shape": list(spec.grid_shape),
        "n_total": spec.n_total,
        "seed": s.seed,
        "chunk": info["chunk"],
        "n_chunks": info["n_chunks"],
        "resumed": resume,
        "dt": cfg0.spec.dt,
        "n_steps": cfg0.spec.n_steps,
        "dtype": str(np.dtype(float_dtype())),
        "versions": versions(__version__),
        "devices": info["devices"],
        "platform": jax.default_backend(),
        "process_count": info["process_count"],
        "compile_s": info["compile_s"],
        "run_s": round(info["run_s"], 3),
        "wall_s": round(time.perf_counter() - t0, 3),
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
        "sensors": {n: dataclasses.asdict(c.spec.sensors) for n, c in spec.configs.items()},
        "detection": detection,
    }
    write_json(manifest, out / "manifest.json")
    return manifest


def detection_grids(spec: SweepSpec) -> dict[str, dict[str, tuple]]:
    """{scheme: {estimate: ROC thresholds}} of the schemes with a [detection] table."""
    return {
        n: dict(zip(c.spec.detection.estimates, c.spec.detection.grids, strict=True))
        for n, c in spec.configs.items()
        if c.spec.detection is not None
    }


def detection_outputs(spec: SweepSpec, df, out: Path) -> dict | None:
    """`detection.csv` (per scheme, grid cell, estimate and threshold: p_fa, p_d with Wilson
    intervals, delay median / p95) and `detection_summary.csv` (AUC and the operating point at
    detection.target_pfa); None without [detection]. The grid axes are the cells."""
    from . import stats as st
    from .results import write_csv

    grids = detection_grids(spec)
    if not grids:
        return None
    by = [d.key for d in spec.grid_draws]
    table = st.detection(df, grids, spec.settings.confidence, by)
    target = next(c.spec.detection.target_pfa for n, c in spec.configs.items() if n in grids)
    ops = st.operating_points(table, target, by)
    write_csv(table, out / "detection.csv")
    write_csv(ops, out / "detection_summary.csv")
    return {"target_pfa": target, "by": by, "estimates": {n: list(g) for n, g in grids.items()}}


def versions(own: str) -> dict:
    import platform

    import jaxlib

    return {
        "nwmr_jax": own,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
