"""nwmr_jax: Monte-Carlo studies of fault-tolerant trajectory tracking for wheeled mobile robots.

The public API, one name per line below; every other module is an implementation detail.

    >>> import nwmr_jax as nw
    >>> p = nw.scenario("kanayama", {"gains.k_x": 3.0, "initial.dy": 0.2})
    >>> res = nw.simulate(p, horizon=6.0)
    >>> res.metrics["diverged"], res.metrics["pos_max"] < 0.01
    (False, True)

The names are imported on first use (PEP 562), so `import nwmr_jax` loads neither JAX nor
matplotlib: the command line sets XLA's device count before JAX starts, and a notebook keeps
its own matplotlib backend.

One public function shares its name with a subpackage: `nwmr_jax.tune` is the tuning
subpackage, and calling it calls `tune.tune`. So `from nwmr_jax import tune as T` still gives
the subpackage (`T.load_spec`), and `nwmr_jax.tune(spec)` runs a tune.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> the module that defines it ("module:attribute" where the names differ)
_EXPORTS = {
    # scenarios, runs and batches (api.py)
    "Result": "api",
    "batch": "api",
    "get_leaf": "api",
    "load_config": "api",
    "load_sweep_spec": "api",
    "load_tune_spec": "api",
    "scenario": "api",
    "sim_spec": "api",
    "simulate": "api",
    "with_leaf": "api",
    # sweeps in memory (sweep.py): the draws, statistics and manifest; .write(out) for files
    "SweepResult": "sweep",
    "run_sweep": "sweep",
    # robustness beyond a sweep (robust/): the worst case in the drawn box, Sobol indices
    "WorstResult": "robust.worst",
    "worst_case": "robust.worst",
    "SobolResult": "robust.sobol",
    "sobol": "robust.sobol",
    # the closed loop
    "Scenario": "sim",
    "SimSpec": "sim",
    "make_rollout": "sim",
    # schemes and plugins
    "Command": "schemes",
    "Scheme": "schemes",
    "get_scheme": "schemes",
    "register": "schemes",
    "unregister": "schemes",
    "load_plugin": "plugins",
    "load_plugins": "plugins",
    "check_scheme": "testing",
    # the parts' protocols and the combinator that builds a scheme from them
    "Observer": "observers",
    "InnerLoop": "controllers",
    "OuterLaw": "controllers",
    "cascade": "schemes.cascade",
    # what a user's scheme is built from
    "group": "params",
    "leaf": "params",
    "pytree_dataclass": "params",
    "tracking_error": "robot",
    # errors
    "ConfigError": "specs",
    # the committed scenario files, sweep and tune specs, wherever nwmr_jax is installed
    "shipped_dir": "shipped",
    # figures
    "run_figure": "plots",
    "sweep_figures": "plots",
}

# public functions named like a module of the package: the module, callable as the function
_CALLABLE_MODULES = {"tune": ("tune", "tune")}

__all__ = [
    "Command",
    "ConfigError",
    "InnerLoop",
    "Observer",
    "OuterLaw",
    "Result",
    "Scenario",
    "Scheme",
    "SimSpec",
    "SobolResult",
    "SweepResult",
    "WorstResult",
    "batch",
    "cascade",
    "check_scheme",
    "get_leaf",
    "get_scheme",
    "group",
    "leaf",
    "load_config",
    "load_plugin",
    "load_plugins",
    "load_sweep_spec",
    "load_tune_spec",
    "make_rollout",
    "pytree_dataclass",
    "register",
    "run_figure",
    "run_sweep",
    "scenario",
    "shipped_dir",
    "sim_spec",
    "simulate",
    "sobol",
    "sweep_figures",
    "tracking_error",
    "tune",
    "unregister",
    "with_leaf",
    "worst_case",
]

if TYPE_CHECKING:  # what static tools and the API docs see; at run time, __getattr__ below
    from . import tune as tune  # callable: tune.tune
    from .api import Result as Result
    from .api import batch as batch
    from .api import get_leaf as get_leaf
    from .api import load_config as load_config
    from .api import load_sweep_spec as load_sweep_spec
    from .api import load_tune_spec as load_tune_spec
    from .api import scenario as scenario
    from .api import sim_spec as sim_spec
    from .api import simulate as simulate
    from .api import with_leaf as with_leaf
    from .controllers import InnerLoop as InnerLoop
    from .controllers import OuterLaw as OuterLaw
    from .observers import Observer as Observer
    from .params import group as group
    from .params import leaf as leaf
    from .params import pytree_dataclass as pytree_dataclass
    from .plots import run_figure as run_figure
    from .plots import sweep_figures as sweep_figures
    from .plugins import load_plugin as load_plugin
    from .plugins import load_plugins as load_plugins
    from .robot import tracking_error as tracking_error
    from .robust.sobol import SobolResult as SobolResult
    from .robust.sobol import sobol as sobol
    from .robust.worst import WorstResult as WorstResult
    from .robust.worst import worst_case as worst_case
    from .schemes import Command as Command
    from .schemes import Scheme as Scheme
    from .schemes import get_scheme as get_scheme
    from .schemes import register as register
    from .schemes import unregister as unregister
    from .schemes.cascade import cascade as cascade
    from .shipped import shipped_dir as shipped_dir
    from .sim import Scenario as Scenario
    from .sim import SimSpec as SimSpec
    from .sim import make_rollout as make_rollout
    from .specs import ConfigError as ConfigError
    from .sweep import SweepResult as SweepResult
    from .sweep import run_sweep as run_sweep
    from .testing import check_scheme as check_scheme


def __getattr__(name: str):
    where = _EXPORTS.get(name)
    if where is None:
        raise AttributeError(f"module 'nwmr_jax' has no attribute {name!r}")
    module, _, attribute = where.partition(":")
    value = getattr(importlib.import_module(f".{module}", __name__), attribute or name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


class _CallableModule(types.ModuleType):
    """A module of the package that is also its public function (`_CALLABLE_MODULES`)."""

    def __call__(self, *args, **kwargs):
        module, name = _CALLABLE_MODULES[self.__name__.rsplit(".", 1)[1]]
        return getattr(importlib.import_module(f".{module}", __name__), name)(*args, **kwargs)


def _callable_module(name: str) -> property:
    def get(package):
        module = importlib.import_module(f".{name}", __name__)
        if not isinstance(module, _CallableModule):
            module.__class__ = _CallableModule
        return module

    def bind(package, value):  # the import system binds the submodule here: nothing to keep
        pass

    return property(get, bind, doc=f"the module {name}, callable as nwmr_jax.{name}(...)")


class _Package(types.ModuleType):
    tune = _callable_module("tune")


sys.modules[__name__].__class__ = _Package
