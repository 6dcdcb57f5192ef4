"""Decisions from fault estimates: effectiveness over a sliding window, detection by
threshold and dwell with thresholds calibrated on fault-free runs, event lists, isolation."""

from ._detection import Calibration as Calibration
from ._detection import Detection as Detection
from ._detection import Event as Event
from ._detection import calibrate_thresholds as calibrate_thresholds
from ._detection import detect as detect
from ._detection import dwell_peaks as dwell_peaks
from ._detection import fault_windows as fault_windows
from ._detection import fdi_statistics as fdi_statistics
from ._detection import thresholds_from_peaks as thresholds_from_peaks
from ._detection import trailing_minimum as trailing_minimum
from ._detection import window_peaks as window_peaks
from ._effectiveness import effectiveness as effectiveness
from ._effectiveness import excitation as excitation
