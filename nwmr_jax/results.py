"""Writing results: every file is written to a temporary name and renamed into place."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .outdir import checksums


def atomic_write(path: str | Path, write: Callable[[str], None]) -> Path:
    """Call `write(tmp_path)`, then rename the finished file to `path`.

    Nothing half-written is left: on any failure the temporary file is removed and `path`
    keeps what it held. An OS error (a full disk, a read-only folder) is raised again as an
    `OSError` naming `path` itself (not the temporary name), so that the one-line error of
    the command line names the file that could not be written.
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):  # best effort: the original error matters
                os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename in (None, tmp, str(path.parent)):
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    return path


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT and SIGTERM back (delivered when the block ends): files written in the
    block are all written or none, whatever the moment of an interrupt. A no-op off the main
    thread (Python runs signal handlers there only).

    The handlers are swapped for one that only records the signal, and the recorded signals
    are raised again, in order, once the old handlers are back. A signal mask
    (`pthread_sigmask`) would not do: it holds a signal back from the calling thread only,
    and the kernel hands a process-directed signal to any other thread (XLA's), whose C
    handler then lets Python run the handler in the block all the same.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.signal(s, lambda signum, frame: pending.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(pending):
            signal.raise_signal(s)  # runs the restored handler now, in this thread


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_figure(fig, path: str | Path, dpi: int | None = None) -> Path:
    """Write matplotlib Figure `fig` as a PNG at `path` atomically (at `style.DPI` unless
    given), then close it."""
    # deferred: matplotlib, only when a figure is saved
    import matplotlib.pyplot as plt

    from .style import DPI

    dpi = DPI if dpi is None else dpi
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    finally:
        plt.close(fig)


def write_parquet(df: pd.DataFrame, path: str | Path) -> Path:
    return atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))


def write_csv(df: pd.DataFrame, path: str | Path) -> Path:
    return atomic_write(path, lambda tmp: df.to_csv(tmp, index=False))


def write_json(obj: Any, path: str | Path) -> Path:
    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(_plain(obj), fh, indent=2, sort_keys=False)
            fh.write("\n")

    return atomic_write(path, write)


def publish(out: Path, manifest: dict, write: Callable[[Path], list[str]]) -> None:
    """A study's files into `out`, all or none: `write(stage)` writes them into a staging
    folder of `out` and returns their names; their SHA-256 go into `manifest["files"]`, the
    manifest is written, and everything is moved into place, the manifest last, so `out`
    holds either no manifest or a complete study (`outdir.verify` checks it). The staging
    folder is removed whatever happens."""
    stage = Path(out) / f".staging-{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    try:
        names = list(write(stage))
        manifest["files"] = checksums(stage, tuple(names))
        write_json(manifest, stage / "manifest.json")
        for name in (*names, "manifest.json"):
            os.replace(stage / name, Path(out) / name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.generic, np.ndarray)) or hasattr(obj, "__array__"):
        a = np.asarray(obj)
        return a.item() if a.ndim == 0 else a.tolist()
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


def signals_frame(signals: dict) -> pd.DataFrame:
    """A recorded rollout's signals as a table, `t` first."""
    cols = {k: np.asarray(v) for k, v in signals.items()}
    order = ["t"] + [k for k in cols if k != "t"]
    return pd.DataFrame({k: cols[k] for k in order})
