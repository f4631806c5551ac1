"""Chunk files of a sweep: sizes, the resume fingerprint, paths, waiting for and merging them."""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np

from .sim import float_dtype
from .specs import ConfigError
from .sweep_spec import SweepSpec


def chunk_size(spec: SweepSpec, n_devices: int, chunk: int | None = None) -> int:
    c = min(chunk or spec.settings.chunk, max(spec.n_total, 1))
    return n_devices * math.ceil(c / n_devices)


def fingerprint(spec: SweepSpec, chunk: int) -> str:
    """What must match for --resume to reuse finished chunks."""
    blob = {
        "spec": spec.table,
        "base": {n: c.table for n, c in spec.configs.items()},
        "dtype": str(np.dtype(float_dtype())),
        "chunk": chunk,
        "n_total": spec.n_total,
    }
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:16]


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
    import pandas as pd

    missing = [i for i in range(n_chunks) if not chunk_path(out, i).exists()]
    if missing:
        raise ConfigError(
            f"{out}: {len(missing)} of {n_chunks} chunks are missing; run again with --resume"
        )
    df = pd.concat(
        [pd.read_parquet(chunk_path(out, i)) for i in range(n_chunks)], ignore_index=True
    )
    order = {s: j for j, s in enumerate(spec.schemes)}
    df["_s"] = df["scheme"].map(order)
    df = df.sort_values(["draw", "_s"], kind="stable").drop(columns="_s")
    return df.reset_index(drop=True)
