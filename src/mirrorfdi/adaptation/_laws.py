r"""The adaptation law of the last layer, one definition for every integrator.

For channel $j$ with feature vector $\phi$ and error signal $e_j$ (actuators:
$z = G_f(\hat x)^T M L r$; sensors: $(E^T r)_j$):

$$\dot w_j = \frac{\gamma_j\, K_j^{-1}\phi\, e_j}{1 + \|\phi\|^2/c^2} - \sigma w_j,$$

with $K_j = \nabla^2\psi$ of the mirror map (the identity for gradient descent). The sign is
the descent direction of $\tfrac12\|r\|^2$ (docs/adaptation.md): the paper prints it with a minus,
which in the scalar case $\dot x = u + f_a$, $y = x$ gives $s^2 + Ls - \gamma L = 0$, an
unstable loop. ``normalisation=None`` is the raw law ($c = \infty$).

A ``mask`` $P$ (0 or 1 per weight) gives the law structural zeros: it is mirror descent on
the subspace $\{W : W = P \odot W\}$, $\dot W = P \odot K^{-1}(P \odot \gamma\phi e^T)
- \sigma W$. For a $W$ in that subspace both maps here keep the rate in it without the
outer $P$ ($K_j^{-1}v = (v + c\,w_j)/a$ for the elastic net), which is why the masked law is
the restricted one and not merely a projection; the outer $P$ makes the zeros exact for any
map.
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
    mask: Float[Array, "n_features n_channels"] | None = None,
) -> Weights:
    r"""$\dot W$ of the law above; ``gamma`` per channel, ``sigma`` the sigma-modification,
    ``normalisation`` the constant $c$ of the normalised variant (or ``None``), ``mask``
    the weights that adapt (1) and those held at zero (0), or ``None`` for all adapting.
    With a mask, ``w`` must be zero where the mask is."""
    rate = mirror_map.inverse_hessian_vector_product(w, _gradient_step(w, phi, error, gamma, mask))
    if mask is not None:
        rate = mask * rate
    if normalisation is not None:
        rate = rate / _normaliser(w, phi, normalisation)
    return rate - sigma * w


def dual_rate(
    mirror_map: AbstractMirrorMap,
    w: Weights,
    phi: Float[Array, " n_features"],
    error: Float[Array, " n_channels"],
    *,
    gamma: Float[Array, " n_channels"],
    sigma=0.0,
    normalisation=None,
    mask: Float[Array, "n_features n_channels"] | None = None,
) -> Weights:
    r"""The same law in the dual variables $\Theta = \nabla\psi(W)$:

    $$\dot\Theta = \frac{P \odot \gamma\phi e^T}{1 + \|\phi\|^2/c^2} - \sigma K(W) W,$$

    so that $\dot W = K^{-1}\dot\Theta$ is `weight_rate` (the leak is the primal one
    written in the dual, $\sigma K W$: the two are one ODE in two coordinates, and the
    ultimate-boundedness argument of docs/adaptation.md holds unchanged). ``w`` is
    $\nabla\psi^*(\Theta)$ (`AbstractMirrorMap.grad_conjugate`). No $K^{-1}$ enters,
    so nothing here is stiff where a weight crosses $\sqrt\epsilon$; for the elastic net
    with $\epsilon = 0$ a column is exactly zero while $\|\theta_j\| \le \alpha$.
    With a mask, ``w`` is zero where the mask is, and so is the rate."""
    step = _gradient_step(w, phi, error, gamma, mask)
    if normalisation is not None:
        step = step / _normaliser(w, phi, normalisation)
    return step - sigma * mirror_map.curvature_times_weights(w)


def _gradient_step(w, phi, error, gamma, mask) -> Weights:
    """$P \\odot \\gamma\\phi e^T$, the step both forms of the law take (no mask: $P = 1$)."""
    step = phi[:, None] * (jnp.asarray(gamma, dtype=w.dtype) * error)[None, :]
    return step if mask is None else mask * step


def _normaliser(w, phi, normalisation):
    """$1 + \\|\\phi\\|^2 / c^2$ of the normalised law."""
    return 1.0 + jnp.sum(phi**2) / jnp.asarray(normalisation, dtype=w.dtype) ** 2
