"""Observers: state and fault estimates from measurements, co-simulated or offline."""

from ._adaptive import AdaptiveObserver as AdaptiveObserver
from ._adaptive import ObserverState as ObserverState
from ._contraction import ContractionDesign as ContractionDesign
from ._contraction import contraction_rates as contraction_rates
from ._contraction import design_observer_gain as design_observer_gain
from ._features import AbstractFeatures as AbstractFeatures
from ._features import Constant as Constant
from ._features import InputAndBias as InputAndBias
