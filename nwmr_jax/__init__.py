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

`nwmr_jax.tune(spec)` runs a tune; the tuning subpackage behind it is `nwmr_jax.tuning`
(`nwmr_jax.tuning.load_spec`, its optimizers, ledger and figures).
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> the module that defines it ("module:attribute" where the names differ)

# the names `from nwmr_jax import *` and the API docs (griffe reads it as a literal) give;
# tests/test_api.py holds it to the import list below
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

if TYPE_CHECKING:  # the one list of the exports: where each name is defined (read by
    # static tools and the API docs; at run time, `_EXPORTS` is parsed from it and
    # `__getattr__` imports a name on first use); grouped by topic, not sorted
    # isort: off
    # scenarios, runs and batches (api.py)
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

    # sweeps in memory (sweep.py): the draws, statistics and manifest; .write(out) for files
    from .sweep import SweepResult as SweepResult
    from .sweep import run_sweep as run_sweep

    # robustness beyond a sweep (robust/): the worst case in the drawn box, Sobol indices
    from .robust.worst import WorstResult as WorstResult
    from .robust.worst import worst_case as worst_case
    from .robust.sobol import SobolResult as SobolResult
    from .robust.sobol import sobol as sobol

    # the closed loop
    from .sim import Scenario as Scenario
    from .sim import SimSpec as SimSpec
    from .sim import make_rollout as make_rollout

    # schemes and plugins
    from .schemes import Command as Command
    from .schemes import Scheme as Scheme
    from .schemes import get_scheme as get_scheme
    from .schemes import register as register
    from .schemes import unregister as unregister
    from .plugins import load_plugin as load_plugin
    from .plugins import load_plugins as load_plugins
    from .testing import check_scheme as check_scheme

    # the parts' protocols and the combinator that builds a scheme from them
    from .observers import Observer as Observer
    from .controllers import InnerLoop as InnerLoop
    from .controllers import OuterLaw as OuterLaw
    from .schemes.cascade import cascade as cascade

    # what a user's scheme is built from
    from .params import group as group
    from .params import leaf as leaf
    from .params import pytree_dataclass as pytree_dataclass
    from .robot import tracking_error as tracking_error

    # errors
    from .specs import ConfigError as ConfigError

    # tuning (tuning/): gains against an objective over draws, proven on held-out draws
    from .tuning import tune as tune

    # the committed scenario files, sweep and tune specs, wherever nwmr_jax is installed
    from .shipped import shipped_dir as shipped_dir

    # figures
    from .plots import run_figure as run_figure
    from .plots import sweep_figures as sweep_figures
    # isort: on


def _exports() -> dict[str, tuple[str, str]]:
    """public name -> (module, attribute), read from the `if TYPE_CHECKING:` imports above."""
    tree = ast.parse(Path(__file__).read_text(encoding="utf-8"))
    block = next(
        n for n in tree.body if isinstance(n, ast.If) and ast.unparse(n.test) == "TYPE_CHECKING"
    )
    return {
        a.asname or a.name: (imp.module, a.name)
        for imp in block.body
        if isinstance(imp, ast.ImportFrom)
        for a in imp.names
    }


_EXPORTS = _exports()


def __getattr__(name: str):
    where = _EXPORTS.get(name)
    if where is None:
        raise AttributeError(f"module 'nwmr_jax' has no attribute {name!r}")
    module, attribute = where
    value = getattr(importlib.import_module(f".{module}", __name__), attribute)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
