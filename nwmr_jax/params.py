"""Parameter dataclasses whose every field is a pytree leaf, with documentation and ranges.

Every number of a scenario lives in a frozen dataclass registered as a pytree: each field is
a leaf, so it can be drawn, vmapped and differentiated. The field metadata (a one-line doc and
an allowed range) is what `config.py` validates TOML against and what `nwmr keys` prints, so
a key is documented exactly where it is defined.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax


def leaf(
    default: float,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    unit: str = "",
    inf: bool = False,
) -> Any:
    """A numeric parameter field: a default, a one-line doc and an allowed interval.

    Values must be finite unless `inf` says that an infinite value (inside the interval)
    means something, like `t_off = inf` (never ends).

    >>> import nwmr_jax as nw
    >>> @nw.pytree_dataclass
    ... class MyGains:
    ...     k: float = nw.leaf(2.0, "proportional gain", gt=0, unit="1/s")
    >>> MyGains().k, allowed_range(dataclasses.fields(MyGains)[0].metadata)
    (2.0, '> 0')
    """
    meta = {"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "unit": unit}
    if inf:
        meta["inf"] = True
    return dataclasses.field(default=default, metadata=meta)


def pytree_dataclass(cls: type) -> type:
    """Freeze `cls` as a dataclass and register every field as a pytree leaf.

    >>> import jax
    >>> import nwmr_jax as nw
    >>> @nw.pytree_dataclass
    ... class Gains:
    ...     k_p: float = nw.leaf(1.0, "proportional gain", ge=0)
    ...     k_i: float = nw.leaf(0.5, "integral gain", ge=0)
    >>> jax.tree.leaves(Gains())
    [1.0, 0.5]
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def allowed_range(meta: dict) -> str:
    """Human-readable interval of a field, e.g. '(0, 1]' or '>= 0' or 'any real'."""
    text = _interval(meta)
    return f"{text} (inf allowed)" if meta.get("inf") else text


def _interval(meta: dict) -> str:
    lo = meta.get("gt") if meta.get("gt") is not None else meta.get("ge")
    hi = meta.get("lt") if meta.get("lt") is not None else meta.get("le")
    if lo is None and hi is None:
        return "any real number"
    if hi is None:
        return f"{'>' if meta.get('gt') is not None else '>='} {_num(lo)}"
    if lo is None:
        return f"{'<' if meta.get('lt') is not None else '<='} {_num(hi)}"
    left = "(" if meta.get("gt") is not None else "["
    right = ")" if meta.get("lt") is not None else "]"
    return f"{left}{_num(lo)}, {_num(hi)}{right}"


def in_range(value: float, meta: dict) -> bool:
    """Whether `value` lies in the field's interval (NaN never does; an infinite value only
    where the field allows it)."""
    if not isinstance(value, int) and (
        math.isnan(value) or (math.isinf(value) and not meta.get("inf"))
    ):  # an int is finite (and may be too large for a float)
        return False
    checks = (
        ("gt", lambda b: value > b),
        ("ge", lambda b: value >= b),
        ("lt", lambda b: value < b),
        ("le", lambda b: value <= b),
    )
    return all(meta.get(name) is None or ok(meta[name]) for name, ok in checks)


def _num(x: float) -> str:
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:g}"


def group(cls: type, doc: str) -> Any:
    """A field holding a nested parameter dataclass (a TOML sub-table), default-constructed.

    >>> import nwmr_jax as nw
    >>> @nw.pytree_dataclass
    ... class Inner:
    ...     k: float = nw.leaf(1.0, "inner-loop gain", gt=0)
    >>> @nw.pytree_dataclass
    ... class Outer:
    ...     inner: Inner = nw.group(Inner, "the inner loop")
    >>> Outer().inner.k
    1.0
    """
    return dataclasses.field(default_factory=cls, metadata={"doc": doc})
