r"""Subspaces from SVDs, and minimal principal angles that resolve tiny angles.

Every function works on fixed shapes (rank-deficient bases are zero-padded, not truncated),
so it can be `vmap`-ped over the samples of a trajectory.

**Rank tolerance.** A singular value counts when it exceeds ``atol``; the analyses set
``atol = RANK_RTOL * scale`` with ``scale`` the largest column norm of all the Jacobians at
that operating point, so that the same absolute yardstick decides every rank at the point
(a per-matrix relative tolerance would call a rounding-level column "rank one").

**Angles.** $\theta_{\min}(U, V) = \operatorname{atan2}(\sin, \cos)$ with
$\cos\theta_{\min} = \sigma_{\max}(Q_U^T Q_V)$ and
$\sin\theta_{\min} = \sigma_{\min}((I - Q_V Q_V^T) Q_U)$ over the $\operatorname{rank} U$
true singular values. The sine form is what resolves $10^{-8}$ rad (arccos of a cosine loses
half the digits there); the atan2 keeps angles near $\pi/2$ accurate too.
"""

import math

import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int

#: Singular values below RANK_RTOL times the scale of the problem are zero.
RANK_RTOL = 1e-9

_HI = lax.Precision.HIGHEST  # no TF32 shortcuts on accelerators: angles need every digit


def span(
    matrix: Float[Array, "m k"], atol: Float[Array, ""]
) -> tuple[Float[Array, "m r"], Int[Array, ""], Float[Array, "m m"]]:
    """``(basis, rank, complement)`` of the column space of ``matrix``.

    ``basis`` (m, min(m, k)) holds orthonormal columns for the first ``rank`` entries and
    zeros after; ``complement`` (m, m) holds an orthonormal basis of the orthogonal
    complement in its last ``m - rank`` columns and zeros before.
    """
    m, k = matrix.shape
    if k == 0:
        return matrix, jnp.asarray(0), jnp.eye(m, dtype=matrix.dtype)
    u, s, _ = jnp.linalg.svd(matrix, full_matrices=True)
    keep = s > atol
    rank = jnp.sum(keep)
    kk = min(m, k)
    basis = u[:, :kk] * (jnp.arange(kk) < rank)[None, :]
    complement = u * (jnp.arange(m) >= rank)[None, :]
    return basis, rank, complement


def orthonormal_basis(
    matrix: Float[Array, "m k"], atol: Float[Array, ""]
) -> tuple[Float[Array, "m r"], Int[Array, ""]]:
    """``(basis, rank)`` of the column space by Gram–Schmidt with column pivoting.

    At each step the remaining column of largest residual norm is taken if that norm exceeds
    ``atol`` (the diagonal of a column-pivoted QR, so the rank is revealed) and orthogonalised
    twice against the basis so far, which keeps the basis orthonormal to rounding. ``basis``
    has min(m, k) columns, zero after the first ``rank``.

    Written in plain `jax.numpy` on purpose: batched LAPACK calls (SVD, QR) under `vmap` can
    deadlock XLA's CPU thread pool (seen here with jaxlib 0.10 on two cores), and for the
    small matrices of an isolability analysis this is also faster.
    """
    m, k = matrix.shape
    kk = min(m, k)
    basis = jnp.zeros((m, kk), dtype=matrix.dtype)
    if kk == 0:
        return basis, jnp.asarray(0)
    residual = matrix
    free = jnp.ones(k, dtype=bool)
    rank = jnp.asarray(0)
    for step in range(kk):
        norms = jnp.where(free, jnp.linalg.norm(residual, axis=0), -1.0)
        j = jnp.argmax(norms)
        take = norms[j] > atol
        v = residual[:, j]
        for _ in range(2):  # "twice is enough" (Kahan–Parlett)
            v = v - jnp.matmul(basis, jnp.matmul(basis.T, v, precision=_HI), precision=_HI)
        v = jnp.where(take, v / jnp.where(take, jnp.linalg.norm(v), 1.0), 0.0)
        basis = basis.at[:, step].set(v)
        residual = residual - jnp.outer(v, jnp.matmul(v, residual, precision=_HI))
        free = free.at[j].set(False)
        rank = rank + take
    return basis, rank


