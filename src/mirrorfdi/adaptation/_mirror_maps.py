r"""Mirror maps for last-layer adaptation: potential, gradient, Hessian inverse, Bregman.

A mirror map is a strictly convex, column-separable potential $\psi(W)$ on the last-layer
weights $W$ (n_features x n_channels, column $w_j$ per fault channel). The continuous-time
mirror-descent law moves $W$ along $-\nabla^2\psi(W)^{-1} \nabla L$, so each map provides the
inverse Hessian applied to a vector, column by column, in closed form.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.numerics import float_array

Weights = Float[Array, "n_features n_channels"]
#: Newton steps of the generic `AbstractMirrorMap.grad_conjugate`, and of the elastic net's
#: scalar equation, which converges from below, monotonically: in at most 18 steps over
#: alpha in [1e-3, 1], beta xi in [0.1, 5], eps in [1e-12, 1] and |theta| in [1e-8, 1e3]
#: (`ElasticNet.radius`'s stopping test), the hardest next to the kink |theta| = alpha with
#: eps = 1e-12.
NEWTON_STEPS = 40
#: The elastic net's Newton stops on a column whose residual |g(rho) - |theta_j|| is within
#: this many times |theta_j| (8 roundings of float64): g is computed to about that, so
#: further steps would follow its rounding, not the root.
RESIDUAL_FLOOR = 8 * 2.220446049250313e-16


class AbstractMirrorMap(eqx.Module):
    """A column-separable mirror potential. Subclasses give the closed forms."""

    @abc.abstractmethod
    def potential(self, w: Weights) -> Float[Array, ""]:
        r"""$\psi(W)$."""

    @abc.abstractmethod
    def grad_potential(self, w: Weights) -> Weights:
        r"""$\nabla\psi(W)$, same shape as $W$."""

    @abc.abstractmethod
    def inverse_hessian_vector_product(self, w: Weights, v: Weights) -> Weights:
        r"""Column $j$: $K_j^{-1} v_j$ with $K_j = \nabla^2_{w_j}\psi$ (the Hessian is
        block-diagonal over columns)."""

    def hessian_vector_product(self, w: Weights, v: Weights) -> Weights:
        r"""Column $j$: $K_j v_j$. This generic form differentiates `grad_potential`
        (forward mode); the maps here override it with closed forms."""
        return jax.jvp(self.grad_potential, (w,), (v,))[1]

    def curvature_times_weights(self, w: Weights) -> Weights:
        r"""$K(W)\,W$ column by column, the leak of the dual law (`dual_rate`). This generic
        form is `hessian_vector_product` at $v = W$; a map whose Hessian is unbounded where
        $K(W)W$ is not overrides it with the closed form."""
        return self.hessian_vector_product(w, w)

    def grad_conjugate(self, theta: Weights) -> Weights:
        r"""$\nabla\psi^*(\Theta)$: the weights $W$ with $\nabla\psi(W) = \Theta$, the map
        from the dual (mirror) variables back to the weights. This generic form takes
        Newton steps $W \leftarrow W - K^{-1}(\nabla\psi(W) - \Theta)$ from
        $W = \Theta$ (`NEWTON_STEPS` of them); the maps here override it with closed
        forms."""

        def step(_, w):
            return w - self.inverse_hessian_vector_product(w, self.grad_potential(w) - theta)

        return jax.lax.fori_loop(0, NEWTON_STEPS, step, theta)

    def bregman_divergence(self, w_star: Weights, w: Weights) -> Float[Array, ""]:
        r"""$D_\psi(W^* \| W) = \psi(W^*) - \psi(W) - \langle \nabla\psi(W), W^* - W\rangle
        \ge 0$, zero only at $W^* = W$."""
        return (
            self.potential(w_star)
            - self.potential(w)
            - jnp.sum(self.grad_potential(w) * (w_star - w))
        )


class Euclidean(AbstractMirrorMap):
    r"""$\psi(W) = \tfrac12\|W\|_F^2$: the identity Hessian, so mirror descent is gradient
    descent."""

    def potential(self, w: Weights) -> Float[Array, ""]:
        return 0.5 * jnp.sum(w**2)

    def grad_potential(self, w: Weights) -> Weights:
        return w

    def inverse_hessian_vector_product(self, w: Weights, v: Weights) -> Weights:
        del w
        return v

    def hessian_vector_product(self, w: Weights, v: Weights) -> Weights:
        del w
        return v

    def grad_conjugate(self, theta: Weights) -> Weights:
        return theta


class ElasticNet(AbstractMirrorMap):
    r"""The elastic-net map of the paper (Definition elastic-net), per column $j$:

    $$\psi(W) = \frac{\beta}{2}\sum_j \xi_j \|w_j\|^2 + \alpha \sum_j \sqrt{\|w_j\|^2 + \epsilon}.$$

    Column Hessian $K_j = a_j I - b_j w_j w_j^T$ with $s_j = \sqrt{\|w_j\|^2 + \epsilon}$,
    $a_j = \beta\xi_j + \alpha/s_j$, $b_j = \alpha/s_j^3$. Sherman–Morrison gives
    $K_j^{-1} v = \frac{1}{a_j}\big(v + \frac{b_j\, (w_j^T v)}{a_j - b_j\|w_j\|^2}\, w_j\big)$,
    $O(n)$ per column, where $a_j - b_j\|w_j\|^2 = \beta\xi_j + \alpha\epsilon/s_j^3 > 0$.
    The group-lasso term prefers few active channels (a sparse explanation); the weights
    $\xi$ (e.g. from `mirrorfdi.geometry.mirror_map_weights`) stiffen poorly isolable ones.
    """

    alpha: Float[Array, ""]
    beta: Float[Array, ""]
    eps: Float[Array, ""]
    xi: Float[Array, " n_channels"]

    def __init__(self, *, alpha, beta, eps, xi):
        self.alpha = float_array(alpha)
        self.beta = float_array(beta)
        self.eps = float_array(eps)
        self.xi = float_array(xi, ndmin=1)

    def __check_init__(self):
        if self.xi.ndim != 1:
            raise ValueError(f"xi must be a vector (one weight per channel), got {self.xi.shape}.")

    def _s(self, w):
        return jnp.sqrt(jnp.sum(w**2, axis=0) + self.eps)

    def potential(self, w: Weights) -> Float[Array, ""]:
        return 0.5 * self.beta * jnp.sum(self.xi * jnp.sum(w**2, axis=0)) + self.alpha * jnp.sum(
            self._s(w)
        )

    def grad_potential(self, w: Weights) -> Weights:
        """$\\nabla\\psi(W)$; with $\\epsilon = 0$ a zero column gets the subgradient 0
        (the centre of $\\alpha$ times the unit ball), not 0/0."""
        s = self._s(w)
        curvature = jnp.where(s > 0, self.alpha / jnp.where(s > 0, s, 1.0), 0.0)
        return (self.beta * self.xi + curvature)[None, :] * w

    def grad_conjugate(self, theta: Weights) -> Weights:
        r"""Column $j$: $w_j = \rho\,\theta_j / \|\theta_j\|$, where $\rho = \|w_j\|$ solves
        $g(\rho) = \rho\,(\beta\xi_j + \alpha/\sqrt{\rho^2 + \epsilon}) = \|\theta_j\|$.

        With $\epsilon = 0$ it is the group soft-threshold
        $\rho = \max(\|\theta_j\| - \alpha, 0) / (\beta\xi_j)$: a column whose dual
        variable lies inside the ball of radius $\alpha$ is exactly zero. With
        $\epsilon > 0$, $g$ is increasing and concave on $\rho \ge 0$, and the
        soft-threshold lies below the root ($g$ there is at most $\|\theta_j\|$), so Newton's
        steps from it increase monotonically to the root (until every column has converged,
        `radius`; at most `NEWTON_STEPS`)."""
        norm = jnp.sqrt(jnp.sum(theta**2, axis=0))
        rho, _ = self.radius(norm)
        direction = jnp.where(norm > 0, rho / jnp.where(norm > 0, norm, 1.0), 0.0)
        return direction[None, :] * theta

    def radius(self, norm: Float[Array, " n_channels"]):
        r"""Per column, the root $\rho$ of $g(\rho) = \|\theta_j\|$ (``norm``) that
        `grad_conjugate` takes, and the number of Newton steps taken (for all columns
        together: the loop runs until the last one has converged)."""
        b = self.beta * self.xi
        rho0 = jnp.maximum(norm - self.alpha, 0.0) / b
        smooth = self.eps > 0

        def step(carry):
            i, rho, _, _ = carry
            s = jnp.sqrt(rho**2 + self.eps)
            s = jnp.where(s > 0, s, 1.0)  # eps = 0 keeps rho0, where s is not needed
            g = rho * (b + self.alpha / s) - norm
            delta = jnp.where(smooth, g / (b + self.alpha * self.eps / s**3), 0.0)
            return i + 1, rho - delta, delta, g

        def unconverged(carry):
            # Monotone from below: a column has converged once its step is below rounding
            # of rho, or once its residual g is at the rounding floor of |theta_j| (below
            # that the steps only chase the rounding of g: for an inactive column, rho far
            # below |theta_j|, the relative test alone never passes). Most calls take a few
            # steps; NEWTON_STEPS bounds the rest.
            i, rho, delta, g = carry
            moving = (jnp.abs(delta) > 1e-15 * rho) & (jnp.abs(g) > RESIDUAL_FLOOR * norm)
            return (i < NEWTON_STEPS) & jnp.any(moving)

        steps, rho, _, _ = jax.lax.while_loop(unconverged, step, step((0, rho0, None, None)))
        return rho, steps

    def hessian_vector_product(self, w: Weights, v: Weights) -> Weights:
        s = self._s(w)
        a = self.beta * self.xi + self.alpha / s
        b = self.alpha / s**3
        return a[None, :] * v - (b * jnp.sum(w * v, axis=0))[None, :] * w

    def inverse_hessian_vector_product(self, w: Weights, v: Weights) -> Weights:
        r"""Column $j$: $K_j^{-1} v_j$, written with $u_j = w_j / s_j$ ($\|u_j\| \le 1$) and
        $r_j = \alpha / s_j$ so that no power of a small $s_j$ under- or overflows:
        $K_j^{-1} v = (v + \frac{r_j\,(u_j^T v)}{\beta\xi_j + r_j\epsilon/s_j^2}\,u_j) / a_j$.
        With $\epsilon = 0$ (and $\alpha > 0$) a zero column's curvature is unbounded, and its
        $K_j^{-1} v_j$ is 0: the limit across it, where the dual form holds the column at
        zero while $\|\theta_j\| \le \alpha$ (the primal law cannot leave zero there;
        `AdaptiveObserver` asks for the dual form at $\epsilon = 0$)."""
        r, u, eps_over_s2, unbounded = self._column_terms(w)
        a = self.beta * self.xi + r
        denom = self.beta * self.xi + r * eps_over_s2  # = a - b ||w||^2
        uv = jnp.sum(u * v, axis=0)
        out = (v + (r * uv / denom)[None, :] * u) / a[None, :]
        return jnp.where(unbounded[None, :], 0.0, out)

    def curvature_times_weights(self, w: Weights) -> Weights:
        r"""Column $j$: $K_j w_j = (\beta\xi_j + \alpha\epsilon / s_j^3)\, w_j$, the
        Hessian's two terms along $w_j$ combined (no cancellation between $\alpha/s_j$
        and $\alpha\|w_j\|^2/s_j^3$); with $\epsilon = 0$, $\beta\xi_j w_j$, and 0 on a
        zero column (the limit; `hessian_vector_product` is unbounded there)."""
        r, _, eps_over_s2, _ = self._column_terms(w)
        return (self.beta * self.xi + r * eps_over_s2)[None, :] * w

    def _column_terms(self, w: Weights):
        r"""Per column: $\alpha / s_j$, $w_j / s_j$, $\epsilon / s_j^2$, and whether the
        curvature is unbounded ($s_j = 0$, only with $\epsilon = 0$, and $\alpha > 0$)."""
        s = self._s(w)
        zero = s == 0.0
        s = jnp.where(zero, 1.0, s)  # a zero column's u is 0 and its r unused, or alpha = 0
        eps_over_s2 = jnp.where(self.eps > 0, self.eps / s**2, 0.0)
        return self.alpha / s, w / s[None, :], eps_over_s2, zero & (self.alpha > 0)


def dense_column_hessian(mirror_map: AbstractMirrorMap, w: Weights, column: int) -> jax.Array:
    """The Hessian of the potential in one column, by autodiff (for tests and analysis)."""

    def psi_of_column(c):
        return mirror_map.potential(w.at[:, column].set(c))

    return jax.hessian(psi_of_column)(w[:, column])
