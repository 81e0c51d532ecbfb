"""How many CPU cores this process may use: the one count the batch, the detection stage and the
forked workers size themselves by."""

from __future__ import annotations

import os


def usable_cores() -> int:
    """Cores this process may use (its CPU affinity on Linux, else the machine's count), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):   # not on Linux
        return max(1, os.cpu_count() or 1)
