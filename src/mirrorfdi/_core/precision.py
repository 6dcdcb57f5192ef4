"""How mirrorfdi uses 64-bit floats, in one place.

JAX computes in float32 unless ``jax_enable_x64`` is set *before any array is created*.
Geometry (principal angles down to 1e-8 rad), observers and the simulator need float64, so
they call :func:`require_x64`, which raises a clear error instead of silently losing digits.
The library never flips the flag on import. It is set by:

- the command line (first thing :mod:`mirrorfdi.cli` does),
- ``tests/conftest.py``,
- a user program, by calling :func:`enable_x64` (or
  ``jax.config.update("jax_enable_x64", True)``) at start-up.
"""

import jax


def enable_x64() -> None:
    """Switch JAX to 64-bit floats for the rest of the process.

    Call it at the start of a program, before any JAX array exists: arrays created earlier stay
    float32.
    """
    jax.config.update("jax_enable_x64", True)


def x64_enabled() -> bool:
    """Whether JAX creates float64 arrays by default."""
    return bool(jax.config.jax_enable_x64)


def require_x64(what: str) -> None:
    """Raise ``RuntimeError`` naming ``what`` unless 64-bit floats are enabled."""
    if not x64_enabled():
        raise RuntimeError(
            f"{what} needs 64-bit floats, but JAX is in 32-bit mode. Call "
            "`mirrorfdi.enable_x64()` (or `jax.config.update('jax_enable_x64', True)`) at the "
            "start of your program, before any JAX array is created."
        )
