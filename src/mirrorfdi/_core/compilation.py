"""How a mirrorfdi process sets up JAX: float64, and what it keeps on disk between processes
(the command line, and every worker process of a campaign): XLA's compilations and the
solved contraction designs."""

import os
from pathlib import Path

#: Where this process keeps solved contraction designs (`design_cache_dir`): set by
#: `configure_process`, None (nothing kept) in a process that did not call it.
_DESIGNS: Path | None = None


def compilation_cache_dir() -> Path:
    """Where compiled programs are kept: ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX's own
    variable), else ``$XDG_CACHE_HOME/mirrorfdi/jax`` (``~/.cache`` by default). A command
    compiles its programs once per machine and version; later processes load them (a fresh
    `mirrorfdi diagnose` spends most of its time compiling otherwise). Removing the folder is
    always safe."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    return _user_cache() / "jax"


def _user_cache() -> Path:
    """``$XDG_CACHE_HOME/mirrorfdi`` (``~/.cache/mirrorfdi`` by default)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mirrorfdi"


def design_cache_dir() -> Path | None:
    """Where solved contraction LMIs are kept (`design_observer_gain`'s ``cache``):
    ``$MIRRORFDI_DESIGN_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/mirrorfdi/designs``, in a
    process set up by `configure_process`; None otherwise (a library user's process keeps
    nothing on disk unless it asks). An entry is keyed by the whole problem, the Jacobians
    at every sample included, so it is reused only for the same LMI; removing the folder is
    always safe."""
    return _DESIGNS


def _designs_dir() -> Path:
    if os.environ.get("MIRRORFDI_DESIGN_CACHE_DIR"):
        return Path(os.environ["MIRRORFDI_DESIGN_CACHE_DIR"])
    return _user_cache() / "designs"


def configure_process() -> None:
    """float64 on, the on-disk compilation cache and the design cache, for the rest of this
    process. Call it first, before any JAX array exists."""
    global _DESIGNS
    import jax

    from .precision import enable_x64

    enable_x64()
    jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
    # small programs too: a command is dozens of them, each compiled in 0.05 to 1 s
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    _DESIGNS = _designs_dir()
