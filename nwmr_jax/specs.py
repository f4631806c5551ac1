"""Shared validation of TOML tables: the one place for the checks every spec reader uses.

Scenario files (`config`), sweep specs (`sweep_spec`) and tune specs (`tune.spec`) are read
with these helpers, so that every mistake gets the same kind of one-line `ConfigError`:
the file, the full key path, the value and what is allowed.
"""

from __future__ import annotations

import difflib
import json
import math
import tomllib
from pathlib import Path
from typing import Any

from .params import allowed_range, in_range


class ConfigError(ValueError):
    """A problem in a config, sweep or tune file (or a command-line value): one line naming
    the file, the key, the value and what is allowed."""


def read_error(path: str | Path, exc: OSError, what: str) -> ConfigError:
    """The one-line error for a file that could not be opened: missing, a directory, other."""
    if isinstance(exc, FileNotFoundError):
        return ConfigError(f"{path}: no such file")
    if isinstance(exc, IsADirectoryError):
        return ConfigError(f"{path}: is a directory, not {what}")
    return ConfigError(f"{path}: cannot be read ({exc.strerror})")


def read_toml(path: str | Path) -> dict:
    """The parsed TOML file at `path`; `ConfigError` if it is missing or not TOML."""
    src = str(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise read_error(src, exc, "a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{src}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{src}: not valid TOML (not UTF-8 text)") from None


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


def check_value(value: Any, default: Any, meta: dict, kp: str, source: str) -> Any:
    """`value` checked against the type of `default` and the range in `meta` (params.leaf)."""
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
        if not in_range(float(value), meta):
            raise ConfigError(f"{source}: {kp} = {value!r}: out of range; allowed: {allowed}")
        return float(value)
    raise ConfigError(f"{source}: {kp}: this key cannot be set from a config file")


def number(value: Any, kp: str, source: str) -> float:
    """`value` as a float; `ConfigError` unless it is a real number (not a bool, not NaN)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise ConfigError(f"{source}: {kp} = {value!r}: must be a number")
    return float(value)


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
