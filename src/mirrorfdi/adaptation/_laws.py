r"""The adaptation law of the last layer, one definition for every integrator.

For channel $j$ with feature vector $\phi$ and error signal $e_j$ (actuators:
$z = G_f(\hat x)^T M L r$; sensors: $(E^T r)_j$):

$$\dot w_j = \frac{\gamma_j\, K_j^{-1}\phi\, e_j}{1 + \|\phi\|^2/c^2} - \sigma w_j,$$

with $K_j = \nabla^2\psi$ of the mirror map (the identity for gradient descent). The sign is
the descent direction of $\tfrac12\|r\|^2$ (SPEC section 4): the paper prints it with a minus,
which in the scalar case $\dot x = u + f_a$, $y = x$ gives $s^2 + Ls - \gamma L = 0$, an
unstable loop. ``normalisation=None`` is the raw law ($c = \infty$).
"""

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._mirror_maps import AbstractMirrorMap, Weights


def weight_rate(
    mirror_map: AbstractMirrorMap,
    w: Weights,
    phi: Float[Array, " n_features"],
    error: Float[Array, " n_channels"],
    *,
    gamma: Float[Array, " n_channels"],
    sigma=0.0,
    normalisation=None,
) -> Weights:
    r"""$\dot W$ of the law above; ``gamma`` per channel, ``sigma`` the sigma-modification,
    ``normalisation`` the constant $c$ of the normalised variant (or ``None``)."""
    gradient_step = phi[:, None] * (jnp.asarray(gamma, dtype=w.dtype) * error)[None, :]
    rate = mirror_map.inverse_hessian_vector_product(w, gradient_step)
    if normalisation is not None:
        rate = rate / (1.0 + jnp.sum(phi**2) / jnp.asarray(normalisation, dtype=w.dtype) ** 2)
    return rate - sigma * w
