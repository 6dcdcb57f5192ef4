r"""The fault estimators' networks: $\hat f = W^T\phi(\hat x, u)$ with the last layer explicit.

$\phi$ is a smooth MLP body on normalised inputs $z = ((\hat x, u) - \mu)/s$: three
`Linear` layers with tanh after each (tanh: smooth and 1-Lipschitz, as the observer's
analysis asks of its features), followed by a constant feature 1, so a bias is always
representable. With the last layer $W$ (n_features, n_outputs) the estimator is a 4-layer
MLP; the observer keeps $\phi$ fixed and adapts $W$.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.types import Input, State
from ..observers import AbstractFeatures


class LearnedFeatures(AbstractFeatures):
    """$\\phi(\\hat x, u)$: the trained body of an estimator network, ready for the observer."""

    layers: tuple[eqx.nn.Linear, ...]
    input_mean: Float[Array, " n_in"]
    input_std: Float[Array, " n_in"]
    output_mean: Float[Array, " n_body"]
    output_transform: Float[Array, "n_body n_body"]
    n_features: int = eqx.field(static=True)
    passthrough: tuple[int, ...] = eqx.field(static=True)

    def __init__(
        self,
        n_in: int,
        hidden: int,
        n_learned: int,
        *,
        input_mean,
        input_std,
        key,
        passthrough: tuple[int, ...] = (),
    ):
        k1, k2, k3 = jax.random.split(key, 3)
        self.layers = (
            eqx.nn.Linear(n_in, hidden, key=k1),
            eqx.nn.Linear(hidden, hidden, key=k2),
            eqx.nn.Linear(hidden, n_learned, key=k3),
        )
        self.input_mean = jnp.asarray(input_mean, dtype=float)
        self.input_std = jnp.asarray(input_std, dtype=float)
        self.passthrough = tuple(int(i) for i in passthrough)
        n_body = len(self.passthrough) + n_learned
        self.output_mean = jnp.zeros(n_body)
        self.output_transform = jnp.eye(n_body)
        self.n_features = n_body + 1

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        z0 = (jnp.concatenate([x_hat, u]) - self.input_mean) / self.input_std
        z = z0
        for layer in self.layers:
            z = jnp.tanh(layer(z))
        skip = z0[jnp.asarray(self.passthrough, dtype=int)] if self.passthrough else z0[:0]
        body = self.output_transform @ (jnp.concatenate([skip, z]) - self.output_mean)
        return jnp.concatenate([body, jnp.ones(1, dtype=z.dtype)])

    def whitened(self, samples: Float[Array, "N n_features"]) -> "LearnedFeatures":
        r"""The same span with the body centred and whitened over ``samples`` of $\phi$:
        a linear change of the last layer's coordinates that leaves every least-squares fit
        unchanged but makes the features' Gram matrix the identity, which is what gradient
        and mirror-descent adaptation converge fastest on."""
        body = samples[:, :-1]
        mean = body.mean(0)
        vals, vecs = jnp.linalg.eigh(jnp.cov(body, rowvar=False))
        # a feature that is (nearly) a combination of others is kept, not blown up
        vals = jnp.maximum(vals, 1e-12 * vals.max())
        transform = (vecs / jnp.sqrt(vals)[None, :]).T
        # compose with the current map: body = T (raw - m) -> T' (T (raw - m) - mean')
        new_t = transform @ self.output_transform
        new_m = self.output_mean + jnp.linalg.solve(self.output_transform, mean)
        return eqx.tree_at(lambda f: (f.output_mean, f.output_transform), self, (new_m, new_t))


class FaultEstimator(eqx.Module):
    """One estimator: features and the trained last layer ``w`` (n_features, n_outputs)."""

    features: LearnedFeatures
    w: Float[Array, "n_features n_outputs"]

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_outputs"]:
        return self.w.T @ self.features(x_hat, u)
