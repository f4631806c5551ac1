"""Output folders: checked before computing, owned by one command at a time, never mixed.

- `prepare(out)`: `out` is created if needed and must be a writable folder (not a file);
  checked before anything is compiled, so that no computation is lost to a bad `--out`.
- `Lock(out)`: `out/.nwmr.lock` holds the owner's PID and host; a second command into the
  same folder stops with exit 2 naming that PID. A lock whose process is gone (killed) is
  detected and taken over, with a warning. Released on exit, interrupt or error.
- `remove_stale(out, names, patterns)`: a new run first removes an earlier run's results, so
  that a folder never shows one run's `draws.parquet` beside another's `manifest.json`.
- `checksums(out, names)` / `verify(out, manifest)`: the manifest records the SHA-256 of every
  result file; readers (`nwmr plot`) refuse a folder whose files do not match it.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import sys
import tempfile
from pathlib import Path

from .specs import ConfigError, warn

LOCK = ".nwmr.lock"


def prepare(out: str | Path, flag: str = "--out") -> Path:
    """`out` as a Path, created if needed; `ConfigError` unless it is a writable folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{flag} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".nwmr-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(
            f"{flag} {out}: cannot write there ({exc.strerror or exc}); choose another folder"
        ) from None
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


class Lock:
    """The output folder's lock (a context manager); see the module docstring."""

    def __init__(self, out: str | Path, command: str = "nwmr"):
        self.path = Path(out) / LOCK
        self.command = command
        self.held = False

    def __enter__(self) -> Lock:
        me = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                owner = self._owner()
                if owner is None:  # half-written by a process killed while locking
                    self._remove()
                    continue
                pid, host = owner.get("pid"), owner.get("host")
                if host == me["host"] and pid == me["pid"]:  # nested: this process holds it
                    return self
                if host == me["host"] and isinstance(pid, int) and not _alive(pid):
                    warn(
                        f"{self.path.parent}: removing the lock of PID {pid}, which is no "
                        "longer running"
                    )
                    self._remove()
                    continue
                raise ConfigError(
                    f"{self.path.parent}: busy: `{owner.get('command', 'nwmr')}` (PID {pid} on "
                    f"{host}) is writing there; wait for it or use another --out "
                    f"(if that process is gone, delete {self.path})"
                ) from None
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
            self.held = True
            return self
        raise ConfigError(f"{self.path}: cannot take the lock; delete it if no nwmr runs there")

    def _owner(self) -> dict | None:
        try:
            owner = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None
        return owner if isinstance(owner, dict) else None

    def _remove(self) -> None:
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass

    def __exit__(self, *exc) -> None:
        if self.held:
            owner = self._owner()
            if owner is not None and owner.get("pid") == os.getpid():
                self._remove()
            self.held = False


def remove_stale(out: Path, names=(), patterns=()) -> list[str]:
    """Delete the result files `names` and those matching `patterns` from `out`."""
    gone = []
    for f in [out / n for n in names] + [f for p in patterns for f in out.glob(p)]:
        if f.is_file():
            f.unlink()
            gone.append(f.name)
    return gone


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def checksums(out: Path, names) -> dict[str, str]:
    return {n: sha256(out / n) for n in names}


def verify(out: Path, manifest: dict) -> None:
    """`ConfigError` if a file the manifest lists is missing or differs from its checksum."""
    for name, digest in manifest.get("files", {}).items():
        f = out / name
        if not f.is_file():
            raise ConfigError(f"{out}: {name} is missing, but manifest.json lists it")
        if sha256(f) != digest:
            raise ConfigError(
                f"{out}: {name} is not the file manifest.json was written with (another run "
                "or a damaged file); run the sweep again"
            )


def interrupted(message: str) -> int:
    """Print the one-line report of an interrupted command; the exit status 130."""
    print(f"\ninterrupted: {message}", file=sys.stderr)
    return 130
