"""Up-front size checks: what a command will need, refused before anything is compiled.

The estimates are deliberately simple and on the safe side; they were calibrated against
XLA's own `compiled.memory_analysis()` on this project's schemes (float32, CPU):

- a metrics-only batch (sweep chunk, bench size) holds about 35-90 floats per draw
  (kanayama_pi 34, gismc 54, fuzzy_ifo_smc_eso 89): we count 2 x (scenario leaves + metric
  outputs) per draw, which is 2.6x to 7x that;
- reverse-mode tuning keeps the scan's residuals, about 2-3 floats per scenario leaf per draw
  and step (kanayama_pi 131 with 67 leaves, gismc 228 with 77): we count 4 per leaf;
- a recorded run (`nwmr run`) holds each recorded signal once on the device, once in NumPy
  and once in the pandas frame: 3 x its exact size.

A need above `FRACTION` of the memory free now is refused with the estimate and a way out.
"""

from __future__ import annotations

import math
import os

from .specs import ConfigError

FRACTION = 0.8
GRAD_FLOATS_PER_LEAF = 4


def available_bytes() -> int:
    """Memory free for a new computation: MemAvailable of /proc/meminfo (else physical RAM)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 2**62


def device_bytes() -> int | None:
    """The memory of one accelerator (None on the CPU, where it is the host's)."""
    # deferred: jax (budget imports no jax at the top)
    import jax

    d = jax.local_devices()[0]
    if d.platform == "cpu":
        return None
    try:
        stats = d.memory_stats() or {}
    except Exception:  # noqa: BLE001 - a backend without memory statistics: no device limit
        return None
    return stats.get("bytes_limit")


def human(n: float) -> str:
    """Bytes for a message: 512 MB, 3.2 GB, 1.5e+06 GB."""
    if n < 1e9:
        return f"{n / 1e6:.3g} MB"
    return f"{n / 1e9:.3g} GB"


def check(need: float, what: str, way_out: str, limit: float | None = None) -> None:
    """`ConfigError` when `need` bytes exceed FRACTION of `limit` (default: free host memory)."""
    limit = available_bytes() if limit is None else limit
    if not need <= FRACTION * limit:
        raise ConfigError(
            f"{what} needs about {human(need)}, more than the {human(FRACTION * limit)} "
            f"available ({FRACTION:.0%} of {human(limit)} free); {way_out}"
        )


def n_leaves(scenario) -> int:
    # deferred: jax (budget imports no jax at the top)
    import jax

    return len(jax.tree.leaves(scenario))


def metric_count(scheme_name: str) -> int:
    """An upper bound of the metrics a scheme's rollout returns (every estimate counted)."""
    # deferred: these import jax (budget imports no jax at the top)
    from . import metrics
    from .robot import PLANTS, truth_names
    from .schemes import SCHEMES

    plant = PLANTS[SCHEMES[scheme_name].plant]
    return len(metrics.names(True)) + len(metrics.estimation_names(truth_names(plant)))


def batch_bytes_per_draw(cfg, itemsize: int) -> int:
    """Device bytes one draw of a metrics-only batch of `cfg` needs (see the module doc)."""
    return 2 * (n_leaves(cfg.scenario) + metric_count(cfg.spec.scheme)) * itemsize


def grad_bytes(cfg, n_draws: int, itemsize: int) -> int:
    """Device bytes of a reverse-mode gradient through `n_draws` rollouts of `cfg`."""
    per = GRAD_FLOATS_PER_LEAF * n_leaves(cfg.scenario) * itemsize
    return per * n_draws * cfg.spec.n_steps


def recorded_bytes(cfg) -> int:
    """Host bytes of `nwmr run`'s recorded trajectory: 3 x the exact size of its signals."""
    # deferred: jax (budget imports no jax at the top)
    import jax

    from .sim import make_rollout

    _, sig = jax.eval_shape(make_rollout(cfg.spec, record=True), cfg.scenario)
    return 3 * sum(math.prod(s.shape) * s.dtype.itemsize for s in jax.tree.leaves(sig))
