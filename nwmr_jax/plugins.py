"""User schemes from outside the package: plugin files or modules, and entry points.

A plugin is a Python file or an importable module that registers one or more schemes when it
is imported (`nwmr_jax.register(Scheme(...))`). Every command takes `--plugin FILE_OR_MODULE`
(repeatable), imported before the config is read:

    nwmr run my_config.toml --plugin my_schemes.py
    nwmr sweep my_sweep.toml --plugin my_lab.schemes

An installed package can offer schemes without `--plugin` through an entry point in the
`nwmr_jax.schemes` group; each entry point names a module (which registers on import), a
`Scheme`, or a function returning a `Scheme` or a list of them:

    [project.entry-points."nwmr_jax.schemes"]
    my_lab = "my_lab.schemes"

`nwmr` loads every entry point of the group at start; `nwmr_jax.load_plugins()` does the same
in Python. A plugin that cannot be imported, fails while registering (an exception or a
`sys.exit()`), or registers nothing is one line of `ConfigError` (exit status 2 on the command
line), naming the plugin. Every scheme it registers is then traced once on a tiny default
scenario (`contract.trace`, nothing compiled): a wrong `init`/`step` signature, a step that
returns the wrong structure, or a traced value used as a Python number is one line naming the
plugin, the scheme and the line of the plugin where it failed, not a JAX traceback inside the
first compile. A plugin that fails leaves the registry as it was.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .contract import SchemeContractError, trace
from .schemes import CHECKS, SCHEMES, Scheme, register
from .specs import ConfigError

GROUP = "nwmr_jax.schemes"

# plugin (resolved file or module name) -> the schemes it registered, so that loading it
# again in the same process (a second `main()`, a re-run cell) does not register twice
_LOADED: dict[str, tuple[str, ...]] = {}
_ENTRY_POINTS_LOADED = False


def load_plugin(target: str | Path) -> tuple[str, ...]:
    """Import the plugin file or module `target`; return the names of the schemes it registered.

    A path (ending in `.py` or naming an existing file) is executed as a module of its own;
    anything else is imported by its dotted module name. `ConfigError` (one line) if it cannot
    be imported, raises while registering, or registers no scheme.

    >>> from nwmr_jax import load_plugin
    >>> load_plugin("no_such_plugin")
    Traceback (most recent call last):
    ...
    nwmr_jax.specs.ConfigError: --plugin no_such_plugin: cannot be imported (...)
    """
    text = str(target)
    is_file = text.endswith(".py") or Path(text).is_file()
    key = str(Path(text).resolve()) if is_file else text
    if key in _LOADED:
        return _LOADED[key]
    where = f"--plugin {text}"
    if is_file:
        names = _registering(where, lambda: _import_file(Path(text), where), "cannot be imported")
    else:
        names = _registering(where, lambda: importlib.import_module(text), "cannot be imported")
    _LOADED[key] = names
    return names


def load_entry_points(group: str = GROUP) -> tuple[str, ...]:
    """Load every entry point of `group` (once per process); return the schemes registered.

    >>> from nwmr_jax.plugins import load_entry_points
    >>> isinstance(load_entry_points(), tuple)
    True
    """
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED and group == GROUP:
        return ()
    names: list[str] = []
    for ep in importlib.metadata.entry_points(group=group):
        where = f"entry point {ep.name} = {ep.value!r} (group {group})"
        new = _registering(where, lambda ep=ep: _register_object(ep.load()), "cannot be loaded")
        names.extend(new)
    if group == GROUP:
        _ENTRY_POINTS_LOADED = True
    return tuple(names)


def load_plugins(*targets: str | Path) -> tuple[str, ...]:
    """The entry points of `nwmr_jax.schemes`, then each plugin file or module in `targets`;
    return the names of the schemes they registered (what `nwmr --plugin` does).

    >>> from nwmr_jax import load_plugins
    >>> load_plugins()  # no entry points installed here, no targets
    ()
    """
    names = list(load_entry_points())
    for t in targets:
        names.extend(load_plugin(t))
    return tuple(names)


def _import_file(path: Path, where: str) -> None:
    if not path.is_file():
        raise ConfigError(f"{where}: no such file")
    name = f"nwmr_plugin_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"{where}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise


def _registering(where: str, load: Callable[[], Any], failed: str) -> tuple[str, ...]:
    """Run `load`, then trace every scheme it registered (`contract.trace`); the schemes'
    names, or one line of `ConfigError` naming `where` (and the scheme). On failure the
    registry is as it was before, so that loading the fixed plugin again works."""
    before = dict(SCHEMES)
    before_checks = dict(CHECKS)
    try:
        try:
            load()
        except ConfigError:
            raise
        except SystemExit as exc:  # sys.exit() in a plugin ends nothing but the plugin
            raise ConfigError(
                f"{where}: calls sys.exit({exc.code!r}) while it is imported; a plugin only "
                "registers schemes (nwmr_jax.register) and returns"
            ) from None
        except Exception as exc:  # any failure of user code becomes one line naming the plugin
            raise ConfigError(f"{where}: {failed} ({_one_line(exc)})") from exc
        names = _registered_since(before)
        if not names:
            raise ConfigError(
                f"{where}: registers no scheme (a plugin calls nwmr_jax.register(Scheme(...)) "
                "when imported; an entry point may also name a Scheme or a function returning "
                "Schemes)"
            )
        for name in names:
            try:
                trace(SCHEMES[name])
            except SchemeContractError as exc:
                raise ConfigError(f"{where}: {exc}") from None
    except BaseException:
        SCHEMES.clear()
        SCHEMES.update(before)
        CHECKS.clear()
        CHECKS.update(before_checks)
        raise
    return names


def _register_object(obj: Any) -> None:
    """What an entry point names: a module (registered on import), a Scheme, or a function."""
    if isinstance(obj, Scheme):
        register(obj)
    elif callable(obj) and not isinstance(obj, type):
        out = obj()
        for s in [out] if isinstance(out, Scheme) else list(out or ()):
            register(s)


def _registered_since(before: dict) -> tuple[str, ...]:
    return tuple(n for n, s in SCHEMES.items() if before.get(n) is not s)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
