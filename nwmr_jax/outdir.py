"""Output folders: checked before computing, owned by one command at a time, never mixed.

- `prepare(out)`: `out` is created if needed and must be a writable folder (not a file);
  checked before anything is compiled, so that no computation is lost to a bad `--out`.
- `Lock(out)`: `out/.nwmr.lock` holds the owner's PID and host; a second command into the
  same folder stops with exit 2 naming that PID. A lock whose process is gone (killed) is
  detected and taken over, with a warning. Released on exit, interrupt or error.
- `claim(out, kind)`: a folder belongs to one study. Before a command writes anything it
  removes what any nwmr study left there (`STUDIES`, the one list of what each command
  writes, and the files an earlier manifest lists), with a warning when that was another
  kind of study; files nwmr does not write are left alone. So a folder never shows one
  run's `draws.parquet` beside another's `manifest.json`, nor a tuned comparison's
  `comparison.csv` beside a plain sweep. `remove_stale(out, names, patterns)` removes a
  given list.
- `checksums(out, names)` / `verify(out, manifest)` / `read_manifest(out)`: the manifest
  records the SHA-256 of every result file; readers (`nwmr plot`, `nwmr report`,
  `SweepResult.read`) refuse, in one line, a folder whose files do not match it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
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
            if self.path.is_dir() or (self.path.exists() and not self.path.is_file()):
                raise ConfigError(
                    f"{self.path}: is a folder (or another non-file), not nwmr's lock file; "
                    "remove it, or use another --out"
                )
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
            try:
                with os.fdopen(fd, "w") as fh:
                    json.dump(me, fh)
            except OSError as exc:  # a full disk: no lock half-written and left behind
                self._remove()
                raise OSError(exc.errno, exc.strerror, str(self.path)) from exc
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
        if f.is_file() or f.is_symlink():
            f.unlink()
            gone.append(f.name)
    return gone


# --- one folder, one study -------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Footprint:
    """What one kind of study writes into its folder: files, file patterns (figures), and
    sub-folders it owns (`chunks/` of a sweep; `default/` and `tuned/` of a tuned
    comparison, each a sweep folder of its own)."""

    files: tuple[str, ...]
    patterns: tuple[str, ...] = ()
    folders: tuple[str, ...] = ()


SWEEP_FIGURES = (
    "dist_*.png",
    "vs_*.png",
    "paired*.png",
    "roc_*.png",
    "delay_*.png",
    "curve_*.png",
    "margins.png",
)
# the one list of what each command writes (sweep.RESULT_FILES and the
# commands' FILES must be in it: tests/test_trust.py holds them to it)
STUDIES: dict[str, Footprint] = {
    "run": Footprint(("trajectory.parquet", "metrics.json", "run.png")),
    "sweep": Footprint(
        (
            "draws.parquet",
            "summary.csv",
            "paired.csv",
            "sensitivity.csv",
            "detection.csv",
            "detection_summary.csv",
            "curves.csv",
            "curves_paired.csv",
            "margins.csv",
            "pass_rates.csv",
            "manifest.json",
            "report.html",
        ),
        SWEEP_FIGURES,
        ("chunks",),
    ),
    "comparison": Footprint(
        ("comparison.csv", "tuned_gains.toml", "manifest.json", "report.html"),
        (),
        ("default", "tuned"),
    ),
    "tune": Footprint(
        (
            "tuned.toml",
            "history.csv",
            "heldout.csv",
            "manifest.json",
            "history.png",
            "compare.png",
            "report.html",
        ),
    ),
    "reproduce": Footprint(
        (
            "ch2_observers.csv",
            "ch3_1_metrics.csv",
            "table3_5_3_6.csv",
            "ch3_3_metrics.csv",
            "table4_3.csv",
            "open_choices.csv",
            "printed_implications.csv",
            "manifest.json",
            "report.html",
        ),
        ("fig2_*.png", "fig3_*.png", "fig4_*.png"),
    ),
    "bench": Footprint(
        (
            "bench.csv",
            "bench.json",
            "bench.md",
            "tune_gradients.csv",
            "tune_race.csv",
            "tune_race_summary.csv",
            "tune_bench.json",
            "tune_bench.md",
        ),
    ),
}
STUDIES["worst"] = Footprint(  # nwmr worst (robust/worst.py)
    ("worst.csv", "worst_history.csv", "worst_runs.parquet", "manifest.json", "report.html"),
    ("worst_*.toml", "worst_*.png"),
)
STUDIES["sobol"] = Footprint(  # a sweep spec with [sensitivity] method = "sobol"
    ("draws.parquet", "sobol.csv", "manifest.json", "report.html"),
    ("sobol_*.png",),
)
CHUNK_PATTERNS = ("chunk_*.parquet", "sweep.json", "sweep.p*.json", ".*.tmp")


def read_manifest(out: Path, required: bool = False) -> dict | None:
    """`out/manifest.json` as a dict (None when there is none and it is not `required`);
    `ConfigError` (one line) when it cannot be read or is not a JSON object."""
    p = Path(out) / "manifest.json"
    if not p.exists():
        if required:
            raise ConfigError(f"{out}: has no manifest.json; is it the --out folder of nwmr?")
        return None
    try:
        man = json.loads(p.read_bytes().decode("utf-8"))
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise ConfigError(
            f"{p}: cannot be read ({reason}: damaged or cut off); run the study again"
        ) from None
    if not isinstance(man, dict):
        raise ConfigError(f"{p}: is not a manifest (a JSON object); run the study again")
    return man


def study_kind(out: Path, man: dict | None = None) -> str | None:
    """The kind of study `out` holds (a key of STUDIES), from its manifest or else from the
    files it has; None when it holds none of nwmr's files."""
    if man is None:
        try:
            man = read_manifest(out)
        except ConfigError:
            man = None
    if man is not None:
        if man.get("kind") in STUDIES:
            return man["kind"]
        if "tuned_gains" in man:
            return "comparison"
        if "gains" in man:
            return "tune"
        if "n_total" in man:
            return "sweep"
    for kind, fp in STUDIES.items():
        own = [f for f in fp.files if f not in ("manifest.json", "report.html")]
        if any((out / f).is_file() for f in own) or any((out / d).is_dir() for d in fp.folders):
            return kind
    return None


