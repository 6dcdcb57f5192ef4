"""Feature maps phi(x_hat, u) of the fault estimators (the last layer adapts on them)."""

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.types import Input, State


class AbstractFeatures(eqx.Module):
    """A smooth feature map $\\phi(\\hat x, u)$ of shape (n_features,)."""

    n_features: eqx.AbstractVar[int]

    @abc.abstractmethod
    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        """Features at the estimated state and the applied command."""


class InputAndBias(AbstractFeatures):
    """$\\phi = (u / u_s, 1)$: enough to represent a loss of effectiveness (weight
    $(\\eta_i - 1) u_s$ on $u_i / u_s$) and a constant bias, for any model.

    ``input_scale`` $u_s$ (units of $u$) puts the input features on the scale of the bias
    feature: the adaptation moves a weight at a rate proportional to its feature, so with
    $u_s = 1$ and inputs of a few mN m (the spacecraft) the bias would absorb everything.
    """

    n_inputs: int = eqx.field(static=True)
    input_scale: float = eqx.field(static=True, default=1.0)

    @property
    def n_features(self) -> int:
        return self.n_inputs + 1

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        del x_hat
        return jnp.concatenate([u / self.input_scale, jnp.ones(1, dtype=u.dtype)])


class Constant(AbstractFeatures):
    """$\\phi = (1)$: a constant per channel (e.g. sensor biases)."""

    n_features = 1

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " 1"]:
        del u
        return jnp.ones(1, dtype=x_hat.dtype)
