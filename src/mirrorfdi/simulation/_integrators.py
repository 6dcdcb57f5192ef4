r"""Fixed-step integrators for $\dot x = F(t, x)$."""

import abc
from collections.abc import Callable

import equinox as eqx
import jax

from .._core.numerics import traced_once
from .._core.types import Scalar, State

VectorField = Callable[[Scalar, State], State]


class AbstractIntegrator(eqx.Module):
    """One fixed step of an explicit one-step method."""

    order: eqx.AbstractClassVar[int]

    @abc.abstractmethod
    def step(self, fun: VectorField, t: Scalar, x: State, dt: Scalar) -> State:
        """Advance ``x`` at time ``t`` by ``dt`` along ``fun(t, x)``."""


class RK4(AbstractIntegrator):
    r"""The classical fourth-order Runge–Kutta method (global error $O(dt^4)$)."""

    order = 4

    def step(self, fun: VectorField, t: Scalar, x: State, dt: Scalar) -> State:
        half = 0.5 * dt
        fun = traced_once(fun, t, x)  # the four stages share one trace
        k1 = fun(t, x)
        k2 = fun(t + half, jax.tree.map(lambda a, b: a + half * b, x, k1))
        k3 = fun(t + half, jax.tree.map(lambda a, b: a + half * b, x, k2))
        k4 = fun(t + dt, jax.tree.map(lambda a, b: a + dt * b, x, k3))
        return jax.tree.map(
            lambda a, b1, b2, b3, b4: a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
            x,
            k1,
            k2,
            k3,
            k4,
        )


class Euler(AbstractIntegrator):
    r"""Forward Euler (global error $O(dt)$); for comparisons and quick checks."""

    order = 1

    def step(self, fun: VectorField, t: Scalar, x: State, dt: Scalar) -> State:
        return jax.tree.map(lambda a, b: a + dt * b, x, fun(t, x))
