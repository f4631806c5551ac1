"""Progress bars of long work (sweeps, tunes): one place that knows tqdm."""

from __future__ import annotations


def bar(enabled: bool, total: int, desc: str, unit: str, initial: int = 0):
    """A tqdm bar over `total` units (None when `enabled` is false: callers skip updates)."""
    if not enabled:
        return None
    from tqdm import tqdm  # deferred: only commands that show a bar pay for the import

    return tqdm(
        total=total,
        initial=initial,
        unit=unit,
        unit_scale=unit == "draw",
        desc=desc,
        dynamic_ncols=True,
    )
