"""Small numerical helpers shared by the layers."""

import jax
import jax.numpy as jnp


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
