"""Where a campaign's chunks run: the same stored rows from this process, from local worker
processes and from Ray tasks; a failing run stops the campaign, naming it, after the chunks
that finished are stored; and the rates, intervals and operating curve computed from what
the runs stored."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from helpers import ToyChunk
from mirrorfdi.campaign import (
    CampaignFailed,
    CampaignStore,
    LocalExecutor,
    RunFailed,
    detection_rates,
    executor,
    run_chunks,
)
from mirrorfdi.decisions import window_peaks
from mirrorfdi.metrics import operating_curve, proportion_interval, rate_interval

IDS = list(range(11))


@pytest.fixture(scope="module")
def ray_executor():
    """One local Ray instance of 2 CPUs for the module (it takes seconds to start)."""
    import ray

    import helpers

    pool = executor("ray", workers=2)
    # Ray's workers do not see tests/ on their path: ship the toy task by value
    ray.cloudpickle.register_pickle_by_value(helpers)
    yield pool
    pool.close()


def _stored(folder, pool, task=None):
    store = CampaignStore(folder, {"seed": 3})
    ran = run_chunks(store, "fault", IDS, 3, task or ToyChunk(), pool)
    return ran, store


@pytest.mark.early
def test_local_processes_and_ray_store_the_rows_of_this_process(tmp_path, ray_executor):
    _, here = _stored(tmp_path / "here", LocalExecutor(1))
    spawned = LocalExecutor(2)
    try:
        ran, there = _stored(tmp_path / "local2", spawned, ToyChunk(pause=0.05))
    finally:
        spawned.close()
    assert ran == 4
    ran_ray, on_ray = _stored(tmp_path / "ray", ray_executor, ToyChunk(pause=0.05))
    assert ran_ray == 4
    assert here.rows("fault") == there.rows("fault") == on_ray.rows("fault")
    assert [r["run"] for r in here.rows("fault")] == IDS


@pytest.mark.parametrize("where", ["here", "local2", "ray"])
def test_a_failing_run_fails_the_campaign_naming_it_after_finished_chunks_are_stored(
    tmp_path, where, request
):
    pool = {"here": lambda: LocalExecutor(1), "local2": lambda: LocalExecutor(2)}.get(
        where, lambda: request.getfixturevalue("ray_executor")
    )()
    store = CampaignStore(tmp_path, {"seed": 3})
    try:
        with pytest.raises(CampaignFailed, match="fault run 7 failed: ValueError: no such wheel"):
            run_chunks(store, "fault", IDS, 3, ToyChunk(fail=7), pool)
    finally:
        if where == "local2":
            pool.close()
    kept = sorted({r["run"] for r in store.rows("fault")})
    # chunk 2 (runs 6..8) failed; no chunk starts after a failure, so with 2 in flight at
    # most one more finishes beside it: chunk 0 and 1 always, chunk 3 maybe
    assert kept[:6] == [0, 1, 2, 3, 4, 5] and 6 not in kept and 7 not in kept
    assert kept in ([0, 1, 2, 3, 4, 5], [0, 1, 2, 3, 4, 5, 9, 10])
    # the failure travels with its fields, whatever process it came from
    with pytest.raises(CampaignFailed) as info:
        run_chunks(store, "fault", IDS, 3, ToyChunk(fail=7), LocalExecutor(1))
    assert isinstance(info.value.__cause__, RunFailed) and info.value.__cause__.run == 7


def test_an_unknown_executor_and_a_lone_address_are_refused():
    with pytest.raises(ValueError, match="unknown executor 'dask': expected local or ray"):
        executor("dask")
    with pytest.raises(ValueError, match="--address joins a Ray cluster: it needs --executor ray"):
        executor("local", address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        LocalExecutor(0)


def _held_brute_force(t, s, armed_from, n):
    """m(t_k) = min of s over the n samples up to k, by a loop (samples before the run
    count as the first one, those before arming as 0)."""
    held = np.zeros_like(s)
    for k in range(len(t)):
        lo = max(0, k - n + 1)
        window = np.where(t[lo : k + 1, None] >= armed_from, s[lo : k + 1], 0.0)
        held[k] = window.min(axis=0)
    return held


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    dwell=st.sampled_from([0.0, 0.03, 0.1]),
    grace=st.sampled_from([0.0, 0.05]),
)
def test_window_peaks_predict_detection_at_every_threshold(seed, dwell, grace):
    # every window whose peak exceeds tau holds a sample where the statistic stayed above
    # tau for the dwell, and no other does; the same outside the windows for false alarms
    rng = np.random.default_rng(seed)
    t = np.arange(200) * 0.01
    s = np.abs(rng.normal(size=(200, 2))).cumsum(axis=0) % 1.7
    active = np.zeros((200, 2), dtype=bool)
    active[40:70, 0] = active[120:125, 0] = active[150:, 1] = True
    got = window_peaks(t, s, active, dwell=dwell, arm_after=0.3, grace=grace)
    n = int(round(dwell / 0.01)) + 1
    held = _held_brute_force(t, s, 0.3, n)
    for tau in rng.uniform(0.0, 1.7, size=5):
        for j in range(2):
            inside = np.zeros(200, dtype=bool)
            hits = []
            for a, b in ((0.4, 0.69), (1.2, 1.24)) if j == 0 else ((1.5, 1.99),):
                w = (t >= a - 1e-12) & (t <= b + grace + 1e-12)
                inside |= w
                hits.append(bool((held[w, j] > tau).any()))
            assert [p > tau for p in got[j]["window_peaks"]] == hits
            rest = (t >= 0.3) & ~inside
            assert (got[j]["healthy_peak"] > tau) == bool((held[rest, j] > tau).any())
            assert got[j]["healthy_s"] == pytest.approx(rest.sum() * 0.01)


def test_operating_curve_counts_windows_and_healthy_channel_hours():
    # two runs, two channels; thresholds (1, 10) scaled by 0.5, 1 and 2
    windows = [[[0.8, 3.0], []], [[], [25.0]]]
    healthy = np.array([[0.4, 6.0], [np.nan, 30.0]])
    seconds = np.array([[1800.0, 3600.0], [0.0, 1800.0]])
    c = operating_curve(windows, healthy, seconds, np.array([1.0, 10.0]), np.array([0.5, 1, 2]))
    assert c["windows"] == 3 and c["healthy_hours"] == pytest.approx(2.0)
    # scale 0.5 (0.5, 5): windows 0.8, 3, 25 detected; healthy 6, 30 above -> 2 per 2 h
    # scale 1 (1, 10): 3 and 25; only 30 above; scale 2 (2, 20): 3 and 25; 30 above
    np.testing.assert_allclose(c["detection_rate"], [1.0, 2 / 3, 2 / 3])
    np.testing.assert_allclose(c["false_alarms_per_hour"], [1.0, 0.5, 0.5])


@pytest.mark.parametrize("k, n", [(0, 10), (3, 48), (10, 10), (17, 1000)])
def test_clopper_pearson_bounds_have_their_defining_tail_probabilities(k, n):
    lo, hi = proportion_interval(k, n)
    # P(X >= k | lo) = 2.5 % and P(X <= k | hi) = 2.5 % (the bound is 0 or 1 at k = 0, n)
    assert lo == 0.0 if k == 0 else stats.binom.sf(k - 1, n, lo) == pytest.approx(0.025)
    assert hi == 1.0 if k == n else stats.binom.cdf(k, n, hi) == pytest.approx(0.025)


@pytest.mark.parametrize("k, hours", [(0, 2.0), (3, 10.0), (40, 0.5)])
def test_garwood_bounds_have_their_defining_tail_probabilities(k, hours):
    lo, hi = rate_interval(k, hours)
    assert lo == 0.0 if k == 0 else stats.poisson.sf(k - 1, lo * hours) == pytest.approx(0.025)
    assert stats.poisson.cdf(k, hi * hours) == pytest.approx(0.025)


def test_detection_rates_at_the_calibrated_thresholds_count_the_rows():
    names = ["a", "b"]
    rows = [
        {"method": "md", "false_alarms": 1, "faults": 3, "missed": 1,
         "window_peaks a": [2.0, 0.5], "window_peaks b": [3.0], "healthy_peak a": 1.5,
         "healthy_peak b": 0.1, "healthy_s a": 1800.0, "healthy_s b": 1800.0},
        {"method": "md", "false_alarms": 0, "faults": 0, "missed": 0, "diverged": False,
         "window_peaks a": [], "window_peaks b": [], "healthy_peak a": 0.2,
         "healthy_peak b": 0.3, "healthy_s a": 3600.0, "healthy_s b": 3600.0},
        {"method": "md", "diverged": True, "false_alarms": 9, "faults": 9, "missed": 9},
    ]  # fmt: skip
    r = detection_rates(rows, names, {"md": np.array([1.0, 1.0])})["md"]
    assert r["runs"] == 2
    assert r["runs_with_false_alarm"]["k"] == 1 and r["runs_with_false_alarm"]["n"] == 2
    assert r["false_alarms_per_hour"]["rate"] == pytest.approx(1 / 3.0)
    assert r["missed_detection"]["rate"] == pytest.approx(1 / 3)
    at = r["operating_curve"]["scale"].index(1.0)
    assert r["operating_curve"]["detection_rate"][at] == pytest.approx(2 / 3)
    assert r["operating_curve"]["false_alarms_per_hour"][at] == pytest.approx(1 / 3.0)
    assert math.isclose(r["runs_with_false_alarm"]["interval"][0], proportion_interval(1, 2)[0])
