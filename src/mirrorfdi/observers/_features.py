"""Feature maps phi(x_hat, u) of the fault estimators (the last layer adapts on them)."""

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.errors import ConfigurationError
from .._core.numerics import float_array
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


class Rescaled(AbstractFeatures):
    r"""$\phi' = s \odot \phi$: another map's features, each times a positive constant $s_k$.

    The span is the same, so any last layer of ``features`` has its twin here (weights
    $w_k / s_k$) and every least-squares fit is unchanged. What changes is the online law:
    a weight moves at a rate proportional to its feature's square, so $s_k$ sets how fast
    weight $k$ takes up a fault relative to the others (e.g. a constant bias feature against
    the input features). It also enters the normalisation $1 + \|\phi\|^2 / c^2$.
    """

    features: AbstractFeatures
    scale: Float[Array, " n_features"]
    n_features: int = eqx.field(static=True)

    def __init__(self, features: AbstractFeatures, scale):
        scale = _positive_scale(scale)
        if scale.shape != (features.n_features,):
            raise ConfigurationError(
                f"scale needs one value per feature, shape ({features.n_features},); "
                f"got shape {scale.shape}."
            )
        self.features, self.scale, self.n_features = features, scale, features.n_features

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        return self.scale * self.features(x_hat, u)


class OnInputs(AbstractFeatures):
    r"""$\phi'(\hat x, u) = \phi(\hat x, u_I)$: another map's features of some inputs only.

    For a model whose inputs include known signals besides the commands (the case study's
    measured wheel speeds after the wheel torques), ``features`` built for the commands
    alone serve unchanged: ``inputs`` (static) are the indices $I$ of the inputs it sees.
    """

    features: AbstractFeatures
    inputs: tuple[int, ...] = eqx.field(static=True)

    def __init__(self, features: AbstractFeatures, inputs):
        self.features = features
        self.inputs = tuple(int(i) for i in inputs)
        if not self.inputs or min(self.inputs) < 0 or len(set(self.inputs)) != len(self.inputs):
            raise ConfigurationError(
                f"inputs must be distinct input indices, at least one, got {self.inputs}."
            )

    @property
    def n_features(self) -> int:
        return self.features.n_features

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        first = self.inputs[0]
        if self.inputs == tuple(range(first, first + len(self.inputs))):
            return self.features(x_hat, u[first : first + len(self.inputs)])  # no gather
        return self.features(x_hat, u[jnp.asarray(self.inputs)])


class ChannelInputAndBias(AbstractFeatures):
    r"""$\phi = (u_{k_1}, s_1, \dots, u_{k_m}, s_m)$: per actuator channel $j$ its own input
    $u_{k_j}$ and a constant of that channel's scale $s_j$ (units of $u$), two features per
    channel, for a block-diagonal mask (`channel_mask`) that gives channel $j$ its pair.

    It is $s_j\,(u_{k_j} / s_j,\ 1)$: on its pair, a loss of effectiveness has weight
    $\eta_j - 1$ and a bias $b_j$ weight $b_j / s_j$, dimensionless whatever the input's
    units, so that one mirror map's constants serve every model.
    """

    inputs: tuple[int, ...] = eqx.field(static=True)
    scale: Float[Array, " m"]

    def __init__(self, inputs, scale):
        self.inputs = tuple(int(i) for i in inputs)
        scale = _positive_scale(scale)
        if scale.shape != (len(self.inputs),):
            raise ConfigurationError(
                f"scale needs one value per channel, shape ({len(self.inputs)},); got "
                f"shape {scale.shape}."
            )
        self.scale = scale

    @property
    def n_features(self) -> int:
        return 2 * len(self.inputs)

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        del x_hat
        return jnp.stack([u[jnp.asarray(self.inputs)], self.scale], axis=1).reshape(-1)


class ChannelConstants(AbstractFeatures):
    r"""$\phi = (s_1, \dots, s_q)$: one constant per channel, of that channel's scale (a
    sensor fault's units), for the identity mask: channel $j$'s weight is its bias over
    $s_j$."""

    scale: Float[Array, " q"]

    def __init__(self, scale):
        scale = _positive_scale(scale, ndmin=1)
        self.scale = scale

    @property
    def n_features(self) -> int:
        return int(self.scale.shape[0])

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        del x_hat, u
        return self.scale


def channel_mask(n_channels: int, per_channel: int) -> Float[Array, "n_features n_channels"]:
    """The block-diagonal mask of features that come ``per_channel`` to a channel, in
    channel order (`ChannelInputAndBias`: 2, `ChannelConstants`: 1)."""
    return jnp.kron(jnp.eye(n_channels), jnp.ones((per_channel, 1)))


def _positive_scale(scale, ndmin: int = 0):
    """``scale`` as a float array, refused unless every value is finite and positive."""
    values = np.array(scale, dtype=float, ndmin=ndmin)
    if not np.all(np.isfinite(values) & (values > 0)):
        raise ConfigurationError(f"scale must be finite and positive, got {values}.")
    return float_array(scale, ndmin=ndmin)
