"""The ``mirrorfdi`` command line. `main` enables float64 before anything else runs, and
keeps XLA's compilations on disk between commands (`compilation_cache_dir`)."""

import os
from pathlib import Path


def compilation_cache_dir() -> Path:
    """Where the command line keeps compiled programs: ``$JAX_COMPILATION_CACHE_DIR`` when
    set (JAX's own variable), else ``$XDG_CACHE_HOME/mirrorfdi/jax`` (``~/.cache`` by
    default). A command compiles its programs once per machine and version; later
    processes load them (a fresh `mirrorfdi diagnose` spends most of its time compiling
    otherwise). Removing the folder is always safe."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mirrorfdi" / "jax"


def main() -> None:
    """Console entry point."""
    import jax

    from .._core.precision import enable_x64

    enable_x64()
    jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
    # small programs too: a command is dozens of them, each compiled in 0.05 to 1 s
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    from ._app import run

    run()
