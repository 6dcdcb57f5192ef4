r"""The fault estimators' networks: $\hat f = W^T\phi(\hat x, u)$ with the last layer explicit.

$\phi$ is a smooth MLP body on normalised inputs $z = ((\hat x, u) - \mu)/s$: three
`Linear` layers with tanh after each (tanh: smooth and 1-Lipschitz, as the observer's
analysis asks of its features), followed by a constant feature 1, so a bias is always
representable. With the last layer $W$ (n_features, n_outputs) the estimator is a 4-layer
MLP; the observer keeps $\phi$ fixed and adapts $W$.

Optionally some inputs pass straight through as features, $v_i / c_i$ (``passthrough``
indices $i$ of $v = (\hat x, u)$, scales $c_i$): for a loss of effectiveness,
$f_a = (\eta - 1) \odot u + b$ is exactly linear in $(u, 1)$, and a network can only
approximate that; the learned features then model what $(u, 1)$ leaves.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.errors import ConfigurationError
from .._core.types import Input, State
from ..observers import AbstractFeatures


class LearnedFeatures(AbstractFeatures):
    """$\\phi(\\hat x, u)$: the trained body of an estimator network, ready for the observer."""

    layers: tuple[eqx.nn.Linear, ...]
    input_mean: Float[Array, " n_in"]
    input_std: Float[Array, " n_in"]
    output_mean: Float[Array, " n_body"]
    output_transform: Float[Array, "n_body n_body"]
    passthrough_scale: Float[Array, " n_pass"]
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
        passthrough_scale=None,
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
        if any(not 0 <= i < n_in for i in self.passthrough):
            raise ConfigurationError(
                f"passthrough indices must lie in [0, {n_in}) (the inputs (x, u)), "
                f"got {self.passthrough}."
            )
        scale = self.input_std[jnp.asarray(self.passthrough, dtype=int)]
        if passthrough_scale is not None:
            given = jnp.asarray(passthrough_scale, dtype=float).reshape(-1)
            if given.shape != scale.shape:
                raise ConfigurationError(
                    f"passthrough_scale needs {scale.size} values, got {given.size}."
                )
            scale = given
        self.passthrough_scale = scale
        n_body = len(self.passthrough) + n_learned
        self.output_mean = jnp.zeros(n_body)
        self.output_transform = jnp.eye(n_body)
        self.n_features = n_body + 1

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_features"]:
        v = jnp.concatenate([x_hat, u])
        z = (v - self.input_mean) / self.input_std
        for layer in self.layers:
            z = jnp.tanh(layer(z))
        skip = v[jnp.asarray(self.passthrough, dtype=int)] / self.passthrough_scale
        body = self.output_transform @ (jnp.concatenate([skip, z]) - self.output_mean)
        return jnp.concatenate([body, jnp.ones(1, dtype=z.dtype)])

    def whitened(
        self, samples: Float[Array, "N n_features"], learned_rms: float = 1.0
    ) -> "LearnedFeatures":
        r"""The same span, with the learned features made orthogonal to the passed-through
        ones and the constant over ``samples`` of $\phi$, and whitened to covariance
        ``learned_rms``$^2 I$: a linear change of the last layer's coordinates that leaves
        every least-squares fit unchanged. An isotropic Gram matrix is what gradient and
        mirror-descent adaptation converge fastest on; ``learned_rms`` < 1 makes the online
        law move the learned weights more slowly than those of the passed-through features
        (the adaptation rate of a weight scales with its feature's square). The
        passed-through features are left as they are: in their own coordinates a loss of
        effectiveness on one channel is one weight, which is what the elastic-net map's
        sparsity needs."""
        n_pass = len(self.passthrough)
        body = samples[:, :-1]
        current = self.output_transform
        # back to the raw (skip, tanh) coordinates, then regress tanh on (skip, 1)
        raw = jnp.linalg.solve(current, body.T).T + self.output_mean[None, :]
        skip, hidden = raw[:, :n_pass], raw[:, n_pass:]
        design = jnp.concatenate([skip, jnp.ones((len(raw), 1), dtype=raw.dtype)], axis=1)
        coef = jnp.linalg.lstsq(design, hidden)[0]
        residual = hidden - design @ coef
        vals, vecs = jnp.linalg.eigh(jnp.cov(residual, rowvar=False))
        # a feature that is (nearly) a combination of others is kept, not blown up
        vals = jnp.maximum(vals, 1e-12 * vals.max())
        t2 = learned_rms * (vecs / jnp.sqrt(vals)[None, :]).T
        n_hidden = hidden.shape[1]
        # body = T (raw - m): passthrough rows the identity, learned rows t2 (h - C s - c0)
        transform = jnp.block(
            [
                [jnp.eye(n_pass, dtype=raw.dtype), jnp.zeros((n_pass, n_hidden), dtype=raw.dtype)],
                [-t2 @ coef[:n_pass].T, t2],
            ]
        )
        mean = jnp.concatenate([jnp.zeros(n_pass, dtype=raw.dtype), coef[n_pass]])
        return eqx.tree_at(lambda f: (f.output_mean, f.output_transform), self, (mean, transform))


class FaultEstimator(eqx.Module):
    """One estimator: features and the trained last layer ``w`` (n_features, n_outputs)."""

    features: LearnedFeatures
    w: Float[Array, "n_features n_outputs"]

    def __call__(self, x_hat: State, u: Input) -> Float[Array, " n_outputs"]:
        return self.w.T @ self.features(x_hat, u)
