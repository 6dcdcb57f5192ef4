"""The adaptive observer, co-simulated in the closed loop through the simulator's slot."""

import jax.numpy as jnp
import numpy as np

from mirrorfdi.adaptation import ElasticNet
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.observers import AdaptiveObserver, Constant, InputAndBias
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
    import jax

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
