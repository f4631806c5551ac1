"""Shared validation of TOML tables: the one place for the checks every spec reader uses.

Scenario files (`config`), sweep specs (`sweep_spec`) and tune specs (`tune.spec`) are read
with these helpers, so that every mistake gets the same kind of one-line `ConfigError`:
the file, the full key path, the value and what is allowed.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import tomllib
import warnings
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A problem in a config, sweep or tune file (or a command-line value): one line naming
    the file, the key, the value and what is allowed (a line break that came with a key or a
    file name is written as \\n, so the message stays one line)."""

    def __init__(self, message: object = ""):
        text = str(message).replace("\r", "\\r").replace("\n", "\\n")
        super().__init__(text)


class NwmrWarning(UserWarning):
    """Something that will run but probably not as meant (a window after the horizon, an
    empty file, an adapted default); the CLI prints it as one `warning: ...` line."""


def warn(message: str) -> None:
    """Issue `message` as an `NwmrWarning`."""
    warnings.warn(message, NwmrWarning, stacklevel=3)


def read_text(path: str | Path, kind: str = "text", flag: str = "") -> str:
    """The UTF-8 text of the file at `path`; `ConfigError` (one line) if it is missing, a
    folder, not text or not readable. `flag` (e.g. "--readme") goes before the name."""
    src = str(path)
    if not src.isprintable():  # a newline or NUL in the name: keep the message one line
        src = repr(src)
    src = f"{flag} {src}" if flag else src
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{src}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{src}: is a directory, not a {kind} file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{src}: not valid {kind} (not UTF-8 text)") from None
    except ValueError as exc:  # a path with a NUL byte
        raise ConfigError(f"{src}: not a file name ({exc})") from None
    except OSError as exc:
        raise ConfigError(f"{src}: cannot be read ({exc.strerror})") from None


def read_toml(path: str | Path) -> dict:
    """The parsed TOML file at `path`; `ConfigError` if it is missing or not TOML."""
    text = read_text(path, "TOML")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        src = str(path) if str(path).isprintable() else repr(str(path))
        raise ConfigError(f"{src}: not valid TOML ({exc})") from None


def check_keys(table: dict, known, path: str, source: str) -> None:
    """`ConfigError` for the first key of `table` not in `known` (with a did-you-mean)."""
    for key in table:
        if key not in known:
            kp = f"{path}.{key}" if path else key
            raise ConfigError(
                f"{source}: {kp}: unknown key{suggest(key, known)}; "
                f"allowed here: {', '.join(sorted(known))}"
            )


def suggest(word: Any, options) -> str:
    """' (did you mean 'x'?)' for the closest of `options`, or ''."""
    close = difflib.get_close_matches(str(word), list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def unknown_scheme(name: Any, registered) -> str:
    """The text of an unknown scheme's error after "key = value: ": the closest registered
    name, every registered one, and, for a name close to none of them (a scheme of the
    user's own, perhaps), how a plugin is loaded."""
    close = suggest(name, registered)
    text = f"unknown scheme{close}; allowed: {', '.join(sorted(registered))}"
    if not close:
        text += (
            "; a scheme of your own is registered by its plugin: --plugin FILE_OR_MODULE "
            "(nwmr_jax.load_plugin in Python)"
        )
    return text


def check_value(value: Any, default: Any, meta: dict, kp: str, source: str) -> Any:
    """`value` checked against the type of `default` and the range in `meta` (params.leaf)."""
    # deferred: params imports jax; the CLI imports specs before it sets XLA_FLAGS
    from .params import allowed_range, in_range

    allowed = allowed_range(meta)
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {kp} = {value!r}: must be an integer; allowed: {allowed}")
        if not in_range(value, meta):
            raise ConfigError(f"{source}: {kp} = {value!r}: out of range; allowed: {allowed}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: {kp} = {value!r}: must be a number; allowed: {allowed}")
        x = _as_float(value)
        if not math.isfinite(x) and not (math.isinf(x) and meta.get("inf")):
            raise ConfigError(f"{source}: {kp} = {value!r}: must be finite; allowed: {allowed}")
        if not in_range(x, meta):
            raise ConfigError(f"{source}: {kp} = {value!r}: out of range; allowed: {allowed}")
        return x
    raise ConfigError(f"{source}: {kp}: this key cannot be set from a config file")


def number(value: Any, kp: str, source: str) -> float:
    """`value` as a float; `ConfigError` unless it is a finite real number (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: {kp} = {value!r}: must be a number")
    x = _as_float(value)
    if not math.isfinite(x):
        raise ConfigError(f"{source}: {kp} = {value!r}: must be a finite number")
    return x


def _as_float(value: int | float) -> float:
    """float(value), with an integer beyond the float range as inf instead of OverflowError."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def fmt(x: float) -> str:
    """A number for a message: %g, with inf spelled out."""
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


def merge(a: dict, b: dict) -> dict:
    """`a` with `b` merged in, recursively for tables."""
    out = dict(a)
    for k, v in b.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def set_path(table: dict, key: str, value: float) -> dict:
    """A deep copy of `table` with dotted `key` set (array indices as numbers)."""
    table = json.loads(json.dumps(table, default=float))
    node: Any = table
    parts = key.split(".")
    for part in parts[:-1]:
        if isinstance(node, list):
            node = node[int(part)]
        else:
            node = node.setdefault(part, {})
    node[parts[-1]] = value
    return table


def parse_setting(text: str, flag: str = "--set") -> tuple[str, Any]:
    """`KEY=VALUE` of the command line as (dotted key, value): the value is read as a TOML
    value (`3`, `0.5`, `true`, `[1, 2]`, `"text"`), and a bare word that is not one is a
    string (`--set scheme=kanayama`). `ConfigError` for a text without `=` or an empty key."""
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key or any(not p for p in key.split(".")):
        raise ConfigError(f"{flag} {text!r}: expected KEY=VALUE with a dotted KEY (a.b.c=1)")
    raw = raw.strip()
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw and all(c.isalnum() or c in "_-./" for c in raw):
            return key, raw
        raise ConfigError(
            f"{flag} {text!r}: {raw!r} is not a TOML value (quote a string: {key}='\"...\"')"
        ) from None


def with_settings(table: dict, settings: dict[str, Any], source: str) -> dict:
    """A copy of `table` with each dotted key of `settings` set (arrays indexed by number:
    `draw.0.high`; missing tables created); the validation that follows checks the values as
    it checks the file's. `ConfigError` for a path through something that is not a table."""
    table = copy.deepcopy(table)
    for key, value in settings.items():
        node: Any = table
        parts = key.split(".")
        for depth, part in enumerate(parts):
            here = ".".join(parts[: depth + 1])
            last = depth == len(parts) - 1
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ConfigError(
                        f"{source}: --set {key}: {here}: no such array element; allowed: "
                        f"0 to {len(node) - 1}"
                    )
                part = int(part)
            elif not isinstance(node, dict):
                raise ConfigError(f"{source}: --set {key}: {here}: its parent is not a table")
            if last:
                node[part] = value
            else:
                if isinstance(node, dict) and part not in node:
                    node[part] = {}
                node = node[part]
    return table
