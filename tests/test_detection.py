"""Detection, calibration and detection metrics against hand-built signals whose alarms and
events are known exactly."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mirrorfdi.decisions import calibrate_thresholds, detect, fdi_statistics, trailing_minimum
from mirrorfdi.metrics import detection_metrics, fault_windows, markdown_table

DT = 0.01
T = np.round(np.arange(0, 20 + DT / 2, DT), 10)


@settings(max_examples=50, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(1, 40), st.integers(1, 3)), elements=st.floats(-5, 5)),
    st.integers(1, 12),
)
def test_trailing_minimum_is_the_minimum_over_the_last_n_samples(x, n):
    expected = np.array([x[max(0, k - n + 1) : k + 1].min(axis=0) for k in range(len(x))])
    np.testing.assert_array_equal(trailing_minimum(x, n), expected)


def _pulse(a, b, height=1.0):
    return np.where((T >= a) & (T <= b), height, 0.0)


def test_an_alarm_rises_after_the_dwell_and_clears_after_the_clearing_time():
    s = _pulse(5.0, 9.0)[:, None]
    det = detect(T, s, 0.5, dwell=0.5, clear_after=1.0, channels=("c",))
    on = T[det.alarm[:, 0]]
    # raised once the samples have been above for 0.5 s (5.00 .. 5.50), cleared once they
    # have been below for 1 s (9.01 .. 10.01)
    assert on[0] == pytest.approx(5.5) and on[-1] == pytest.approx(10.0)
    (event,) = det.events
    assert event.detected_at == pytest.approx(5.5) and event.cleared_at == pytest.approx(10.01)
    assert event.size == 1.0


def test_a_short_excursion_and_a_short_dip_change_nothing():
    s = _pulse(2.0, 2.3) + _pulse(6.0, 12.0) - _pulse(8.0, 8.4)
    det = detect(T, s[:, None], 0.5, dwell=0.5, clear_after=0.5, channels=("c",))
    assert [(e.detected_at, e.cleared_at) for e in det.events] == [
        pytest.approx((6.5, 12.0 + 0.5 + DT))
    ]


def test_alarms_are_armed_only_after_arm_after_and_open_events_stay_open():
    s = _pulse(0.0, 20.0)[:, None]
    det = detect(T, s, 0.5, dwell=0.2, arm_after=3.0, channels=("c",))
    (event,) = det.events
    assert event.detected_at == pytest.approx(3.2) and event.cleared_at is None
    assert det.first_alarm_s() == pytest.approx(3.2)


def test_event_size_is_the_median_for_actuators_and_the_peak_for_sensors():
    eta_hat = np.where((T >= 4) & (T <= 10), 0.5 + 0.01 * np.sin(T), 1.0)[:, None]
    fs_hat = (_pulse(4, 10) * 0.02 * np.sin(2 * T))[:, None]
    stat = fdi_statistics(eta_hat, fs_hat)
    np.testing.assert_array_equal(stat[:, 0], np.abs(1 - eta_hat[:, 0]))
    np.testing.assert_array_equal(stat[:, 1], np.abs(fs_hat[:, 0]))
    det = detect(
        T,
        stat,
        [0.1, 0.005],
        dwell=0.1,
        clear_after=2.0,
        channels=("w", "s"),
        kinds=("actuator", "sensor"),
        estimate=np.concatenate([eta_hat, fs_hat], axis=1),
    )
    by = {e.channel: e for e in det.events}
    k0 = np.searchsorted(T, by["w"].detected_at)
    k1 = np.searchsorted(T, by["w"].cleared_at)
    above = stat[k0:k1, 0] > 0.1
    assert by["w"].size == pytest.approx(np.median(eta_hat[k0:k1, 0][above]))
    assert abs(by["s"].size) == pytest.approx(np.abs(fs_hat[:, 0]).max(), rel=1e-3)
    assert det.isolated(np.searchsorted(T, 7.0)) == ("w", "s")


def test_event_size_leaves_out_the_clearing_tail():
    """A 0.5 s dip to 0.9 with 1 s to clear: 1.01 s of the alarm is back at 1 (in the band),
    the median over the whole alarm would be 1; over the samples above the threshold, 0.9."""
    eta_hat = 1.0 - _pulse(5.0, 5.5, 0.1)[:, None]
    det = detect(T, np.abs(1 - eta_hat), 0.05, dwell=0.1, clear_after=1.0, channels=("w",),
                 kinds=("actuator",), estimate=eta_hat)  # fmt: skip
    (event,) = det.events
    k0, k1 = np.searchsorted(T, [event.detected_at, event.cleared_at])
    assert np.median(eta_hat[k0:k1, 0]) == 1.0
    assert event.size == pytest.approx(0.9)


def test_calibration_is_a_quantile_of_the_dwell_filtered_peaks():
    rng = np.random.default_rng(0)
    runs = np.abs(rng.normal(size=(200, len(T), 2))) * [1.0, 3.0]
    cal = calibrate_thresholds(T, runs, dwell=0.05, false_alarm_rate=0.05, margin=1.0)
    n = 6  # samples in 0.05 s, inclusive
    peaks = np.array([trailing_minimum(r, n).max(axis=0) for r in runs])
    np.testing.assert_allclose(cal.peaks, peaks)
    # at most 5 % of the calibration runs would have raised an alarm with these thresholds
    alarms = [
        detect(T, r, cal.threshold, dwell=0.05, channels=("a", "b")).alarm.any(axis=0) for r in runs
    ]
    assert (np.mean(alarms, axis=0) <= 0.05).all()
    assert cal.resolvable and cal.to_json(("a", "b"))["n_runs"] == 200


def test_with_few_runs_the_threshold_is_the_largest_peak_times_the_margin_or_the_floor():
    runs = np.stack([_pulse(1, 1.5, h)[:, None] for h in (0.2, 0.4, 0.3)])
    cal = calibrate_thresholds(T, runs, dwell=0.1, false_alarm_rate=0.01, margin=1.5)
    assert not cal.resolvable
    assert cal.threshold[0] == pytest.approx(0.6)
    floored = calibrate_thresholds(T, runs, dwell=0.1, margin=1.5, floor=1.0)
    assert floored.threshold[0] == 1.0
    # a transient before arm_after is not calibrated on
    early = calibrate_thresholds(T, runs, dwell=0.1, margin=1.5, arm_after=2.0)
    assert early.threshold[0] == 0.0


def test_bad_inputs_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="NaN"):
        detect(T, np.full((len(T), 1), np.nan), 1.0, dwell=0.1, channels=("c",))
    with pytest.raises(ValueError, match="dwell must be >= 0"):
        detect(T, np.zeros((len(T), 1)), 1.0, dwell=-1.0, channels=("c",))
    with pytest.raises(Exception, match="channel names"):
        detect(T, np.zeros((len(T), 2)), 1.0, dwell=0.1, channels=("c",))
    with pytest.raises(ValueError, match="false_alarm_rate"):
        calibrate_thresholds(T, np.zeros((2, len(T), 1)), dwell=0.1, false_alarm_rate=0.0)
    with pytest.raises(ValueError, match="arm_after"):
        calibrate_thresholds(T, np.zeros((2, len(T), 1)), dwell=0.1, arm_after=100.0)


def test_detection_metrics_of_a_known_alarm_pattern():
    active = np.stack([_pulse(5, 10) > 0, _pulse(12, 15) > 0, np.zeros(len(T), bool)], axis=1)
    stat = np.stack([_pulse(5.5, 10.5), np.zeros(len(T)), _pulse(1, 2)], axis=1)
    det = detect(T, stat, 0.5, dwell=0.3, channels=("a", "b", "c"))
    m = detection_metrics(
        T, alarm=det.alarm, active=active, channels=det.channels, events=det.events, grace=1.0
    )
    a, b, c = (m["channels"][k] for k in "abc")
    assert fault_windows(T, active[:, 0]) == [(5.0, 10.0)]
    assert a["detected"] == 1 and a["delays_s"] == [pytest.approx(0.8)] and a["false_alarms"] == 0
    assert b["missed"] == 1 and b["max_delay_s"] is None
    assert c["false_alarms"] == 1 and c["false_alarm_times_s"] == [pytest.approx(1.3)]
    assert (m["faults"], m["detected"], m["missed"], m["false_alarms"]) == (2, 1, 1, 1)
    # healthy time of each channel: outside its windows [a, b + grace] (2001 samples in all)
    assert a["healthy_time_s"] == pytest.approx((2001 - 601) * DT)  # [5, 11] out
    assert b["healthy_time_s"] == pytest.approx((2001 - 401) * DT)  # [12, 16] out
    assert c["healthy_time_s"] == pytest.approx(2001 * DT)
    hours = (1400 + 1600 + 2001) * DT / 3600
    assert m["false_alarms_per_healthy_hour"] == pytest.approx(1 / hours)
    # a was in alarm over 5.8 .. 10.8 (one dwell-sample after 10.5): 4.2 s of its 5 s fault
    k = active[:, 0]
    assert m["confusion"]["a"]["a"] == pytest.approx(det.alarm[k, 0].mean())
    assert m["confusion"]["a"]["a"] == pytest.approx(421 / 501)
    assert m["confusion"]["b"]["a"] == 0.0
    assert m["confusion"]["healthy"]["c"] > 0


def test_markdown_table():
    table = markdown_table(["x", "y"], [["a", 0.123456], ["b", None]])
    assert table.splitlines() == ["| x | y |", "| --- | --- |", "| a | 0.123 |", "| b | – |"]
    with pytest.raises(ValueError):
        markdown_table(["x"], [[1, 2]])
