"""The stages every diagnosis shares (`mirrorfdi.diagnosis._stages`) and the run-plan runner
(`run_plan`, `load_runs`), on small synthetic data: no observer runs here."""

import dataclasses
import json
import threading
from concurrent.futures import ThreadPoolExecutor

import matplotlib.pyplot as plt
import numpy as np
import pytest

from mirrorfdi import ConfigurationError
from mirrorfdi.diagnosis import (
    DecisionSettings,
    decide,
    fault_activity,
    fault_free_peaks,
    load_runs,
    observation_threads,
    peaks_of,
    run_plan,
    thresholds_of,
    write_diagnosis,
)

SETTINGS = DecisionSettings(
    eta_window_s=4.0,
    eta_smooth_s=0.2,
    dwell_s=0.25,
    clear_after_s=1.0,
    arm_after_s=2.0,
    grace_s=1.0,
    false_alarm_rate_per_run=0.1,
    margin=1.2,
    actuator_floor=0.05,
    sensor_floor=np.array([0.002]),
    min_excitation=np.array([1e-3]),
)
NAMES, KINDS = ("pump", "level"), ("actuator", "sensor")


def _record(seed: int, t0: float = 3.0, n: int = 200, step: float = 0.05):
    """A record that starts at ``t0`` (not 0: arming counts from the first sample), with a
    large spike before the alarms are armed, which no peak may see."""
    rng = np.random.default_rng(seed)
    t = t0 + step * np.arange(n)
    stat = np.abs(rng.normal(size=(n, 2))) * np.array([0.01, 0.001])
    stat[5:15] = 10.0  # before t0 + arm_after_s = t0 + 2 s
    return t, stat


@pytest.mark.parametrize("seed", range(5))
def test_peak_is_the_least_threshold_the_record_does_not_cross(seed):
    """What a peak means, checked through `decide`: a threshold just above each channel's
    peak raises no alarm on that record, one just below it raises one."""
    t, stat = _record(seed)
    peak = peaks_of(t, stat, SETTINGS)
    assert peak.shape == (2,) and (peak < 1.0).all()  # the spike before arming is not seen
    quiet = decide(t, stat, peak * (1 + 1e-9), SETTINGS, NAMES, KINDS)
    assert not quiet.alarm.any() and not quiet.events
    loud = decide(t, stat, peak * (1 - 1e-6), SETTINGS, NAMES, KINDS)
    assert loud.alarm.any(axis=0).all()
    assert {e.channel for e in loud.events} == set(NAMES)


def test_thresholds_are_the_margin_times_the_quantile_above_the_floors():
    """20 records at a 10 % false-alarm rate: the quantile (method 'higher') is the 19th
    smallest peak, index ceil(19 * 0.9) = 18; the sensor channel's peaks are all below its
    floor, which therefore holds."""
    rng = np.random.default_rng(0)
    peaks = np.column_stack([rng.uniform(0.1, 0.2, 20), rng.uniform(0.0, 1e-3, 20)])
    cal = thresholds_of(peaks, SETTINGS, SETTINGS.floor(1, None))
    assert cal.threshold[0] == pytest.approx(1.2 * np.sort(peaks[:, 0])[18], rel=1e-15)
    assert cal.threshold[1] == 0.002
    assert cal.dwell == SETTINGS.dwell_s and cal.arm_after == SETTINGS.arm_after_s


def test_fault_free_peaks_observes_every_record_once():
    records = [_record(seed) for seed in range(3)]
    seen, said = [], []

    def observe(t, stat):
        seen.append(float(t[0]))
        return {"statistic": stat}

    def statistics(record, r):
        return {"channels": r["statistic"], "first": r["statistic"][:, :1]}

    peaks = fault_free_peaks(iter(records), observe, statistics, SETTINGS, said.append, 3)
    assert seen == [3.0, 3.0, 3.0] and len(said) == 3 and said[-1].endswith("3 of 3")
    expected = np.stack([peaks_of(t, s, SETTINGS) for t, s in records])
    np.testing.assert_array_equal(peaks["channels"], expected)
    np.testing.assert_array_equal(peaks["first"], expected[:, :1])
    with pytest.raises(ValueError, match="no fault-free record"):
        fault_free_peaks([], observe, statistics, SETTINGS)


