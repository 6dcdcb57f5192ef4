"""Offline telemetry mode against co-simulation, the effectiveness window, the metrics and
the Lyapunov monitor."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorfdi import ShapeError
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.decisions import effectiveness, excitation
from mirrorfdi.metrics import estimation_metrics, worst_interval
from mirrorfdi.observers import (
    fit_envelope,
    from_trajectory,
    lyapunov_monitor,
    observe_telemetry,
)
from mirrorfdi.simulation import simulate

SYSTEM = sc.Spacecraft()


@pytest.fixture(scope="module")
def recorded():
    """Four seconds of scenario B shifted to the faulty part (from 18 s), co-simulated with
    the case-study MD observer at 4 RK4 sub-steps per sample."""
    observer = sc.observer(SYSTEM, "md", substeps=4)
    reference = sc.SinusoidalReference()
    traj = simulate(
        SYSTEM,
        sc.AttitudePD(SYSTEM),
        sc.scenario("B"),
        reference.state(18.0),
        dt=1e-3,
        n_steps=4000,
        t0=18.0,
        observer=observer,
    ).raise_if_diverged()
    return observer, traj


def test_offline_mode_gives_the_co_simulated_estimates(recorded):
    observer, traj = recorded
    co = from_trajectory(SYSTEM, observer, traj)
    off = observe_telemetry(SYSTEM, observer, traj.t, traj.y, traj.u_cmd)
    # the same RK4 steps on the same held (u_k, y_k): equal up to XLA's reassociation
    for name in ("x_hat", "fa_hat", "fs_hat", "r"):
        np.testing.assert_allclose(getattr(off, name), getattr(co, name), rtol=0, atol=1e-14)
    assert not np.asarray(off.missing).any()
    # two telemetry sub-steps of an observer taking two RK4 steps each are the same four
    # RK4 steps (the observer's field does not depend on t)
    halved = sc.observer(SYSTEM, "md", substeps=2)
    off2 = observe_telemetry(SYSTEM, halved, traj.t, traj.y, traj.u_cmd, substeps=2)
    np.testing.assert_allclose(off2.fs_hat, co.fs_hat, rtol=0, atol=1e-14)


def test_missing_rows_are_held_and_flagged(recorded):
    observer, traj = recorded
    y, u = np.array(traj.y), np.array(traj.u_cmd)
    gaps = [100, 101, 102, 2500, 3999]
    y_gappy, u_gappy = y.copy(), u.copy()
    y_gappy[gaps[:3], 2] = np.nan  # a dropped attitude channel
    u_gappy[gaps[3:], :] = np.nan  # lost command telemetry
    run = observe_telemetry(SYSTEM, observer, traj.t, y_gappy, u_gappy)
    np.testing.assert_array_equal(np.flatnonzero(run.missing), gaps)
    # what it did is exactly running on the rows with the last complete one repeated
    for k in gaps:
        y[k], u[k] = y[k - 1 if k - 1 not in gaps else gaps[0] - 1], u[k - 1]
    y[101] = y[102] = y[99]
    held = observe_telemetry(SYSTEM, observer, traj.t, y, u)
    np.testing.assert_array_equal(run.x_hat, held.x_hat)
    assert np.isfinite(np.asarray(run.fs_hat)).all()


def test_the_warm_up_counts_from_the_first_sample_even_on_epoch_time(recorded):
    """Telemetry stamped in Unix seconds: the weights are held for the warm-up after its
    first sample, then adapt, and the run is not mistaken for a divergence (the warm-up's
    end, 1.7e9 s, is a time, not an estimate)."""
    observer, traj = recorded
    warmup = sc.OBSERVER_DEFAULTS["warmup"]
    assert observer.warmup == warmup
    t = np.asarray(traj.t) - 18.0 + 1.7e9
    run = observe_telemetry(SYSTEM, observer, t, traj.y, traj.u_cmd).raise_if_diverged()
    wa = np.asarray(run.state.wa)
    held = t < t[0] + warmup + 5e-4  # weights at these samples come only from held steps
    assert not wa[held].any() and np.abs(wa[~held]).max() > 0


def test_bad_telemetry_is_rejected_with_the_reason(recorded):
    observer, traj = recorded
    t, y, u = np.array(traj.t), np.array(traj.y), np.array(traj.u_cmd)
    jittered = t.copy()
    jittered[1234] += 2e-4
    with pytest.raises(ValueError, match=r"fixed sample rate.*t\[1234\] - t\[1233\]"):
        observe_telemetry(SYSTEM, observer, jittered, y, u)
    dropped = np.delete(np.arange(t.size), 500)
    with pytest.raises(ValueError, match="fixed sample rate"):
        observe_telemetry(SYSTEM, observer, t[dropped], y[dropped], u[dropped])
    y_first = y.copy()
    y_first[0, 0] = np.nan
    with pytest.raises(ValueError, match="first telemetry row"):
        observe_telemetry(SYSTEM, observer, t, y_first, u)
    with pytest.raises(ShapeError, match=r"telemetry u must have shape \(4001, 4\)"):
        observe_telemetry(SYSTEM, observer, t, y, u[:, :3])
    with pytest.raises(ValueError, match="substeps"):
        observe_telemetry(SYSTEM, observer, t, y, u, substeps=0)


@settings(max_examples=30, deadline=None)
@given(
    eta=st.lists(st.floats(0.05, 1.0), min_size=2, max_size=2),
    window=st.floats(0.5, 3.0),
    smooth=st.sampled_from([0.0, 0.2]),
)
def test_effectiveness_recovers_a_constant_loss_exactly(eta, window, smooth):
    t = np.arange(0.0, 8.0, 0.01)
    u = np.stack([np.sin(1.3 * t) + 0.2, np.cos(0.7 * t)], axis=1)
    fa = (np.asarray(eta) - 1.0) * u
    est = effectiveness(t, u, fa, window=window, smooth=smooth)
    # from the first sample with input energy on, the ratio is exact (rounding only)
    np.testing.assert_allclose(est[1:], np.broadcast_to(eta, est[1:].shape), atol=1e-12)


def test_effectiveness_window_is_causal_and_holds_over_zero_input():
    t = np.arange(0.0, 10.0, 0.01)
    u = np.where(((t > 4) & (t < 6))[:, None], 0.0, np.sin(t)[:, None] + 1.5)
    eta = np.where(t < 5, 0.4, 0.8)[:, None]
    est = effectiveness(t, u, (eta - 1) * u, window=1.0)
    before = t < 4
    np.testing.assert_allclose(est[before], 0.4, atol=1e-12)
    # no input over [4, 6]: the window empties, and the last value (0.4) is held
    silent = (t > 5.01) & (t < 6)
    np.testing.assert_allclose(est[silent], 0.4, atol=1e-12)
    np.testing.assert_allclose(est[t > 7.01], 0.8, atol=1e-12)
    # changing the future does not change the past
    later = (eta - 1) * u
    later[t > 8] *= 3
    np.testing.assert_array_equal(effectiveness(t, u, later, window=1.0)[t <= 8], est[t <= 8])
    # nor does a much larger input later (the energy floor is relative to the energy so far)
    louder = np.where((t > 8)[:, None], 1e4 * u, u)
    np.testing.assert_array_equal(
        effectiveness(t, louder, (eta - 1) * louder, window=1.0)[t <= 8], est[t <= 8]
    )
    smoothed = effectiveness(t, u, (eta - 1) * u, window=1.0, smooth=0.2)
    np.testing.assert_array_equal(
        effectiveness(t, u, later, window=1.0, smooth=0.2)[t <= 8], smoothed[t <= 8]
    )
    with pytest.raises(ValueError, match="at least one sample"):
        effectiveness(t, u, u, window=1e-3)
    for bad in (-0.1, 2.0, np.nan):
        with pytest.raises(ValueError, match=r"smooth must lie in \[0, window = 1\] s"):
            effectiveness(t, u, u, window=1.0, smooth=bad)


def test_excitation_is_the_rms_of_the_averaged_input_over_the_window():
    # brute force: the trailing 0.05 s mean of u, then its RMS over the trailing 0.3 s
    rng = np.random.default_rng(4)
    t = np.arange(200) * 0.01
    u = rng.normal(size=(200, 2)) + np.array([0.0, 3.0])
    got = excitation(t, u, window=0.3, smooth=0.05)
    mean = np.array([u[max(k - 4, 0) : k + 1].mean(axis=0) for k in range(200)])
    rms = np.array(
        [np.sqrt(np.mean(mean[max(k - 29, 0) : k + 1] ** 2, axis=0)) for k in range(200)]
    )
    np.testing.assert_allclose(got, rms, rtol=1e-12)
    # a constant input is its own excitation
    ones = np.ones((200, 1))
    np.testing.assert_allclose(excitation(t, 2 * ones, window=0.3, smooth=0.05), 2.0, rtol=1e-12)
    with pytest.raises(ValueError, match="smooth must lie"):
        excitation(t, u, window=0.3, smooth=0.5)


def test_effectiveness_holds_its_last_value_where_the_input_is_below_min_excitation():
    # A channel that is barely used for a while, whose estimate carries a small leak of
    # another fault there: the ungated ratio reads the leak as a large change of
    # effectiveness, the gated one holds the value from before, and both are the plain ratio
    # wherever the input's RMS (`excitation`) is at least the gate.
    t = np.arange(0.0, 20.0, 0.01)
    level = np.where((t > 8) & (t < 12), 1e-3, 2e-2)  # N m: 1 mN m on [8, 12] s
    u = (level * (1.0 + 0.5 * np.sin(2.0 * t)))[:, None]
    eta = np.where(t < 14, 1.0, 0.6)[:, None]
    leak = np.where((t > 8) & (t < 12), -1e-4, 0.0)[:, None]  # 0.1 mN m on the quiet span
    fa_hat = (eta - 1.0) * u + leak
    settings = {"window": 2.0, "smooth": 0.2}
    plain = effectiveness(t, u, fa_hat, **settings)
    gated = effectiveness(t, u, fa_hat, **settings, min_excitation=5e-3)
    rms = excitation(t, u, **settings)[:, 0]
    used = rms >= 5e-3
    np.testing.assert_array_equal(gated[used], plain[used])
    # brute force: below the gate, the value at the last sample at or above it
    last = np.maximum.accumulate(np.where(used, np.arange(t.size), -1))
    np.testing.assert_array_equal(gated[~used, 0], plain[last[~used], 0])
    quiet = (t > 11) & (t < 12)
    assert np.abs(plain[quiet, 0] - 1.0).min() > 0.05  # the leak alone: about 0.08
    # held from the last sample at the gate, whose window had just begun to take in the
    # quiet span (measured: 0.996)
    assert np.abs(gated[quiet, 0] - 1.0).max() < 0.01
    # the loss at 14 s, at full input, is found exactly once the window and the 0.2 s mean
    # have left the healthy part
    np.testing.assert_allclose(gated[t > 16.21, 0], 0.6, atol=1e-12)
    # a gate above every RMS never uses the ratio: eta_hat stays 1
    np.testing.assert_array_equal(
        effectiveness(t, u, fa_hat, **settings, min_excitation=1.0), np.ones_like(u)
    )
    for bad in (-1e-3, np.nan):
        with pytest.raises(ValueError, match="min_excitation must be >= 0"):
            effectiveness(t, u, fa_hat, **settings, min_excitation=bad)


def test_smoothing_removes_the_pull_of_input_noise_towards_full_effectiveness():
    """An estimator that follows only the slow part s of a noisy input u = s + n gives
    fa_hat = (eta - 1) s. Over a window the plain ratio then tends to
    1 + (eta - 1) P / (P + sigma^2), with P the window's mean of s^2 (n white, independent
    of s); a 0.2 s trailing mean (20 samples) divides the noise power by 20 and leaves s
    nearly as it is."""
    t = np.arange(0.0, 60.0, 0.01)
    slow = 0.01 * (1.5 + np.sin(0.5 * t))[:, None]  # N m
    sigma, eta, n = 5e-3, 0.5, 400  # N m, -, samples in the 4 s window
    noise = sigma * np.random.default_rng(0).standard_normal(slow.shape)
    u, fa_hat = slow + noise, (eta - 1.0) * slow
    cumulative = np.concatenate([[0.0], np.cumsum(slow[:, 0] ** 2)])
    first = np.maximum(np.arange(1, len(t) + 1) - n, 0)
    power = (cumulative[1:] - cumulative[first]) / (np.arange(1, len(t) + 1) - first)
    expected_plain = 1.0 + (eta - 1.0) * power / (power + sigma**2)  # median 0.542
    late = t >= 4.0
    plain = effectiveness(t, u, fa_hat, window=4.0)[late, 0]
    smoothed = effectiveness(t, u, fa_hat, window=4.0, smooth=0.2)[late, 0]
    # 0.01: over 40 noise seeds the medians stayed within 0.0042 (plain against its
    # expectation) and 0.0067 (smoothed against eta), the bias without smoothing above 0.039
    assert abs(np.median(plain - expected_plain[late])) < 0.01
    assert abs(np.median(smoothed) - eta) < 0.01
    assert np.median(plain) - eta > 0.03


def test_metrics_against_hand_computed_values():
    t = np.arange(5) * 0.5
    fa = np.array([[0, 0, 1, 1, 0]], float).T
    fa_hat = np.array([[0.1, -0.2, 0.5, 1.0, 0.3]]).T
    active = fa != 0
    x, x_hat = np.zeros((5, 1)), np.array([[1.0, -1.0, 1.0, -1.0, 1.0]]).T
    m = estimation_metrics(
        t,
        fa=fa,
        fa_hat=fa_hat,
        fa_active=active,
        fs=np.zeros((5, 1)),
        fs_hat=np.zeros((5, 1)),
        fs_active=np.zeros((5, 1), bool),
        x=x,
        x_hat=x_hat,
        actuator_names=["w"],
        sensor_names=["s"],
        state_names=["q"],
        eta=1 + fa,
        eta_hat=1 + fa_hat,
        eta_band=0.1,
    )
    w = m["actuators"]["w"]
    assert w["rmse_fault"] == pytest.approx(np.sqrt((0.25 + 0) / 2))
    assert w["rmse_healthy"] == pytest.approx(np.sqrt((0.01 + 0.04 + 0.09) / 3))
    assert w["peak_healthy_leakage"] == pytest.approx(0.3)
    assert w["fault_time_s"] == pytest.approx(1.0)
    assert w["eta_mean_abs_error_fault"] == pytest.approx(0.25)
    assert w["eta_time_to_band_0.1_s"] == pytest.approx(0.5)
    assert m["sensors"]["s"]["rmse_fault"] is None
    assert m["states"]["q"]["rmse"] == pytest.approx(1.0)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.0, 1e3), min_size=2, max_size=60),
    st.integers(1, 70),
    st.sampled_from([0.01, 0.1, 0.5]),
)
def test_worst_interval_is_the_best_of_every_window_on_the_grid(e2, n, dt):
    # t_k = k dt as the simulator writes it (products, rounding included); a window of n
    # steps holds n samples, t_a <= t_k < t_a + n dt, fewer where it runs past the end
    e2 = np.asarray(e2)
    t = np.arange(e2.size) * dt
    start, share, inside = worst_interval(t, e2, n * dt)
    sums = [e2[k : k + n].sum() for k in range(e2.size)]
    best = int(np.argmax(sums))
    total = e2.sum()
    # differences of a cumulative sum: off by up to N eps of the total, and the best window
    # holds at least 1 / N of it, so N^2 eps relative (8e-13 at N = 60)
    assert share == pytest.approx(sums[best] / total if total > 0 else 0.0, rel=1e-10)
    assert 0.0 <= share <= 1.0 + 1e-12
    # the start found and the samples returned hold that share (ties may pick another start)
    k = int(round(start / dt))
    assert np.array_equal(np.flatnonzero(inside), np.arange(k, min(k + n, e2.size)))
    assert e2[inside].sum() == pytest.approx(sums[best], rel=1e-10, abs=1e-300)


def test_worst_interval_finds_a_transient_and_refuses_bad_input():
    t = np.arange(6001) * 0.01
    e2 = np.full(t.shape, 1e-6)
    e2[(t >= 20.0) & (t < 20.5)] = 1e-3  # 50 samples carry 50e-3 of 50e-3 + 5951e-6
    start, share, _ = worst_interval(t, e2, 1.0)
    assert 19.5 - 1e-9 <= start <= 20.0 + 1e-9
    assert share == pytest.approx((50e-3 + 50e-6) / (50e-3 + 5951e-6))
    with pytest.raises(ValueError, match="width must be positive"):
        worst_interval(t, e2, 0.0)
    with pytest.raises(ValueError, match="non-negative"):
        worst_interval(t, -e2, 1.0)
    with pytest.raises(ShapeError, match="same shape"):
        worst_interval(t, e2[:-1], 1.0)
    with pytest.raises(ValueError, match="increasing"):
        worst_interval(t[::-1], e2, 1.0)


def test_envelope_of_an_exponential_is_the_exponential():
    t = np.linspace(0, 5, 501)
    a, c, envelope = fit_envelope(t, 3.0 * np.exp(-1.7 * t) + 0.0)
    # the grid holds rates within 6 % of each other; the best one is the nearest below
    assert 1.7 / 1.06 <= a <= 1.7 * 1.0001
    assert c / a < 0.02 * 3.0
    v = 3.0 * np.exp(-1.7 * t) + 0.2 * np.sin(5 * t) ** 2
    a, c, envelope = fit_envelope(t, v)
    assert (envelope >= v - 1e-15).all()


def test_lyapunov_monitor_matches_its_definition_for_gradient_descent():
    observer = sc.observer(SYSTEM, "gd", substeps=1)
    traj = sc.run_scenario("A", horizon=3.0, observer=observer, save_every=10).trajectory
    run = from_trajectory(SYSTEM, observer, traj)
    mon = lyapunov_monitor(SYSTEM, observer, run, x=traj.x, fa=traj.fa, fs=traj.fs)
    e = np.asarray(run.x_hat - traj.x)
    state = 0.5 * np.einsum("ni,ij,nj->n", e, observer.metric, e)
    # Euclidean map: D(w* || w) = ||w* - w||^2 / 2, weighted by 1 / gamma per channel
    wa, ws = np.asarray(run.state.wa), np.asarray(run.state.ws)
    act = (0.5 * ((mon.wa_star[None] - wa) ** 2).sum(1) / np.asarray(observer.gamma_a)).sum(1)
    sen = (0.5 * ((mon.ws_star[None] - ws) ** 2).sum(1) / np.asarray(observer.gamma_s)).sum(1)
    np.testing.assert_allclose(mon.V, state + act + sen, rtol=1e-12, atol=1e-300)
    # the hindsight weights are the least-squares fit on the features the observer saw
    phi = np.concatenate([np.asarray(run.u) / sc.INPUT_SCALE, np.ones((len(e), 1))], axis=1)
    np.testing.assert_allclose(
        mon.wa_star, np.linalg.lstsq(phi, np.asarray(traj.fa), rcond=None)[0], atol=1e-12
    )
    assert (mon.envelope >= mon.V - 1e-18).all()
    assert jnp.shape(mon.V) == (traj.t.size,)
