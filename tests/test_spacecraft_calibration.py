"""The file-matched calibration of `mirrorfdi diagnose`: runs simulated ahead of their
observation calibrate exactly as runs simulated where they are observed, and a cached
calibration is found again without simulating anything."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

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


def test_the_runs_step_as_long_as_the_record_and_the_control_period_allow():
    for every, control_every, steps in [
        (10, 10, 10),  # 100 Hz telemetry, 100 Hz control: 10 ms steps
        (10, 1, 1),  # a loop at the simulator's 1 kHz
        (10, 20, 10),  # 50 Hz control, 100 Hz telemetry
        (50, 50, 10),  # 20 Hz: never longer than MAX_STEP_S = 10 ms
        (50, 25, 5),  # the longest whole divisor of 25 steps within 10 ms
        (4, 6, 2),
        (7, 7, 7),
    ]:
        plan = cal.dataclasses.replace(PLAN, every=every, control_every=control_every)
        assert plan.step_in_dt == steps, (every, control_every)
        assert plan.step_s == pytest.approx(steps * sc.DT)
        assert plan.to_json()["step_s"] == plan.step_s
    assert "(integrated in steps of 0.01 s)" in PLAN.describe()


@pytest.mark.parametrize("wheel_speed_max", [None, 300 * 2 * np.pi / 60])
def test_a_run_in_long_steps_is_the_run_in_the_simulators_steps(wheel_speed_max, monkeypatch):
    """Without noise, the run integrated in 10 ms steps against the same plant, manoeuvre and
    start integrated at the simulator's 1 ms (`run_scenario` called with `DT`): between two
    control updates the plant integrates a held command, so only RK4's error differs. Over
    these 7 s it was 8e-15 rad and 5e-14 N m without wheel momentum, and 6.6e-14 rad,
    3.2e-13 N m and 4.4e-12 rad/s with the wheels at up to 300 rpm (over 60 s at 300 rad/s,
    1.8e-10 rad: the constant `MAX_STEP_S` says more); the limits are 15 times the larger."""
    plan = cal.dataclasses.replace(
        PLAN, attitude_noise=0.0, rate_noise=0.0, wheel_speed_max=wheel_speed_max, runs=1
    )
    assert plan.step_in_dt == 10
    (t, y, u, speeds), _ = cal.calibration_run(plan, 0)
    calls = []
    run_scenario = sc.run_scenario

    def at_one_ms(name, **kw):
        calls.append(kw["dt"])
        kw.update(dt=sc.DT, save_every=plan.every)
        return run_scenario(name, **kw)

    monkeypatch.setattr(sc, "run_scenario", at_one_ms)
    (t1, y1, u1, speeds1), _ = cal.calibration_run(plan, 0)
    assert calls == [plan.step_s]  # what the run asks for; the reference took 1 ms
    np.testing.assert_allclose(t1, t, rtol=0, atol=1e-12)
    assert np.abs(y1 - y).max() < 1e-12
    assert np.abs(u1 - u).max() < 5e-12
    assert np.abs(y).max() > 1e-3  # a run that moves
    if wheel_speed_max is not None:
        assert np.abs(speeds1 - speeds).max() < 7e-11


@pytest.mark.parametrize("workers", [1, 2])
def test_the_first_run_is_traced_alone(workers, monkeypatch):
    """The runs after the first start once it has finished (two threads that call a new
    program at once would each trace it), and then in parallel; with one worker they still
    all run, in order."""
    import threading
    import time

    events, lock = [], threading.Lock()

    def timed(plan, i):
        with lock:
            events.append(("start", i))
        time.sleep(0.2)
        with lock:
            events.append(("end", i))
        return ("record", i), {}

    monkeypatch.setattr(cal, "calibration_run", timed)
    plan = cal.dataclasses.replace(PLAN, runs=4)
    with ThreadPoolExecutor(workers) as pool:
        futures = cal.start_calibration_runs(plan, "md", None, None, pool)
        results = [f.result() for f in futures]
    assert [r[0] for r in results] == [("record", i) for i in range(4)]
    assert events[:2] == [("start", 0), ("end", 0)]
    assert sorted(i for kind, i in events if kind == "start") == [0, 1, 2, 3]
    if workers == 2:  # runs 1 and 2 overlap: the wait is for the first run only
        assert [kind for kind, _ in events[2:4]] == ["start", "start"]


def test_a_first_run_that_fails_fails_every_run(monkeypatch):
    """The runs waiting for the first one raise its error, not hang or pass it over."""

    def failing(plan, i):
        if i == 0:
            raise RuntimeError("the plant diverged")
        return ("record", i), {}

    monkeypatch.setattr(cal, "calibration_run", failing)
    with ThreadPoolExecutor(2) as pool:
        futures = cal.start_calibration_runs(
            cal.dataclasses.replace(PLAN, runs=3), "md", None, None, pool
        )
        for future in futures:
            with pytest.raises(RuntimeError, match="the plant diverged"):
                future.result(timeout=30)
