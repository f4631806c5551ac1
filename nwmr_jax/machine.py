"""The machine a figure was measured on (CPU model, usable cores, JAX backend and devices).

Every benchmark table and manifest names it, because figures on a shared 2-core VM drift by
up to 2x between runs: a figure means something only beside the machine that gave it.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def machine() -> dict:
    """CPU model, usable cores, JAX's backend and local devices, and the versions."""
    import jax  # deferred: the CLI imports this module before it sets XLA's device count

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "usable_cores": len(os.sched_getaffinity(0)),
        "platform": jax.default_backend(),
        "devices": [str(d) for d in jax.local_devices()],
        "jax": jax.__version__,
        "python": platform.python_version(),
        "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),  # 1, 5 and 15 min
    }
