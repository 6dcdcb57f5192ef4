"""The ``mirrorfdi`` command line. `main` enables float64 before anything else runs, keeps
XLA's compilations on disk between commands (`compilation_cache_dir`), and spares a command
the garbage collector's scans of what lives as long as the process (`main`)."""

import gc

from .._core.compilation import compilation_cache_dir as compilation_cache_dir

#: The collector's thresholds in a command (Python's defaults: 700, 10, 10). Tracing makes
#: objects by the hundred thousand, most of them freed by reference counting, and every
#: 700 allocations more than frees the youngest generation is scanned; a fresh `mirrorfdi
#: diagnose` spent 0.4 s in 645 collections, 0.1 s in 8 with these. Chosen on CPython 3.11;
#: the peak memory of the longer in-process commands did not grow with them (`reproduce`
#: in one process, 12 s runs: 1.38 and 1.40 GB against 1.46 and 1.37 GB with the defaults;
#: `train --quick`, the compilation cache filled: 0.87 to 0.88 GB either way).
GC_THRESHOLDS = (50_000, 20, 100)


def main() -> None:
    """Console entry point.

    The objects of the stack imported first (JAX and NumPy) live until the process
    ends: they are frozen (`gc.freeze`) once imported, so that no collection scans them
    again, and so is everything else when the command returns, so that the interpreter's
    last collection at exit does not walk the heap that the process is about to free
    (0.45 s of a `diagnose`). Fresh `diagnose` processes on a 60 s, 100 Hz Scenario B file,
    alternately with and without these settings, five pairs (the compilation cache
    filled): 6.70, 6.82, 7.78, 7.34 and 9.01 s with them, 7.69, 9.84, 8.33, 10.44 and
    10.32 s without, every output byte for byte the same.
    """
    from .._core.compilation import configure_process

    gc.set_threshold(*GC_THRESHOLDS)
    configure_process()
    gc.freeze()
    from ._app import run

    try:
        run()
    finally:
        gc.freeze()
