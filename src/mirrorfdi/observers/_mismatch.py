"""Model mismatch: an observer that keeps its own model whatever plant it is run against."""

import equinox as eqx

from ..simulation import AbstractObserver
from ..systems import AbstractControlAffineSystem


class WithModel(AbstractObserver):
    """``observer`` run on ``model`` instead of the simulated plant.

    The simulator hands every observer the plant it simulates; a real estimator only has its
    designer's model. Wrapping it here makes the difference explicit (another inertia,
    misaligned wheel axes, states the model leaves out), and `from_trajectory` and the
    metrics then take ``model`` too.
    """

    observer: AbstractObserver
    model: AbstractControlAffineSystem = eqx.field()

    def init(self, system, t0):
        del system
        return self.observer.init(self.model, t0)

    def step(self, system, state, t, y, u, dt):
        del system
        return self.observer.step(self.model, state, t, y, u, dt)

    def estimates(self, system, state, u):
        del system
        return self.observer.estimates(self.model, state, u)
