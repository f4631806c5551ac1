"""Progress bars of long work (sweeps, tunes): one place that knows tqdm."""

from __future__ import annotations

import functools


def bar(enabled: bool, total: int, desc: str, unit: str, initial: int = 0, file=None):
    """A tqdm bar over `total` units (None when `enabled` is false: callers skip updates).

    Its final line is drawn once, by `close()`: the update that reaches `total` and a
    postfix set after it draw nothing (tqdm draws the last state up to three times, which a
    log, a notebook or a terminal without carriage returns shows as three lines)."""
    if not enabled:
        return None
    return _bar_class()(
        total=total,
        initial=initial,
        unit=unit,
        unit_scale=unit == "draw",
        desc=desc,
        dynamic_ncols=True,
        file=file,
    )


@functools.cache
def _bar_class():
    from tqdm import tqdm  # deferred: only commands that show a bar pay for the import

    class Bar(tqdm):
        def set_postfix_str(self, s: str = "", refresh: bool = False) -> None:
            super().set_postfix_str(s, refresh=False)  # shown with the next line drawn

        def update(self, n: float = 1) -> bool | None:
            if self.total is not None and self.n + n >= self.total and not self.disable:
                self.n += n  # the last step: close() draws the final line
                return False
            return super().update(n)

    return Bar