def claim(out: Path, kind: str, keep=()) -> list[str]:
    """Make `out` the folder of a new study of `kind`: remove every file any kind of nwmr
    study writes there (`STUDIES`), and the files an earlier manifest lists, except the
    names in `keep` (a resumed sweep keeps `chunks`). Sub-folders nwmr owns (`chunks/`,
    `default/`, `tuned/`) lose nwmr's files and are removed when that empties them; files
    nwmr does not write are left where they are. A warning names what was removed when it
    was another kind of study. Returns the removed names (relative to `out`)."""
    out = Path(out)
    before = study_kind(out)
    gone = _clear(out, keep)
    if before is not None and before != kind and gone:
        shown = ", ".join(gone[:4]) + (f" and {len(gone) - 4} more" if len(gone) > 4 else "")
        warn(f"{out}: removed what an earlier {_NAMES.get(before, before)} left there ({shown})")
    return gone


_NAMES = {"comparison": "tuned comparison"}  # how a warning names a kind (default: its key)


def _clear(out: Path, keep=()) -> list[str]:
    try:
        man = read_manifest(out)
    except ConfigError:  # a damaged manifest is removed with the rest
        man = None
    listed = []
    if man is not None:
        files = man.get("files")
        listed += [n for n in files if isinstance(n, str)] if isinstance(files, dict) else []
        figs = man.get("figures")
        listed += [n for n in figs if isinstance(n, str)] if isinstance(figs, list) else []
    names = [n for fp in STUDIES.values() for n in fp.files]
    names += [n for n in listed if "/" not in n and not n.startswith(".")]
    patterns = [p for fp in STUDIES.values() for p in fp.patterns]
    keep = set(keep)
    gone = remove_stale(out, [n for n in dict.fromkeys(names) if n not in keep], patterns)
    for stage in out.glob(".staging-*"):  # left by a killed run (the lock is ours now)
        if stage.is_dir() and not stage.is_symlink():
            shutil.rmtree(stage)
            gone.append(stage.name)
    for fp in STUDIES.values():
        for d in fp.folders:
            if d in keep or not (out / d).is_dir() or (out / d).is_symlink():
                continue
            sub = out / d
            inner = _clear(sub) if d != "chunks" else remove_stale(sub, (), CHUNK_PATTERNS)
            if _stale_lock(sub / LOCK):  # left by a killed run of that sub-study
                (sub / LOCK).unlink()
                inner.append(LOCK)
            gone += [f"{d}/{n}" for n in inner]
            _remove_empty(sub)
    return gone


def _stale_lock(path: Path) -> bool:
    """Whether `path` is a lock file of a process of this host that is gone (or this one)."""
    if not path.is_file():
        return False
    try:
        owner = json.loads(path.read_text())
    except (OSError, ValueError):
        return True  # half-written by a process killed while locking
    if not isinstance(owner, dict) or owner.get("host") != socket.gethostname():
        return False
    pid = owner.get("pid")
    return isinstance(pid, int) and (pid == os.getpid() or not _alive(pid))


def _remove_empty(folder: Path) -> None:
    """Remove `folder` and the empty folders in it, if nothing else is left there."""
    for p in sorted(folder.rglob("*"), key=lambda q: len(q.parts), reverse=True):
        if p.is_dir() and not p.is_symlink() and not any(p.iterdir()):
            p.rmdir()
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()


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
    files = manifest.get("files", {})
    if not isinstance(files, dict):
        raise ConfigError(f"{out}/manifest.json: files = {files!r}: not a table of checksums")
    for name, digest in files.items():
        f = out / name
        if not f.is_file():
            raise ConfigError(f"{out}: {name} is missing, but manifest.json lists it")
        try:
            ok = sha256(f) == digest
        except OSError as exc:
            raise ConfigError(f"{f}: cannot be read ({exc.strerror or exc})") from None
        if not ok:
            raise ConfigError(
                f"{out}: {name} is not the file manifest.json was written with (another run "
                "or a damaged file); run the study again"
            )


def interrupted(message: str) -> int:
    """Print the one-line report of an interrupted command; the exit status 130."""
    print(f"\ninterrupted: {message}", file=sys.stderr)
    return 130
