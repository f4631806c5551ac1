"""Chunk files of a sweep: sizes, the resume fingerprint, checksums, waiting for and merging.

`chunks/sweep.json` records what must match for `--resume` to reuse chunks (`settings`,
hashed into `fingerprint`) and the SHA-256 of every finished chunk (`checksums`; in a
multi-process run, process p > 0 keeps its own in `chunks/sweep.p<p>.json`). A resumed sweep
recomputes, with a warning, every chunk that is missing, has no checksum or does not match.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .dtype import float_dtype
from .specs import ConfigError
from .sweep_spec import SweepSpec


def chunk_size(spec: SweepSpec, n_devices: int, chunk: int | None = None) -> int:
    c = min(chunk or spec.settings.chunk, max(spec.n_total, 1))
    return n_devices * math.ceil(c / n_devices)


def resume_settings(spec: SweepSpec, chunk: int) -> dict:
    """What must match for --resume to reuse finished chunks (JSON-plain)."""
    blob = {
        "spec": spec.table,
        "base": {n: c.table for n, c in spec.configs.items()},
        "dtype": str(np.dtype(float_dtype())),
        "chunk": chunk,
        "n_total": spec.n_total,
    }
    return json.loads(json.dumps(blob, sort_keys=True, default=str))


def fingerprint(spec: SweepSpec, chunk: int) -> str:
    """A short hash of `resume_settings`."""
    blob = json.dumps(resume_settings(spec, chunk), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def differences(old, new, path: str = "", limit: int = 3) -> list[str]:
    """The first `limit` differing settings, as 'key: was X, now Y'."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            kp = f"{path}.{k}" if path else str(k)
            if k not in old:
                out.append(f"{kp}: not set before, now {new[k]!r}")
            elif k not in new:
                out.append(f"{kp}: was {old[k]!r}, now not set")
            else:
                out += differences(old[k], new[k], kp, limit)
            if len(out) >= limit:
                break
        return out[:limit]
    return [] if old == new else [f"{path}: was {old!r}, now {new!r}"]


def state_path(out: Path, process: int = 0) -> Path:
    name = "sweep.json" if process == 0 else f"sweep.p{process}.json"
    return out / "chunks" / name


def known_checksums(out: Path) -> dict[str, str]:
    """Chunk index (as a string) -> SHA-256, from every process's state file."""
    sums: dict[str, str] = {}
    for f in sorted((out / "chunks").glob("sweep*.json")):
        try:
            sums.update(json.loads(f.read_text()).get("checksums", {}))
        except (OSError, ValueError, AttributeError):
            continue
    return sums


def chunk_path(out: Path, i: int) -> Path:
    return out / "chunks" / f"chunk_{i:06d}.parquet"


def wait_for_chunks(out: Path, n_chunks: int, timeout_s: float = 86400.0) -> None:
    """Process 0 of a multi-process sweep waits until every process's chunks are written."""
    t0 = time.monotonic()
    while not all(chunk_path(out, i).exists() for i in range(n_chunks)):
        if time.monotonic() - t0 > timeout_s:
            raise RuntimeError(f"{out}: chunks of other processes did not arrive")
        time.sleep(0.5)


def merge_chunks(spec: SweepSpec, out: Path, n_chunks: int):
    """All chunks in draw order, one row per (draw, scheme)."""
    missing = [i for i in range(n_chunks) if not chunk_path(out, i).exists()]
    if missing:
        raise ConfigError(
            f"{out}: {len(missing)} of {n_chunks} chunks are missing; run again with --resume"
        )
    frames = []
    for i in range(n_chunks):
        try:
            frames.append(pd.read_parquet(chunk_path(out, i)))
        except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds for a bad file
            raise ConfigError(
                f"{chunk_path(out, i)}: cannot be read ({type(exc).__name__}); "
                "run again with --resume to recompute it"
            ) from None
    return sort_draws(spec, pd.concat(frames, ignore_index=True))


def sort_draws(spec: SweepSpec, df):
    """Rows in draw order, the schemes in the spec's order within a draw."""
    order = {s: j for j, s in enumerate(spec.schemes)}
    df["_s"] = df["scheme"].map(order)
    df = df.sort_values(["draw", "_s"], kind="stable").drop(columns="_s")
    return df.reset_index(drop=True)