def angle_to_span(
    v: Float[Array, " m"], basis: Float[Array, "m r"], rank: Int[Array, ""], atol
) -> Float[Array, ""]:
    r"""Angle (rad) between the line of ``v`` and the span of an orthonormal ``basis``:
    $\operatorname{atan2}(\|v - QQ^Tv\|, \|Q^Tv\|)$. NaN when $\|v\| \le$ ``atol``;
    $\pi/2$ when the span is $\{0\}$."""
    coef = jnp.matmul(basis.T, v, precision=_HI)
    sin = jnp.linalg.norm(v - jnp.matmul(basis, coef, precision=_HI))
    theta = jnp.arctan2(sin, jnp.linalg.norm(coef))
    theta = jnp.where(rank == 0, math.pi / 2, theta)
    return jnp.where(jnp.linalg.norm(v) > atol, theta, jnp.nan)


def min_angle_between_bases(
    qu: Float[Array, "m ku"], ru: Int[Array, ""], qv: Float[Array, "m kv"], rv: Int[Array, ""]
) -> Float[Array, ""]:
    r"""$\theta_{\min}$ between the spans of zero-padded orthonormal bases (rad).

    NaN when $U = \{0\}$ (undefined); $\pi/2$ when $V = \{0\}$ and $U \ne \{0\}$.
    """
    if qu.shape[1] == 0:
        return jnp.asarray(jnp.nan)
    if qv.shape[1] == 0:
        return jnp.where(ru > 0, math.pi / 2, jnp.nan)
    cross = jnp.matmul(qv.T, qu, precision=_HI)
    cos = jnp.linalg.svd(cross, compute_uv=False)[0]
    resid = qu - jnp.matmul(qv, cross, precision=_HI)
    sines = jnp.linalg.svd(resid, compute_uv=False)  # descending; zeros for padding last
    sin = sines[jnp.clip(ru - 1, 0, sines.shape[0] - 1)]
    theta = jnp.arctan2(sin, jnp.clip(cos, 0.0, 1.0))
    theta = jnp.where(rv == 0, math.pi / 2, theta)
    return jnp.where(ru == 0, jnp.nan, theta)


def min_principal_angle(
    a: Float[Array, "m ka"], b: Float[Array, "m kb"], *, atol: float | None = None
) -> Float[Array, ""]:
    """Minimal principal angle (rad) between the column spaces of ``a`` and ``b``.

    ``atol`` defaults to `RANK_RTOL` times the largest column norm of the two.
    """
    a, b = jnp.asarray(a, dtype=float), jnp.asarray(b, dtype=float)
    if atol is None:
        both = jnp.concatenate([a, b], axis=1)
        atol = RANK_RTOL * (jnp.max(jnp.linalg.norm(both, axis=0)) if both.size else 1.0)
    qa, ra, _ = span(a, atol)
    qb, rb, _ = span(b, atol)
    return min_angle_between_bases(qa, ra, qb, rb)


def residual_matrix(residue: np.ndarray, *, atol: float) -> np.ndarray:
    r"""$H$ of the sufficiency proof: an orthonormal basis of $\Pi^\perp$, as rows.

    $H v = 0$ for every $v$ in the residue subspace $\Pi$ = span(``residue``), and
    $\|H w\| = \|w\| \sin\angle(w, \Pi)$ for any $w$.
    """
    residue = np.asarray(residue, dtype=float)
    _, rank, complement = span(jnp.asarray(residue), jnp.asarray(atol))
    return np.asarray(complement)[:, int(rank) :].T


def verify_residual_matrix(
    h: np.ndarray, residue: np.ndarray, signature: np.ndarray, *, atol: float
) -> dict:
    """Check both properties of $H$: it annihilates the residue, and it keeps the rank of the
    signature (so the fault shows in $H Y$). Returns the measured numbers and the verdicts."""
    residue, signature = np.asarray(residue, float), np.asarray(signature, float)
    annihilation = float(np.linalg.norm(h @ residue)) if residue.size else 0.0
    sig_rank = (
        int(np.sum(np.linalg.svd(signature, compute_uv=False) > atol)) if signature.size else 0
    )
    hs = h @ signature
    hs_rank = int(np.sum(np.linalg.svd(hs, compute_uv=False) > atol)) if hs.size else 0
    scale = max(1.0, float(np.linalg.norm(residue))) if residue.size else 1.0
    return {
        "annihilation": annihilation,
        "annihilates_residue": annihilation <= 1e3 * np.finfo(float).eps * scale,
        "signature_rank": sig_rank,
        "rank_after_h": hs_rank,
        "keeps_signature_rank": hs_rank == sig_rank,
        "sensitivity": (
            float(np.linalg.svd(hs, compute_uv=False).min() / np.linalg.norm(signature, 2))
            if hs.size and sig_rank
            else 0.0
        ),
    }
