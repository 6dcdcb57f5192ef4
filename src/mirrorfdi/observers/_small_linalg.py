r"""Products and Cholesky solves of small matrices, written so that XLA compiles them into the
loop that holds them (the EKF's step).

XLA's CPU backend hands a product of two matrices to YNNPACK and a factorisation or a
triangular solve to LAPACK. Both are library kernels, and a loop that holds one is run kernel
by kernel, paying the runtime's dispatch for each of its kernels, however small the matrices
(`mirrorfdi.enable_single_kernel_loops`; docs/benchmarks.md). Written here as sums of outer
products and column-by-column eliminations, unrolled over a static size, each is a handful
of fused elementwise operations, and the loop is compiled whole: one EKF run of the case
study (13 augmented states, 6 outputs) is about twice as fast.

Under `vmap` each function is the library's, batched as `vmap` batches it (a custom batching
rule): across runs the products are wide and the library kernels pay, and a batch's loop
written out would be compiled whole onto one core (a batch of the EKF lost a fifth to a
third of its speed that way). Their derivatives are the library's too, for `jax.grad` and
`jax.jacfwd` through the filter. Above `UNROLL_MAX` the library kernels are used: the
written-out forms grow the program with the size (the solves with its square). Results are
the library's to rounding (tests/test_small_linalg.py).
"""

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jaxtyping import Array, Float

from .._core.batching import with_batch_rule
from .._core.errors import ShapeError

#: The largest inner dimension or matrix size written out; above it, YNNPACK and LAPACK.
UNROLL_MAX = 16


def _library_when_batched(library):
    """Decorator: the written-out function, except under `vmap`, where ``library`` (the same
    mathematics) is batched instead, and for derivatives, which are the library's (so that
    `jax.grad` works through them)."""

    def rule(in_batched, *args):
        if not any(in_batched):
            return library(*args), False
        axes = tuple(0 if batched else None for batched in in_batched)
        return jax.vmap(library, in_axes=axes)(*args), True

    return lambda written_out: with_batch_rule(written_out, rule, library)


def matmul(a: Float[Array, "m k"], b: Float[Array, "k ..."]) -> Float[Array, "m ..."]:
    r"""$AB = \sum_i a_{:,i}\, b_{i,:}^T$ (``b`` a matrix or a vector), written out over the
    inner dimension $k$ when $k \le$ `UNROLL_MAX`."""
    k = a.shape[-1]
    if k != b.shape[0]:
        raise ShapeError(f"matmul: inner dimensions differ, {a.shape} and {b.shape}.")
    return jnp.matmul(a, b) if k > UNROLL_MAX else _matmul(a, b)


@_library_when_batched(jnp.matmul)
def _matmul(a, b):
    k = a.shape[-1]
    total = _outer(a[:, 0], b[0])
    for i in range(1, k):
        total = total + _outer(a[:, i], b[i])
    return total


def _outer(column: Float[Array, " m"], row: Float[Array, "..."]) -> Float[Array, "m ..."]:
    """``column`` times ``row`` (a scalar or a row vector), for both kinds of right side."""
    return column * row if row.ndim == 0 else column[:, None] * row[None, :]


def cholesky(s: Float[Array, "n n"]) -> Float[Array, "n n"]:
    r"""The lower Cholesky factor $L$, $LL^T = S$ (``s`` symmetric positive definite), by
    outer-product elimination: column $j$ is $l_j = S^{(j)}_{:,j} / \sqrt{S^{(j)}_{jj}}$,
    zero above the diagonal, and $S^{(j+1)} = S^{(j)} - l_j l_j^T$. A matrix that is not
    positive definite gives NaN, as LAPACK's does."""
    return jnp.linalg.cholesky(s) if s.shape[-1] > UNROLL_MAX else _cholesky(s)


@_library_when_batched(jnp.linalg.cholesky)
def _cholesky(s):
    n = s.shape[-1]
    rows = jnp.arange(n)
    columns = []
    for j in range(n):
        col = jnp.where(rows >= j, s[:, j] / jnp.sqrt(s[j, j]), 0.0)
        columns.append(col)
        s = s - col[:, None] * col[None, :]
    return jnp.stack(columns, axis=1)


def cho_solve(l: Float[Array, "n n"], b: Float[Array, "n ..."]) -> Float[Array, "n ..."]:
    r"""$x = (LL^T)^{-1} b$ for the lower factor ``l`` of `cholesky`: $Lw = b$ by forward
    substitution, then $L^T x = w$ by back substitution, each column by column."""
    return _library_cho_solve(l, b) if l.shape[-1] > UNROLL_MAX else _cho_solve(l, b)


def _library_cho_solve(l, b):
    return jsl.cho_solve((l, True), b)


@_library_when_batched(_library_cho_solve)
def _cho_solve(l, b):
    n = l.shape[-1]
    w = []
    for j in range(n):  # forward: w_j, then remove it from the rows below
        w.append(b[j] / l[j, j])
        b = b - _outer(l[:, j], w[j])
    r = jnp.stack(w)
    x = [None] * n
    for j in reversed(range(n)):  # back: L^T's column j is L's row j
        x[j] = r[j] / l[j, j]
        r = r - _outer(l[j, :], x[j])
    return jnp.stack(x)
