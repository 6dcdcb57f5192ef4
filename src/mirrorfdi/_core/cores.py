"""How many cores this process may use."""

import os


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity on Linux, else the machine's
    count), at least 1: the default number of threads of the work that runs compiled runs
    side by side (`mirrorfdi.simulation.parallel_vmap`, a diagnosis's calibration records)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
