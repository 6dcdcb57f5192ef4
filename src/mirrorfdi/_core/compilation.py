"""How a mirrorfdi process sets up JAX: float64, and XLA's compilations kept on disk between
processes (the command line, and every worker process of a campaign)."""

import os
from pathlib import Path


def compilation_cache_dir() -> Path:
    """Where compiled programs are kept: ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX's own
    variable), else ``$XDG_CACHE_HOME/mirrorfdi/jax`` (``~/.cache`` by default). A command
    compiles its programs once per machine and version; later processes load them (a fresh
    `mirrorfdi diagnose` spends most of its time compiling otherwise). Removing the folder is
    always safe."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mirrorfdi" / "jax"


def configure_process() -> None:
    """float64 on, and the on-disk compilation cache, for the rest of this process. Call it
    first, before any JAX array exists."""
    import jax

    from .precision import enable_x64

    enable_x64()
    jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
    # small programs too: a command is dozens of them, each compiled in 0.05 to 1 s
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
