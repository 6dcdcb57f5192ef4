"""The parts a closed loop is made of, besides the plant: controller, observer slot, noise."""

import abc

import equinox as eqx
from jaxtyping import Array, Float, PyTree

from .._core.types import Input, Output, Scalar
from ..systems import AbstractControlAffineSystem


class AbstractController(eqx.Module):
    """A memoryless output-feedback law ``u = k(t, y)`` evaluated at each sample time.

    It sees only the measured output (faults and noise included), never the true state.
    Keep gains as array fields so that new values do not recompile a simulation.
    """

    @abc.abstractmethod
    def __call__(self, t: Scalar, y: Output) -> Input:
        """The commanded input at sample time ``t`` from measurement ``y``."""


class AbstractObserver(eqx.Module):
    """An estimator co-simulated with the plant: the slot the observers plug into.

    At every sample $t_k$ the simulator records the observer's state (the estimate *at*
    $t_k$), then calls `step` with the measurement $y_k$ and the held command $u_k$ to move it
    to $t_{k+1}$, the same held values the plant integrates with.
    """

    @abc.abstractmethod
    def init(self, system: AbstractControlAffineSystem, t0: Scalar) -> PyTree[Array]:
        """The observer state at the first sample time ``t0``."""

    @abc.abstractmethod
    def step(
        self,
        system: AbstractControlAffineSystem,
        state: PyTree[Array],
        t: Scalar,
        y: Output,
        u: Input,
        dt: Scalar,
    ) -> PyTree[Array]:
        """Advance ``state`` from ``t`` to ``t + dt`` with ``y`` and ``u`` held."""


class Noise(eqx.Module):
    r"""White noise, drawn independently at every sample from the simulation's PRNG key.

    - ``measurement_std`` (n_outputs,): std of the noise added to $y_k$, in output units;
    - ``process_std`` (n_states,): std of a disturbance $d$ held over each step and added to
      the plant's vector field, in state units per second.
    """

    measurement_std: Float[Array, " n_outputs"]
    process_std: Float[Array, " n_states"]
