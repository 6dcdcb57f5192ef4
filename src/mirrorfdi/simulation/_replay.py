"""Replaying recorded inputs as a controller (open-loop analyses, telemetry)."""

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.types import Input, Output, Scalar
from ._interfaces import AbstractController


class ReplayController(AbstractController):
    """Commands the recorded input of the sample nearest to ``t``, ignoring measurements.

    ``inputs[k]`` is the input at ``t0 + k dt``; times beyond the record hold its ends.
    """

    t0: Scalar
    dt: Scalar
    inputs: Float[Array, "N n_inputs"]

    def __init__(self, t0, dt, inputs):
        self.t0 = jnp.asarray(t0, dtype=float)
        self.dt = jnp.asarray(dt, dtype=float)
        self.inputs = jnp.asarray(inputs, dtype=float)

    def __call__(self, t: Scalar, y: Output) -> Input:
        del y
        k = jnp.clip(jnp.round((t - self.t0) / self.dt), 0, self.inputs.shape[0] - 1)
        return self.inputs[k.astype(int)]
