"""Diagnosis for any model: the case file that describes a user's system (`load_case`),
the estimator built from it without training (`build_estimator`), and the diagnosis of a
recorded file (`diagnose`: estimates, calibrated thresholds, events, report), and methods
side by side on records with a known truth (`compare_methods`). The stages every diagnosis
shares (`fault_free_peaks`, `thresholds_of`, `decide`, `write_diagnosis`) serve the case
studies that read their telemetry their own way, and `run_plan` runs a case study's
reproduction plan."""

from ._case import Case as Case
from ._case import CaseError as CaseError
from ._case import load_case as load_case
from ._case import nominal_run as nominal_run
from ._compare import alarms_from_events as alarms_from_events
from ._compare import compare_methods as compare_methods
from ._compare import comparison_table as comparison_table
from ._compare import method_folder as method_folder
from ._compare import method_label as method_label
from ._compare import runs_table as runs_table
from ._compare import score as score
from ._diagnose import calibrate as calibrate
from ._diagnose import channels as channels
from ._diagnose import diagnose as diagnose
from ._diagnose import estimates_figure as estimates_figure
from ._diagnose import load_truth as load_truth
from ._diagnose import perturbed as perturbed
from ._diagnose import read_case_telemetry as read_case_telemetry
from ._diagnose import simulated_record as simulated_record
from ._estimator import CaseEstimator as CaseEstimator
from ._estimator import adaptation_gains as adaptation_gains
from ._estimator import build_estimator as build_estimator
from ._estimator import channel_scales as channel_scales
from ._runs import load_runs as load_runs
from ._runs import run_plan as run_plan
from ._settings import CalibrationSettings as CalibrationSettings
from ._settings import DecisionSettings as DecisionSettings
from ._settings import EstimatorSettings as EstimatorSettings
from ._settings import calibration_settings as calibration_settings
from ._settings import decision_settings as decision_settings
from ._settings import estimator_settings as estimator_settings
from ._stages import decide as decide
from ._stages import fault_activity as fault_activity
from ._stages import fault_free_peaks as fault_free_peaks
from ._stages import figure_png as figure_png
from ._stages import import_figures_and_decisions as import_figures_and_decisions
from ._stages import observation_threads as observation_threads
from ._stages import peaks_of as peaks_of
from ._stages import thresholds_of as thresholds_of
from ._stages import write_diagnosis as write_diagnosis
from ._training import train_case as train_case
from ._training import training_setup as training_setup
