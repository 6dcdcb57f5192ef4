"""The file-matched calibration of `mirrorfdi diagnose`: runs simulated ahead of their
observation calibrate exactly as runs simulated where they are observed, and a cached
calibration is found again without simulating anything."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.casestudies.spacecraft import _calibration as cal
from mirrorfdi.casestudies.spacecraft import _diagnose as dg

# 7 s of 100 Hz telemetry, alarms armed after 5 s: the shortest record that calibrates
PLAN = cal.CalibrationPlan(
    n_samples=701,
    every=10,
    control_every=10,
    attitude_noise=1e-4,
    rate_noise=1e-4,
    wheel_speed_max=None,
    runs=2,
)


def _thresholds(calibrations):
    return {source: np.asarray(c.threshold) for source, c in calibrations.items()}


def test_runs_started_ahead_calibrate_as_runs_made_where_observed(tmp_path):
    est = dg._Estimator(
        model=sc.Spacecraft(), method="md", trained=None, measurement_std=np.full(6, 1e-4)
    )
    est.observer(np.zeros(6))
    said = []
    alone, cached = cal.calibrate(est, PLAN, None, said.append)
    assert not cached and set(alone) == {"observer"}
    assert said == [f"calibrating: fault-free run {i} of 2 (7 s)" for i in (1, 2)]
    with ThreadPoolExecutor(2) as pool:
        simulations = cal.start_calibration_runs(PLAN, "md", None, tmp_path, pool)
        assert len(simulations) == PLAN.runs
        ahead, cached = cal.calibrate(est, PLAN, tmp_path, said.append, pool, simulations)
    assert not cached
    for source, threshold in _thresholds(alone).items():
        np.testing.assert_array_equal(_thresholds(ahead)[source], threshold)
    # the cache holds it now: nothing is simulated, and the same thresholds come back
    with ThreadPoolExecutor(2) as pool:
        assert cal.start_calibration_runs(PLAN, "md", None, tmp_path, pool) is None
        again, cached = cal.calibrate(est, PLAN, tmp_path, said.append, pool, None)
    assert cached
    for source, threshold in _thresholds(alone).items():
        np.testing.assert_array_equal(_thresholds(again)[source], threshold)
    # another method is another calibration
    with ThreadPoolExecutor(1) as pool:
        other = cal.start_calibration_runs(PLAN, "gd", None, tmp_path, pool)
        assert other is not None
        for f in other:
            f.cancel()
