"""JAX's persistent compilation cache, on by default in the user's cache folder.

A second run of the same study loads its compiled programs from disk instead of compiling
them again: `$XDG_CACHE_HOME/nwmr_jax/jax` (`~/.cache/nwmr_jax/jax` without XDG_CACHE_HOME).
Programs that compile in less than `MIN_COMPILE_S` are not stored (they cost less to compile
than to look up). When the cache is turned on and holds more than `MAX_BYTES`, its oldest
files are removed until it holds `MAX_BYTES` / 2 (JAX's own size limit needs the `filelock`
package, which nwmr_jax does not depend on).

Turned off by `--no-compile-cache` on a command, or by the environment variable
`NWMR_COMPILE_CACHE=0` (also `off`, `false`, `no`); `NWMR_COMPILE_CACHE=DIR` puts it in DIR.
A cache folder set for JAX itself (`JAX_COMPILATION_CACHE_DIR` or
`jax.config.update("jax_compilation_cache_dir", ...)`) is left as it is. The command line
turns it on in `cli.main`; from Python, `run_sweep` and `simulate` turn it on at their first
call (the same rules). A folder that cannot be created is a warning, and the run goes on
without the cache.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from .specs import warn

ENV = "NWMR_COMPILE_CACHE"
OFF = ("0", "off", "false", "no")
MIN_COMPILE_S = 0.5  # store a program only if it took this long to compile
MAX_BYTES = 2 * 1024**3  # the cache's size on disk beyond which its oldest files go

_STATE: dict = {"configured": False, "dir": None}


def cache_dir(env: Mapping[str, str] | None = None, off: bool = False) -> Path | None:
    """Where the cache goes (None: off), from `--no-compile-cache` (`off`) and the
    environment (module docstring)."""
    env = os.environ if env is None else env
    value = env.get(ENV, "").strip()
    if off or value.lower() in OFF:
        return None
    if value:
        return Path(value).expanduser()
    base = env.get("XDG_CACHE_HOME", "").strip()
    root = Path(base).expanduser() if base else Path(env.get("HOME", "~")).expanduser() / ".cache"
    return root / "nwmr_jax" / "jax"


def enable(off: bool = False, env: Mapping[str, str] | None = None) -> Path | None:
    """Turn the persistent compilation cache on (unless `off` or the environment says so, or
    JAX already has a cache folder, which is kept); the folder in use, or None. Call it
    before the first compile; later calls return what the first one chose."""
    if _STATE["configured"]:
        return _STATE["dir"]
    # deferred: jax; the CLI imports this module before it sets XLA_FLAGS
    import jax

    _STATE["configured"] = True
    own = jax.config.jax_compilation_cache_dir
    if own:  # the user's JAX setting
        _STATE["dir"] = Path(own)
        return _STATE["dir"]
    path = cache_dir(env, off)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        warn(f"{ENV}: cannot create the compilation cache {path} ({exc}); compiling without it")
        return None
    trim(path, MAX_BYTES)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    _STATE["dir"] = path
    return path


def trim(path: Path, max_bytes: int) -> int:
    """Remove the oldest files (by modification time) of cache folder `path` until it holds
    at most half of `max_bytes`, if it holds more than `max_bytes`; the bytes removed. A file
    that another process removed first is skipped."""
    files = []
    for f in path.rglob("*"):
        try:
            st = f.stat()
        except OSError:
            continue
        if f.is_file():
            files.append((st.st_mtime, st.st_size, f))
    total = sum(size for _, size, _ in files)
    if total <= max_bytes:
        return 0
    removed = 0
    for _, size, f in sorted(files):
        if total - removed <= max_bytes // 2:
            break
        try:
            f.unlink()
            removed += size
        except OSError:
            continue
    return removed


def status() -> str:
    """The cache in words, for a summary or a manifest: its folder, or "off"."""
    return str(_STATE["dir"]) if _STATE["dir"] is not None else "off"
