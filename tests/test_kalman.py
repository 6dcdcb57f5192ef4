"""Augmented-state EKF and UKF: on a linear model both are the linear Kalman filter, the
unscented transform is exact through a linear map, and the case study's filters keep their
start error out of the sensor estimates."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import LinearSystem, OutputFeedback
from mirrorfdi.observers import AugmentedEKF, AugmentedUKF, sigma_points
from mirrorfdi.simulation import Noise, simulate
from mirrorfdi.systems import FaultScenario, step

A = np.array([[0.0, 1.0], [-2.0, -0.5]])
B = np.array([[0.0], [1.0]])
C = np.eye(2)
E = np.array([[1.0], [0.0]])
DT = 0.01


def _kalman_reference(y, u, x0, p0, q, r):
    """The textbook linear KF on z = (x, fs), written out: the RK4 step of the linear plant
    with u held is x+ = Phi x + Gamma u (Taylor polynomial of degree 4), fs a random walk."""
    ha = DT * A
    eye = np.eye(2)
    phi = eye + ha + ha @ ha / 2 + ha @ ha @ ha / 6 + ha @ ha @ ha @ ha / 24
    gamma = DT * (eye + ha / 2 + ha @ ha / 6 + ha @ ha @ ha / 24) @ B
    f = np.block([[phi, np.zeros((2, 1))], [np.zeros((1, 2)), np.eye(1)]])
    g = np.vstack([gamma, np.zeros((1, 1))])
    h = np.hstack([C, E])
    z, p = np.concatenate([x0, [0.0]]), np.diag(p0)
    means, covs = [], []
    for yk, uk in zip(y, u):
        means.append(z.copy())
        covs.append(p.copy())
        s = h @ p @ h.T + np.diag(r)
        k = p @ h.T @ np.linalg.inv(s)
        z = z + k @ (yk - h @ z)
        p = (np.eye(3) - k @ h) @ p
        z = f @ z + g @ uk
        p = f @ p @ f.T + np.diag(q) * DT
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("filt", [AugmentedEKF, AugmentedUKF])
def test_filters_are_the_kalman_filter_on_a_linear_model(filt):
    # no actuator-fault channel, so the augmented model (x, fs) is linear
    system = LinearSystem(A, B, C, E, actuator_fault_inputs=())
    scenario = FaultScenario.build(0, 1, sensor={0: step(0.3, 1.0)})
    r = np.array([1e-4, 4e-4])
    noise = Noise(measurement_std=jnp.sqrt(r), process_std=jnp.zeros(2))
    x0, p0, q = np.array([0.5, 0.0]), np.array([0.1, 0.1, 1.0]), np.array([1e-4, 1e-4, 1e-2])
    observer = filt(x_hat0=np.zeros(2), P0=p0, q=q, R=r)
    traj = simulate(
        system,
        OutputFeedback(np.array([[1.0, 0.5]])),
        scenario,
        x0,
        dt=DT,
        n_steps=500,
        noise=noise,
        key=jax.random.key(0),
        observer=observer,
    )
    means, covs = _kalman_reference(
        np.asarray(traj.y), np.asarray(traj.u_cmd), np.zeros(2), p0, q, r
    )
    # same algebra in another order (Joseph form, Cholesky solves): rounding only
    np.testing.assert_allclose(np.asarray(traj.observer.z), means, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(traj.observer.P), covs, rtol=0, atol=1e-12)
    # and it estimates the sensor bias: within 3 posterior std at the end
    fs_hat, var = means[-1, 2], covs[-1, 2, 2]
    assert abs(fs_hat - 0.3) < 3 * np.sqrt(var) + 1e-3


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), alpha=st.sampled_from([0.3, 1.0]), n=st.integers(1, 6))
def test_unscented_transform_is_exact_through_a_linear_map(seed, alpha, n):
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=n)
    root = rng.normal(size=(n, n))
    cov = root @ root.T + 0.1 * np.eye(n)
    a, b = rng.normal(size=(3, n)), rng.normal(size=3)
    points, wm, wc = sigma_points(jnp.asarray(mean), jnp.asarray(cov), alpha=alpha)
    assert points.shape == (2 * n + 1, n)
    np.testing.assert_allclose(float(wm.sum()), 1.0, atol=1e-12)
    # the points themselves carry the mean and covariance
    np.testing.assert_allclose(wm @ points, mean, atol=1e-10)
    d = np.asarray(points) - mean
    np.testing.assert_allclose((np.asarray(wc)[:, None] * d).T @ d, cov, rtol=1e-9, atol=1e-10)
    mapped = np.asarray(points) @ a.T + b
    m = np.asarray(wm) @ mapped
    np.testing.assert_allclose(m, a @ mean + b, rtol=1e-9, atol=1e-10)
    dm = mapped - m
    np.testing.assert_allclose(
        (np.asarray(wc)[:, None] * dm).T @ dm, a @ cov @ a.T, rtol=1e-9, atol=1e-10
    )


def test_case_study_filters_put_the_start_error_in_the_attitude_not_the_sensors():
    """Fault-free, noise-free, filter 5 mrad off in each angle with exact rates. A constant
    attitude offset and a constant sensor bias give the same outputs, so the filter divides
    the start error between them in proportion to their initial variances and keeps the
    split: with P0 of fs as large as the attitude's (1e-4 rad^2), half of it, 2.5 mrad,
    stays in the sensor estimates; the case study's P0 (sensors start healthy, 1e-8 rad^2)
    puts it in the attitude, which the filter then corrects."""
    from mirrorfdi.casestudies import spacecraft as sc
    from mirrorfdi.casestudies.spacecraft._reproduce import KALMAN
    from mirrorfdi.observers import from_trajectory

    system = sc.Spacecraft()

    def run(p0):
        ukf = AugmentedUKF(
            x_hat0=sc.observer_initial_state(system),
            P0=jnp.asarray(p0),
            q=jnp.asarray(KALMAN["q"]),
            R=jnp.asarray(KALMAN["R"]),
        )
        traj = sc.run_scenario("nominal", horizon=3.0, observer=ukf, save_every=10).trajectory
        est = from_trajectory(system, ukf, traj)
        late = np.asarray(traj.t) >= 2.0
        return (
            np.abs(np.asarray(est.fs_hat)[late]).max(),
            np.abs(np.asarray(est.x_hat - traj.x)[late, :3]).max(),
        )

    fs_peak, attitude_error = run(KALMAN["P0"])
    # the split predicts 1e-8 / (1e-4 + 1e-8) of 5 mrad, 0.5 microrad, in both (measured
    # 0.63 microrad in each angle over 2-3 s)
    assert fs_peak < 2e-6 and attitude_error < 2e-6
    even = np.asarray(KALMAN["P0"], dtype=float).copy()
    even[10:13] = 1e-4
    fs_peak, attitude_error = run(even)
    # half of 5 mrad: measured 2.44 / 2.50 / 2.50 mrad in roll / pitch / yaw (the attitude
    # enters the dynamics only through the kinematics, so the split barely moves)
    assert 2.3e-3 < fs_peak < 2.6e-3 and 2.3e-3 < attitude_error < 2.6e-3


def test_the_ekf_traces_its_model_once_per_step(monkeypatch):
    # each Jacobian brings its function's value along: the measurement and the transition
    # are traced once each, not once for the Jacobian and again for the value
    system = LinearSystem(A, B, C, E, actuator_fault_inputs=())
    calls = {"output": 0, "dynamics": 0}
    for name in calls:
        original = getattr(type(system), name)

        def counted(self, *args, _name=name, _original=original, **kwargs):
            calls[_name] += 1
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(type(system), name, counted)
    ekf = AugmentedEKF(x_hat0=np.zeros(2), P0=np.ones(3), q=np.full(3, 1e-4), R=np.full(2, 1e-4))
    state = ekf.init(system, 0.0)
    y, u = jnp.array([0.1, -0.2]), jnp.array([0.3])
    stepped = jax.jit(lambda s: ekf.step(system, s, 0.0, y, u, DT))(state)
    assert calls == {"output": 1, "dynamics": 1}
    # and the step is the one the value and the Jacobian give separately
    z, p = state.z, state.P
    h = jax.jacfwd(lambda z_: ekf._measure(system, z_))(z)
    s = h @ p @ h.T + np.diag(ekf.R)
    k = p @ h.T @ np.linalg.inv(s)
    z_upd = z + k @ (y - ekf._measure(system, z))
    f = jax.jacfwd(lambda z_: ekf._transition(system, z_, u, DT))(z_upd)
    # a dense inverse against Cholesky solves: rounding only
    np.testing.assert_allclose(stepped.z, ekf._transition(system, z_upd, u, DT), atol=1e-14)
    i_kh = np.eye(3) - k @ h
    p_upd = i_kh @ p @ i_kh.T + k @ np.diag(ekf.R) @ k.T
    np.testing.assert_allclose(stepped.P, f @ p_upd @ f.T + np.diag(ekf.q) * DT, atol=1e-13)
