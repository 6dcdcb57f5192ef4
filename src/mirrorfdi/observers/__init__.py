"""Observers: state and fault estimates from measurements, co-simulated or offline."""

from ._adaptive import AdaptiveObserver as AdaptiveObserver
from ._adaptive import ObserverState as ObserverState
from ._contraction import ContractionDesign as ContractionDesign
from ._contraction import contraction_rates as contraction_rates
from ._contraction import design_observer_gain as design_observer_gain
from ._features import AbstractFeatures as AbstractFeatures
from ._features import Constant as Constant
from ._features import InputAndBias as InputAndBias
from ._features import OnInputs as OnInputs
from ._features import Rescaled as Rescaled
from ._kalman import AugmentedEKF as AugmentedEKF
from ._kalman import AugmentedUKF as AugmentedUKF
from ._kalman import KalmanState as KalmanState
from ._kalman import sigma_points as sigma_points
from ._lyapunov import LyapunovMonitor as LyapunovMonitor
from ._lyapunov import fit_envelope as fit_envelope
from ._lyapunov import lyapunov_monitor as lyapunov_monitor
from ._mismatch import WithModel as WithModel
from ._runs import ESTIMATE_ARRAYS as ESTIMATE_ARRAYS
from ._runs import ObserverRun as ObserverRun
from ._runs import from_trajectory as from_trajectory
from ._runs import observe_telemetry as observe_telemetry
from ._telemetry import Telemetry as Telemetry
from ._telemetry import read_telemetry as read_telemetry
from ._telemetry import signal_columns as signal_columns
from ._telemetry import telemetry_columns as telemetry_columns
