"""Small numerical helpers shared by the layers."""

import jax
import jax.numpy as jnp
import numpy as np


def _any_traced(values) -> bool:
    return any(isinstance(v, jax.core.Tracer) for v in jax.tree.leaves(values))


def array_module(*values):
    """NumPy for concrete values, jax.numpy when any is traced: a model built outside a
    trace then computes its derived constants without a small XLA program per operation
    (the first `Spacecraft()` of a process spent 0.27 s compiling or loading them)."""
    return jnp if _any_traced(values) else np


def traced_once(fun, *values):
    """``fun`` under `jax.jit` when any of ``values`` (pytrees) is traced, else ``fun``.

    A function called several times within one trace (the stages of an RK4 step) is then
    traced once and called, and XLA inlines the calls: the same compiled program, for a
    fraction of the tracing (the co-simulation's went from 2.2 to 0.7 s, measured). Outside
    a trace ``fun`` runs as it is, rather than being compiled for one call."""
    return jax.jit(fun) if _any_traced(values) else fun


def device_array(x) -> jax.Array:
    """``x`` as a JAX array: a NumPy array is transferred as it is (its dtype kept), other
    values go through `jnp.asarray`. `jnp.asarray` lifts a NumPy array with a small
    compiled program of its own for every new shape and dtype, 8 to 25 ms each in a fresh
    process (measured); a diagnosis loads dozens of shapes."""
    if isinstance(x, np.ndarray):
        return jax.device_put(x)
    return jnp.asarray(x)


def float_array(x, ndmin: int = 0) -> jax.Array:
    """``x`` as a JAX array of the default float dtype, with at least ``ndmin`` dimensions
    (leading ones added, as `np.array`'s ``ndmin``). A concrete value is converted by NumPy
    and transferred (`device_array`): `jnp.asarray` with a dtype, or `jnp.atleast_1d`, on a
    concrete value runs a small program of its own, compiled or loaded per shape, and a
    model or observer built from a dozen such constants paid 10 to 30 ms for each in a
    fresh process (measured). A traced value stays traced."""
    dtype = jnp.result_type(float)
    if isinstance(x, jax.core.Tracer):
        a = jnp.asarray(x, dtype=dtype)
        return a.reshape((1,) * (ndmin - a.ndim) + a.shape) if a.ndim < ndmin else a
    if isinstance(x, jax.Array) and x.dtype == dtype and x.ndim >= ndmin:
        return x
    return device_array(np.array(x, dtype=dtype, ndmin=ndmin))


def matvec(a: jax.Array, v: jax.Array) -> jax.Array:
    """``a @ v`` for the small matrices of a model's right-hand side, as a fused sum.

    On CPU, XLA lowers each tiny ``dot`` to a library call whose overhead dwarfs a 3 x 3
    product; an elementwise multiply-and-sum fuses with its neighbours instead (measured 2x
    faster on the spacecraft vector field).
    """
    return jnp.sum(a * v[..., None, :], axis=-1)


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a @ b`` as a fused sum, for the same reason as `matvec`."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)