def test_fault_free_peaks_in_threads_are_those_in_order():
    """Records made by functions and observed by a pool of threads: the same peaks, in the
    order of the records however the threads finished (the first observation waits until
    the last has been made, so they cannot finish in order), and a failing record raises."""
    made = threading.Event()

    def maker(seed):
        def make():
            if seed == 3:
                made.set()
            return _record(seed, t0=float(seed))

        return make

    def observe(t, stat):
        if t[0] == 0.0:
            assert made.wait(5.0)
        return {"statistic": stat}

    def statistics(record, r):
        return {"channels": r["statistic"]}

    with ThreadPoolExecutor(4) as pool:
        peaks = fault_free_peaks(
            [maker(s) for s in range(4)], observe, statistics, SETTINGS, pool=pool
        )
    expected = np.stack([peaks_of(*_record(s, t0=float(s)), SETTINGS) for s in range(4)])
    np.testing.assert_array_equal(peaks["channels"], expected)

    def failing(t, stat):
        raise FloatingPointError(f"record from {t[0]:g} s")

    with ThreadPoolExecutor(2) as pool, pytest.raises(FloatingPointError, match="from 1 s"):
        fault_free_peaks([maker(1), maker(2)], failing, statistics, SETTINGS, pool=pool)
    assert observation_threads() >= 1


def test_fault_activity_and_the_files_of_a_diagnosis(tmp_path):
    n = 4
    truth = {
        "eta": np.array([[1.0], [0.5], [1.0], [1.0]]),
        "fa": np.array([[0.0], [0.0], [0.1], [0.0]]),
        "fs": np.array([[0.0], [0.0], [0.0], [0.02]]),
    }
    active = fault_activity(truth, (n, 2))
    np.testing.assert_array_equal(active, [[0, 0], [1, 0], [1, 0], [0, 1]])
    assert not fault_activity(None, (n, 2)).any() and fault_activity(None, (n, 2)).shape == (n, 2)

    fig = plt.figure()
    result = {"isolated": ["pump"], "events": [], "thresholds": {"pump": 0.1}}
    write_diagnosis(tmp_path / "d", result, {"t": np.arange(n)}, {"estimates.png": fig}, "# r\n")
    out = tmp_path / "d"
    assert json.loads((out / "diagnosis.json").read_text()) == result
    assert (out / "report.md").read_text() == "# r\n"
    assert (out / "estimates.png").stat().st_size > 0
    with np.load(out / "estimates.npz") as saved:
        np.testing.assert_array_equal(saved["t"], np.arange(n))
    assert not plt.fignum_exists(fig.number)


@dataclasses.dataclass(frozen=True)
class Spec:
    name: str
    size: int

    @property
    def label(self) -> str:
        return f"{self.name}-{self.size}"


def square_run(spec: Spec) -> dict:
    """A run of the plan: picklable, so that spawned worker processes can run it."""
    if spec.size < 0:
        raise ArithmeticError(f"no run of size {spec.size}")
    x = np.arange(spec.size, dtype=float)
    return {"x": x, "x2": x**2, "unsaved": np.zeros(1)}


SAVED = {"a.npz": ("x",), "b.npz": ("x2",)}


def test_run_plan_keeps_the_plan_order_and_its_files_whatever_the_processes(tmp_path):
    specs = [Spec("r", k) for k in (5, 1, 8, 3)]
    done = []
    serial = run_plan(
        specs, square_run, tmp_path / "one", saved=SAVED, progress=lambda *a: done.append(a)
    )
    assert list(serial) == specs and [d[0] for d in done] == [1, 2, 3, 4]
    parallel = run_plan(specs, square_run, tmp_path / "two", saved=SAVED, jobs=2)
    assert list(parallel) == specs
    back = load_runs(tmp_path / "two", specs, tuple(SAVED))
    for spec in specs:
        np.testing.assert_array_equal(parallel[spec]["x2"], np.arange(spec.size) ** 2.0)
        np.testing.assert_array_equal(serial[spec]["x"], parallel[spec]["x"])
        assert set(back[spec]) == {"x", "x2"}  # what `saved` names, nothing else
        np.testing.assert_array_equal(back[spec]["x2"], parallel[spec]["x2"])


def test_run_plan_names_a_failed_run_and_keeps_the_others(tmp_path):
    specs = [Spec("r", 2), Spec("bad", -1), Spec("r", 3)]
    with pytest.raises(ArithmeticError, match="no run of size -1") as err:
        run_plan(specs, square_run, tmp_path, saved=SAVED)
    assert any("bad--1" in note for note in err.value.__notes__)
    assert (tmp_path / "runs" / "r-2" / "a.npz").is_file()
    with pytest.raises(ConfigurationError, match="r-2"):
        run_plan([Spec("r", 2), Spec("r", 2)], square_run, tmp_path, saved=SAVED)
    with pytest.raises(FileNotFoundError, match="r-9"):
        load_runs(tmp_path, [Spec("r", 9)], tuple(SAVED))
