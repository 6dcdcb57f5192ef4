"""The adaptive observer, co-simulated in the closed loop through the simulator's slot."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mirrorfdi import ConfigurationError, ShapeError
from mirrorfdi.adaptation import ElasticNet
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.observers import AdaptiveObserver, Constant, InputAndBias, Rescaled
from mirrorfdi.simulation import simulate

GAIN = np.block([[5 * np.eye(3), np.eye(3)], [np.zeros((3, 3)), 5 * np.eye(3)]])


def _observer(x_hat0, gamma_s=1.0, actuator_map=None):
    return AdaptiveObserver(
        gain=GAIN,
        actuator_features=InputAndBias(4),
        sensor_features=Constant(),
        gamma_a=50 * jnp.ones(4),
        gamma_s=gamma_s * jnp.ones(3),
        x_hat0=x_hat0,
        actuator_map=actuator_map,
    )


def test_exact_model_without_faults_tracks_within_half_a_sample():
    system = sc.Spacecraft()
    x0 = sc.initial_state(system)
    for mm in (None, ElasticNet(alpha=0.1, beta=1.0, eps=1e-4, xi=np.ones(4))):
        traj = simulate(
            system,
            sc.AttitudePD(system),
            sc.scenario("nominal"),
            x0,
            dt=1e-3,
            n_steps=10000,
            observer=_observer(x0, actuator_map=mm),
            save_every=10,
        )
        # Same model and start, but the observer holds y_k over the step (the sampled-data
        # convention), so it lags the plant by about half a sample: |x_hat - x| ~ |x'| dt / 2.
        xdot = jax.vmap(lambda x, u: system.dynamics(x, u, jnp.zeros(4)))(traj.x, traj.u_cmd)
        bound = 1.5 * np.abs(np.asarray(xdot)).max(0) * 1e-3 / 2 + 1e-12
        err = np.abs(np.asarray(traj.observer.x_hat - traj.x)).max(0)
        assert (err <= bound).all(), (err, bound)
        # the tiny residual this leaves moves no weight beyond 1e-4
        assert np.abs(np.asarray(traj.observer.wa)).max() < 1e-4
        assert np.abs(np.asarray(traj.observer.ws)).max() < 1e-4


def _nominal_run_from_the_offset_start(gamma_s, n_steps):
    """The nominal closed loop with the observer started as the case study says."""
    system = sc.Spacecraft()
    return simulate(
        system,
        sc.AttitudePD(system),
        sc.scenario("nominal"),
        sc.initial_state(system),
        dt=1e-3,
        n_steps=n_steps,
        save_every=100,
        observer=_observer(sc.observer_initial_state(system), gamma_s=gamma_s),
    )


def test_state_error_decays_without_sensor_adaptation():
    traj = _nominal_run_from_the_offset_start(gamma_s=0.0, n_steps=10000)
    err = np.abs(np.asarray(traj.observer.x_hat - traj.x))
    np.testing.assert_allclose(err[0, :3], 0.005, rtol=1e-12)
    # with L = 5 on attitude the 5 mrad offset decays like exp(-5 t), down to the half-sample
    # lag of the sampled-data observer (|x'| dt / 2 <= 2e-5 here, see the test above)
    assert err[-1].max() < 3e-5


def test_a_yaw_offset_is_absorbed_as_a_yaw_sensor_bias():
    # The isolability analysis says a yaw-sensor bias is exactly a yaw offset (decoupled
    # variant): with sensor adaptation on, part of the initial yaw error stays in the state.
    traj = _nominal_run_from_the_offset_start(gamma_s=1.0, n_steps=30000)
    err = np.asarray(traj.observer.x_hat - traj.x)[-1]
    ws = np.asarray(traj.observer.ws)[-1, 0]
    assert abs(err[2]) > 1e-4  # yaw error persists
    # and the yaw "bias" estimate explains it: h(x_hat) + fs_hat = y means fs_hat = -err
    np.testing.assert_allclose(ws[2], -err[2], rtol=1e-2)


def test_designed_rate_bounds_the_state_error_without_faults():
    # Zero faults, adaptation off (the exact features represent zero with zero weights):
    # the error dynamics contract in the metric M at the LMI's rate, so
    # ||e(t)||_M <= exp(-lambda t) ||e(0)||_M, up to the half-sample lag of the sampled-data
    # observer (~|x'| dt / 2 <= 2e-5, see the first test).
    design = sc.observer_design()
    system = sc.Spacecraft()
    observer = sc.observer(system, "md", gamma_a=0.0, gamma_s=0.0, substeps=1)
    traj = sc.run_scenario("nominal", horizon=2.0, observer=observer, save_every=10).trajectory
    e = np.asarray(traj.observer.x_hat - traj.x)
    norm = np.sqrt(np.einsum("ni,ij,nj->n", e, design.metric, e))
    t = np.asarray(traj.t)
    bound = np.exp(-design.rate * t) * norm[0] * (1 + 1e-9) + 5e-5
    assert (norm <= bound).all()
    # and the bound is not loose: the error does decay by the designed factor over 1 s
    assert norm[t == 1.0][0] < 2 * np.exp(-design.rate) * norm[0]
    assert np.abs(np.asarray(traj.observer.wa)).max() == 0.0


def test_warmup_keeps_the_initial_error_out_of_the_fault_estimates():
    """Fault-free, observer 5 mrad off in each angle. A constant attitude offset of the
    estimate and a constant sensor bias give nearly the same outputs, so weights adapting
    from the first sample take most of the offset as a sensor fault and keep the state
    estimate off with it (measured: 4.9 mrad in both after 5 s). With the case study's
    warm-up (1 s = 5 time constants of the design) the state converges first and the
    weights can only learn what is left when they start, exp(-5) of 5 mrad = 34 urad
    (measured 35 urad at 1 s): measured fs_hat peak 1.5e-5 rad and attitude error 1.7e-5 rad
    at 5 s, and both are held below that leftover."""
    from mirrorfdi.observers import from_trajectory

    system = sc.Spacecraft()
    out = {}
    for warmup in (0.0, sc.OBSERVER_DEFAULTS["warmup"]):
        observer = sc.observer(system, "md", warmup=warmup)
        traj = sc.run_scenario("nominal", horizon=6.0, observer=observer, save_every=10)
        traj = traj.trajectory
        run = from_trajectory(system, observer, traj)
        t = np.asarray(traj.t)
        error = np.abs(np.asarray(traj.observer.x_hat - traj.x)[t == 5.0, :3]).max()
        out[warmup] = (np.abs(np.asarray(run.fs_hat)).max(), error)
    (fs_peak, error), (fs_peak_warm, error_warm) = out.values()
    assert sc.OBSERVER_DEFAULTS["warmup"] == 5.0 / sc.OBSERVER_RATE
    assert fs_peak > 2e-3 and error > 2e-3
    leftover = 5e-3 * np.exp(-5.0)
    assert fs_peak_warm < leftover and error_warm < leftover


def test_warmup_must_be_a_time_of_at_least_zero():
    for bad in (-1.0, float("nan"), [1.0, 2.0]):
        with pytest.raises(ValueError, match="warmup"):
            sc.observer(sc.Spacecraft(), "md", warmup=bad)


def _scenario_a_first_15s(system, x0, observer, *, save_every):
    """Scenario A's closed loop co-simulated with ``observer`` for 15 s (wheel 3 faulty
    from 10 s), at 1 kHz."""
    return simulate(
        system,
        sc.AttitudePD(system),
        sc.scenario("A"),
        x0,
        dt=1e-3,
        n_steps=15000,
        observer=observer,
        save_every=save_every,
    )


def test_rescaling_every_feature_by_k_is_gradient_descent_k_squared_faster():
    """Features k phi span what phi spans, with weights w / k; the raw gradient law moves
    them at gamma k phi z, i.e. w at gamma k^2 phi z. So Rescaled(phi, k 1) with gamma
    equals phi with k^2 gamma, estimate for estimate (to rounding: the two integrate the
    same ODE in different coordinates)."""
    system = sc.Spacecraft()
    x0 = sc.initial_state(system)
    k = 1.7
    runs = []
    for features, gamma in (
        (Rescaled(InputAndBias(4, 0.01), np.full(5, k)), 3.0),
        (InputAndBias(4, 0.01), 3.0 * k**2),
    ):
        observer = AdaptiveObserver(
            gain=GAIN,
            actuator_features=features,
            sensor_features=Constant(),
            gamma_a=gamma * jnp.ones(4),
            gamma_s=jnp.ones(3),
            x_hat0=x0,
        )
        traj = _scenario_a_first_15s(system, x0, observer, save_every=100)
        u = traj.u_cmd
        phi = jax.vmap(features)(traj.observer.x_hat, u)
        runs.append(
            (
                np.einsum("nf,nfa->na", np.asarray(phi), np.asarray(traj.observer.wa)),
                np.asarray(traj.observer.x_hat),
            )
        )
    (fa1, x1), (fa2, x2) = runs
    assert np.abs(fa1).max() > 1e-3  # wheel 3 is faulty from 10 s: the weights moved
    np.testing.assert_allclose(fa1, fa2, rtol=0, atol=1e-12 * np.abs(fa2).max())
    np.testing.assert_allclose(x1, x2, rtol=0, atol=1e-12)


def test_rescaled_refuses_a_scale_of_the_wrong_size_or_sign():
    with pytest.raises(ConfigurationError, match=r"shape \(5,\)"):
        Rescaled(InputAndBias(4), np.ones(4))
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ConfigurationError, match="positive"):
            Rescaled(InputAndBias(4), np.r_[np.ones(4), bad])


def test_case_study_bias_feature_sets_the_constant_of_both_feature_maps():
    system = sc.Spacecraft()
    x, u = sc.initial_state(system), jnp.asarray([1e-3, -2e-3, 3e-3, 4e-3])
    for features in sc.FEATURES:
        plain = sc.observer(system, "md", features, bias_feature=1.0).actuator_features(x, u)
        scaled = sc.observer(system, "md", features, bias_feature=2.5).actuator_features(x, u)
        np.testing.assert_array_equal(scaled, plain.at[-1].multiply(2.5))
        assert plain[-1] == 1.0


def test_case_study_torque_feature_scales_the_passed_through_torques_only():
    """Both feature maps start with u / u_s (u_s = 0.01 N m); ``torque_feature`` multiplies
    those four and nothing else, so the constant keeps ``bias_feature``."""
    system = sc.Spacecraft()
    x, u = sc.initial_state(system), jnp.asarray([1e-3, -2e-3, 3e-3, 4e-3])
    for features in sc.FEATURES:
        plain = sc.observer(system, "md", features).actuator_features(x, u)
        scaled = sc.observer(system, "md", features, torque_feature=3.0).actuator_features(x, u)
        np.testing.assert_allclose(plain[:4], u / sc.INPUT_SCALE, rtol=1e-12)
        np.testing.assert_allclose(scaled[:4], 3.0 * u / sc.INPUT_SCALE, rtol=1e-12)
        np.testing.assert_array_equal(scaled[4:], plain[4:])
        assert scaled[-1] == sc.OBSERVER_DEFAULTS["bias_feature"]


def test_masked_weights_stay_zero_in_the_closed_loop_and_an_all_ones_mask_changes_nothing():
    """Scenario A with wheel 3 faulty from 10 s: with the case study's own-torque mask every
    masked weight of W_a is exactly zero after 15 s of adaptation while the kept ones move;
    a mask of ones is the unmasked law (to rounding: 1 * v is v, but XLA fuses the two
    programs differently and the last bits differ, 1 ulp after 1 s)."""
    system = sc.Spacecraft()
    x0 = sc.initial_state(system)
    masked = sc.observer(system, "md", "fixed")
    mask = np.asarray(masked.actuator_mask)
    np.testing.assert_array_equal(mask, np.vstack([np.eye(4), np.ones((1, 4))]))
    runs = {}
    for name, observer in (
        ("masked", masked),
        ("ones", sc.observer(system, "md", "fixed", own_torque_only=False)),
        ("none", sc.observer(system, "md", "fixed", own_torque_only=False)),
    ):
        if name == "ones":
            observer = eqx.tree_at(
                lambda o: o.actuator_mask, observer, jnp.ones((5, 4)), is_leaf=lambda v: v is None
            )
        traj = _scenario_a_first_15s(system, x0, observer, save_every=500)
        runs[name] = np.asarray(observer.weights(traj.observer)[0])
    wa = runs["masked"]
    assert np.all(wa[:, mask == 0] == 0.0)
    assert np.abs(wa[-1][mask == 1]).max() > 1e-4  # wheel 3: 2.6e-4 on its bias feature
    scale = np.abs(runs["none"]).max()
    np.testing.assert_allclose(runs["ones"], runs["none"], rtol=0, atol=1e-12 * scale)


def test_masks_are_checked_against_the_features_and_the_prior():
    def build(mask, wa0=None):
        return AdaptiveObserver(
            gain=GAIN,
            actuator_features=InputAndBias(4),
            sensor_features=Constant(),
            gamma_a=jnp.ones(4),
            gamma_s=jnp.ones(3),
            x_hat0=jnp.zeros(6),
            actuator_mask=mask,
            wa0=wa0,
        )

    system = sc.Spacecraft()
    with pytest.raises(ValueError, match="0 and 1"):
        build(np.full((5, 4), 0.5))
    with pytest.raises(ShapeError, match=r"actuator_mask must have shape \(5, 4\)"):
        build(np.ones((4, 4))).init(system, 0.0)
    with pytest.raises(ConfigurationError, match="prior is nonzero"):
        build(np.vstack([np.eye(4), np.ones((1, 4))]), wa0=np.ones((5, 4))).init(system, 0.0)


def test_own_torque_mask_keeps_each_wheels_torque_and_every_learned_feature():
    observer = sc.observer(sc.Spacecraft(), "md", "learned")
    features = observer.actuator_features.features  # inside Rescaled (the bias feature)
    mask = np.asarray(observer.actuator_mask)
    n_pass = len(features.passthrough)
    assert [k - 6 for k in features.passthrough] == [0, 1, 2, 3]  # (x, u): u_1..u_4
    np.testing.assert_array_equal(mask[:n_pass], np.eye(4))
    assert mask.shape == (features.n_features, 4) and np.all(mask[n_pass:] == 1.0)


@pytest.fixture(scope="module")
def scenario_a():
    """Scenario A co-simulated with the case-study observer, MD and GD, and eta_hat over the
    default 4 s window."""
    from mirrorfdi.decisions import effectiveness
    from mirrorfdi.observers import from_trajectory

    system = sc.Spacecraft()
    out = {}
    for law in ("md", "gd"):
        observer = sc.observer(system, law)
        traj = sc.run_scenario("A", observer=observer, save_every=10).trajectory
        run = from_trajectory(system, observer, traj)
        eta_hat = effectiveness(run.t, run.u, run.fa_hat, window=4.0)
        out[law] = (np.asarray(traj.t), eta_hat, np.asarray(traj.eta))
    return out


def _between(t, a, b):
    return (t >= a) & (t <= b)


@pytest.mark.parametrize("law", ["md", "gd"])
def test_both_laws_identify_the_effectiveness_of_wheels_2_and_3(scenario_a, law):
    t, eta_hat, _ = scenario_a[law]
    both = _between(t, 25.0, 35.0)  # both faults on, 5 s after the second onset
    median = np.median(eta_hat[both], axis=0)
    # measured: MD 0.250 / 0.501, GD 0.280 / 0.495; GD's estimate carries the smear of the
    # wheels' null direction (0.03 on wheel 2), so 0.04: a sixth of wheel 2's loss of 0.75
    assert abs(median[1] - 0.25) < 0.04 and abs(median[2] - 0.5) < 0.04


def test_mirror_descent_keeps_the_estimate_in_band_and_off_healthy_wheels(scenario_a):
    t, md, eta = scenario_a["md"]
    # wheel 3 within 0.05 over 21-31 s (wheel 2's onset at 20 s disturbs it before), wheel 2
    # over 35-46 s (after wheel 3 recovers)
    assert np.abs(md[_between(t, 21.0, 31.0), 2] - 0.5).max() < 0.05
    assert np.abs(md[_between(t, 35.0, 46.0), 1] - 0.25).max() < 0.05
    # GD barely moves along the wheels' null direction and smears the faults over healthy
    # wheels; measured mean |eta_hat - eta| over [12, 55] s: MD 0.06, GD 0.23 (all wheels)
    _, gd, _ = scenario_a["gd"]
    window = _between(t, 12.0, 55.0)
    md_error = np.abs(md[window] - eta[window]).mean()
    gd_error = np.abs(gd[window] - eta[window]).mean()
    assert md_error < 0.5 * gd_error
    healthy = [0, 3]
    assert (
        np.abs(md[window][:, healthy] - 1).mean() < 0.05 < np.abs(gd[window][:, healthy] - 1).mean()
    )


@pytest.mark.early
def test_the_dual_form_follows_the_converged_flow_without_sub_steps():
    """The case study's MD observer (learned features, own-torque mask, elastic net with eps
    = 1e-8) on Scenario B with noise over 21.5 s, past the pitch sensor's 30 mrad step and
    wheel 2's loss at 20 s, where the primal law is stiff: integrated in the dual variables
    with one RK4 step per 1 ms sample it is closer to the primal law at 32 sub-steps (the
    converged flow: the two are one ODE) than the primal law at its default 8 (measured
    0.0009 against 0.012 mN m; before 20 s both are within 1e-9 N m of it); the dual state
    maps back to weights, the masked ones exactly zero."""
    from mirrorfdi.observers import from_trajectory

    system = sc.Spacecraft()
    runs = {}
    for label, substeps, dual in (
        ("reference", 32, False),
        ("primal", 8, False),
        ("dual", 1, True),
    ):
        obs = sc.observer(system, "md", "learned", substeps=substeps, dual=dual)
        traj = sc.run_scenario(
            "B", horizon=21.5, noise_std=1e-4, seed=1, observer=obs, save_every=10
        ).trajectory
        runs[label] = (obs, from_trajectory(system, obs, traj))
    ref = np.asarray(runs["reference"][1].fa_hat)
    error = {k: np.abs(np.asarray(r.fa_hat) - ref).max() for k, (_, r) in runs.items()}
    assert error["dual"] < error["primal"] / 4, error
    obs, run = runs["dual"]
    wa, ws = obs.weights(run.state)
    assert wa.shape == run.state.wa.shape and np.all(np.asarray(wa)[:, obs.actuator_mask == 0] == 0)
    # the same weights as the converged primal run's, to the integration error
    primal_wa = np.asarray(runs["reference"][1].state.wa)
    np.testing.assert_allclose(wa, primal_wa, rtol=0, atol=1e-3 * np.abs(primal_wa).max())


def test_eps_zero_needs_the_dual_form_and_there_holds_idle_channels_exactly_at_zero():
    """The elastic net with eps = 0 (the group soft-threshold): the primal law is refused
    with the reason, and the case study's dual observer, with its sensor leak, runs Scenario
    B with noise through its first 3 s (warm-up included; the first fault comes at 10 s)
    with every estimate finite and every column of both last layers exactly zero, the
    sparsity this map is for. (The leak was NaN on a zero column before: K(W) W was computed
    as the Hessian, unbounded there, times W.)"""
    system = sc.Spacecraft()
    with pytest.raises(ConfigurationError, match="eps = 0.*dual=True"):
        sc.observer(system, "md", "learned", eps=0.0, dual=False, substeps=8)
    obs = sc.observer(system, "md", "learned", eps=0.0)
    assert obs.dual and float(obs.sigma_s) > 0
    traj = sc.run_scenario(
        "B", horizon=3.0, noise_std=1e-4, seed=1, observer=obs, save_every=100
    ).trajectory
    assert all(np.isfinite(np.asarray(a)).all() for a in traj.observer.monitored)
    wa, ws = obs.weights(traj.observer)
    assert np.all(np.asarray(wa) == 0.0) and np.all(np.asarray(ws) == 0.0)
