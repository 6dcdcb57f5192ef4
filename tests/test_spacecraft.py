"""The spacecraft case study against physics and independently written formulas."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import numpy_spacecraft as reference_loop
import pytest
from scipy.spatial.transform import Rotation

from helpers import ZeroController
from mirrorfdi import ConfigurationError
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.simulation import simulate
from mirrorfdi.systems import FaultScenario, check_model_products, validate_system

INERTIA = np.diag([1.0, 1.0, 0.8])


def body_rates(theta, dtheta):
    """Textbook 3-2-1 body rates p, q, r from Euler angle rates."""
    phi, th = theta[0], theta[1]
    return np.array(
        [
            dtheta[0] - dtheta[2] * np.sin(th),
            dtheta[1] * np.cos(phi) + dtheta[2] * np.sin(phi) * np.cos(th),
            -dtheta[1] * np.sin(phi) + dtheta[2] * np.cos(phi) * np.cos(th),
        ]
    )


def euler_rates(theta, w):
    """Textbook inverse kinematics: Euler angle rates from body rates."""
    phi, th = theta[0], theta[1]
    p, q, r = w
    return np.array(
        [
            p + (q * np.sin(phi) + r * np.cos(phi)) * np.tan(th),
            q * np.cos(phi) - r * np.sin(phi),
            (q * np.sin(phi) + r * np.cos(phi)) / np.cos(th),
        ]
    )


def inertial_momentum(x, wheel_speeds=None, axes=None):
    theta, dtheta = x[:3], x[3:6]
    h = INERTIA @ body_rates(theta, dtheta)
    if wheel_speeds is not None:
        h = h + 0.01 * axes @ wheel_speeds
    return Rotation.from_euler("ZYX", theta[::-1]).as_matrix() @ h


def test_pyramid_geometry():
    a = np.asarray(sc.wheel_axes())
    np.testing.assert_allclose(np.linalg.norm(a, axis=0), 1.0, rtol=1e-15)
    np.testing.assert_allclose(np.degrees(np.arcsin(a[2])), 35.26438968, rtol=1e-9)
    np.testing.assert_allclose(np.degrees(np.arctan2(a[1], a[0])) % 360, [45, 135, 225, 315])
    # Isotropic torque authority at the default elevation: A A^T = (4/3) I.
    np.testing.assert_allclose(a @ a.T, 4 / 3 * np.eye(3), atol=1e-15)
    b = np.asarray(sc.wheel_axes(math.radians(20.0)))
    np.testing.assert_allclose(b[2], math.sin(math.radians(20.0)))
    # [1, -1, 1, -1] is the null direction: those wheel torques cancel on the body.
    np.testing.assert_allclose(a @ np.array([1.0, -1.0, 1.0, -1.0]), 0.0, atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_f_and_g_match_newton_euler_and_finite_differences(seed):
    rng = np.random.default_rng(seed)
    system = sc.Spacecraft()
    a = np.asarray(system.axes)
    theta = rng.uniform(-0.6, 0.6, 3)
    dtheta = rng.uniform(-0.5, 0.5, 3)
    u = rng.uniform(-0.14, 0.14, 4)
    x = np.concatenate([theta, dtheta])
    w = body_rates(theta, dtheta)
    w_dot = np.linalg.solve(INERTIA, a @ u - np.cross(w, INERTIA @ w))
    # theta'' = d/dt [W(theta) w] by a central difference along the motion (error O(h^2)).
    h = 1e-5
    ddtheta = (
        euler_rates(theta + h * dtheta, w + h * w_dot)
        - euler_rates(theta - h * dtheta, w - h * w_dot)
    ) / (2 * h)
    got = np.asarray(system.f(jnp.asarray(x)) + system.g(jnp.asarray(x)) @ u)
    np.testing.assert_allclose(got[:3], dtheta, rtol=1e-15)
    # h^2 * |third derivative| ~ 1e-10; rounding of the difference ~ 1e-16 / h = 1e-11.
    np.testing.assert_allclose(got[3:], ddtheta, atol=1e-8)
    # Column k of g: wheel k's torque, through I^-1 and the inverse kinematics.
    g_ne = np.vstack(
        [
            np.zeros((3, 4)),
            np.stack([euler_rates(theta, np.linalg.solve(INERTIA, a[:, k])) for k in range(4)], 1),
        ]
    )
    np.testing.assert_allclose(np.asarray(system.g(jnp.asarray(x))), g_ne, rtol=1e-12)


def test_torque_free_body_conserves_momentum_and_energy_at_fourth_order():
    system = sc.Spacecraft()
    theta0, w0 = np.array([0.1, -0.05, 0.2]), np.array([0.3, -0.2, 0.4])
    x0 = np.concatenate([theta0, euler_rates(theta0, w0)])
    drifts = {}
    for dt in (0.1, 0.05, 0.025, 1e-3):
        traj = simulate(
            system,
            ZeroController(4),
            FaultScenario.healthy(4, 3),
            x0,
            dt=dt,
            n_steps=round(20 / dt),
        )
        x = np.asarray(traj.x)
        assert np.abs(x[:, 1]).max() < 1.45  # the run stays clear of gimbal lock
        energy = np.array(
            [
                0.5 * body_rates(s[:3], s[3:]) @ INERTIA @ body_rates(s[:3], s[3:])
                for s in x[:: max(1, len(x) // 2000)]
            ]
        )
        momentum = np.stack([inertial_momentum(s) for s in x[:: max(1, len(x) // 2000)]])
        drifts[dt] = (
            np.abs(energy / energy[0] - 1).max(),
            np.abs(momentum - momentum[0]).max() / np.linalg.norm(momentum[0]),
        )
    # At dt = 1 ms RK4 truncation is far below rounding: both are conserved to 1e-11.
    assert max(drifts[1e-3]) < 1e-11, drifts[1e-3]
    # Halving a coarse step divides the drift by about 2^4 = 16 (fourth order).
    for coarse, fine in ((0.1, 0.05), (0.05, 0.025)):
        for i in range(2):
            assert 12 < drifts[coarse][i] / drifts[fine][i] < 24, drifts


def test_wheel_momentum_variant_conserves_total_momentum_under_control():
    system = sc.Spacecraft(wheel_momentum=True)
    validate_system(system)
    assert system.n_states == 10 and system.n_outputs == 6
    controller = sc.AttitudePD(system)
    traj = simulate(
        system,
        controller,
        sc.scenario("A"),
        sc.initial_state(system),
        dt=1e-3,
        n_steps=30000,
        save_every=10,
    )
    x = np.asarray(traj.x)
    a = np.asarray(system.axes)
    momentum = np.stack([inertial_momentum(s, s[6:], a) for s in x])
    assert np.abs(x[:, 6:]).max() > 1.0  # the wheels really spin up
    # Wheel torques are internal: total inertial momentum is constant to rounding.
    assert np.abs(momentum - momentum[0]).max() < 1e-13
    np.testing.assert_allclose(
        np.asarray(jax.vmap(system.angular_momentum)(traj.x)), momentum, atol=1e-15
    )


def _newton_euler(inertia_locked, axes, theta, dtheta, speeds, torque):
    """(theta_ddot, Omega_dot) of a body with wheels, from the equations written out and solved
    densely: total momentum I_t w + J_w A Omega with d/dt H = -w x H in the body frame, and
    each wheel J_w (a_i . w_dot + Omega_i_dot) = -u_i (the torque u_i acts on the body)."""
    jw = 0.01
    w = body_rates(theta, dtheta)
    h = inertia_locked @ w + jw * axes @ speeds
    lhs = np.block([[inertia_locked, jw * axes], [jw * axes.T, jw * np.eye(4)]])
    w_dot, speed_dot = np.split(
        np.linalg.solve(lhs, np.concatenate([-np.cross(w, h), -torque])), [3]
    )
    # w = B(theta) theta_dot, so theta_ddot = B^-1 (w_dot - (dB/dt) theta_dot), dB/dt by hand
    sp, cp, st, ct = np.sin(theta[0]), np.cos(theta[0]), np.sin(theta[1]), np.cos(theta[1])
    dphi, dth = dtheta[0], dtheta[1]
    b = np.array([[1, 0, -st], [0, cp, sp * ct], [0, -sp, cp * ct]])
    b_dot = np.array(
        [
            [0, 0, -ct * dth],
            [0, -sp * dphi, cp * ct * dphi - sp * st * dth],
            [0, -cp * dphi, -sp * ct * dphi - cp * st * dth],
        ]
    )
    return np.linalg.solve(b, w_dot - b_dot @ dtheta), speed_dot


@pytest.mark.parametrize("wheels_in_inertia", [True, False])
def test_wheel_models_match_newton_euler_solved_densely(wheels_in_inertia):
    rng = np.random.default_rng(4)
    for _ in range(5):
        inertia = np.diag([1.0, 1.0, 0.8]) + 0.02 * rng.standard_normal((3, 3))
        inertia = 0.5 * (inertia + inertia.T)
        axes = np.asarray(sc.wheel_axes(0.5))
        plant = sc.Spacecraft(
            wheel_momentum=True, inertia=inertia, axes=axes, wheels_in_inertia=wheels_in_inertia
        )
        model = sc.Spacecraft(
            measured_wheel_speeds=True,
            inertia=inertia,
            axes=axes,
            wheels_in_inertia=wheels_in_inertia,
        )
        validate_system(plant)
        validate_system(model)
        locked = inertia if wheels_in_inertia else inertia + 0.01 * axes @ axes.T
        theta, dtheta = 0.4 * rng.standard_normal(3), 0.2 * rng.standard_normal(3)
        speeds, torque = 60 * rng.standard_normal(4), 0.1 * rng.standard_normal(4)
        fa = 0.02 * rng.standard_normal(4)
        x = np.concatenate([theta, dtheta, speeds])
        theta_ddot, speed_dot = _newton_euler(locked, axes, theta, dtheta, speeds, torque + fa)
        dx = np.asarray(plant.dynamics(jnp.asarray(x), jnp.asarray(torque), jnp.asarray(fa)))
        # the same equations in another order: agreement to rounding of terms of size ~10
        np.testing.assert_allclose(dx[:3], dtheta, rtol=0, atol=0)
        np.testing.assert_allclose(dx[3:6], theta_ddot, rtol=0, atol=1e-13)
        np.testing.assert_allclose(dx[6:], speed_dot, rtol=0, atol=1e-11)
        # the estimators' model: the same body, the speeds as known inputs after the torques
        v = jnp.asarray(np.concatenate([torque, speeds]))
        dxm = np.asarray(model.dynamics(jnp.asarray(x[:6]), v, jnp.asarray(fa)))
        np.testing.assert_allclose(dxm, dx[:6], rtol=0, atol=1e-13)
        check_model_products(plant, jnp.asarray(x), jnp.asarray(torque), jnp.asarray(fa))
        check_model_products(model, jnp.asarray(x[:6]), v, jnp.asarray(fa))
        # a fault acts on the torque a wheel delivers, never on a measured speed
        np.testing.assert_array_equal(
            np.asarray(model.actuator_fault_map(jnp.asarray(x[:6]))),
            np.asarray(model.g(jnp.asarray(x[:6])))[:, :4],
        )
    assert model.input_names[4:] == ("wheel 1 speed", "wheel 2 speed", "wheel 3 speed",
                                     "wheel 4 speed")  # fmt: skip
    assert model.actuator_fault_names == ("wheel 1", "wheel 2", "wheel 3", "wheel 4")
    with pytest.raises(ConfigurationError, match="not both"):
        sc.Spacecraft(wheel_momentum=True, measured_wheel_speeds=True)


@pytest.mark.parametrize("wheels_in_inertia", [True, False])
def test_spinning_wheels_without_control_conserve_momentum_and_energy(wheels_in_inertia):
    """No torque at all: the total inertial momentum R (I_t w + J_w A Omega) and the kinetic
    energy are invariants, and each wheel's inertial spin Omega_i + a_i . w is constant."""
    system = sc.Spacecraft(wheel_momentum=True, wheels_in_inertia=wheels_in_inertia)
    theta0, w0 = np.array([0.1, -0.05, 0.2]), np.array([0.03, -0.02, 0.04])
    speeds0 = np.array([200.0, -150.0, 50.0, 100.0]) * 2 * np.pi / 60  # rpm
    x0 = np.concatenate([theta0, euler_rates(theta0, w0), speeds0])
    traj = simulate(
        system, ZeroController(4), FaultScenario.healthy(4, 3), x0, dt=1e-3, n_steps=20_000,
        save_every=20,
    )  # fmt: skip
    x = np.asarray(traj.x)
    a = np.asarray(system.axes)
    locked = np.diag([1.0, 1.0, 0.8]) + (0 if wheels_in_inertia else 0.01 * a @ a.T)

    def momentum(s):
        h = locked @ body_rates(s[:3], s[3:6]) + 0.01 * a @ s[6:]
        return Rotation.from_euler("ZYX", s[2::-1]).as_matrix() @ h

    h = np.stack([momentum(s) for s in x])
    assert np.linalg.norm(h[0]) > 0.3  # the wheels carry most of it: a real test
    # RK4 at 1 ms keeps both far below rounding over 20 s (relative 1e-12 is a few ulps
    # times the number of steps that round)
    assert np.abs(h - h[0]).max() < 1e-12 * np.linalg.norm(h[0])
    np.testing.assert_allclose(
        np.asarray(jax.vmap(system.angular_momentum)(traj.x)), h, rtol=0, atol=1e-14
    )
    energy = np.asarray(jax.vmap(system.kinetic_energy)(traj.x))
    assert np.abs(energy / energy[0] - 1).max() < 1e-12
    spin = x[:, 6:] + np.stack([a.T @ body_rates(s[:3], s[3:6]) for s in x])
    np.testing.assert_allclose(spin, spin[:1].repeat(len(x), 0), rtol=0, atol=1e-11)
    # the body really turns under the gyroscopic coupling
    assert np.abs(x[:, 5] - x[0, 5]).max() > 1e-3


def test_plants_that_differ_only_in_how_their_inertia_was_given_share_one_program():
    """`wheels_in_inertia` changes the derived inertias, which are data: the calibration
    runs of `mirrorfdi diagnose`, half of them with it and half without, trace once."""
    from mirrorfdi.simulation import _simulate as simulate_module

    plants = [
        sc.Spacecraft(wheel_momentum=True, wheels_in_inertia=within) for within in (True, False)
    ]
    assert jax.tree.structure(plants[0]) == jax.tree.structure(plants[1])
    assert not np.allclose(plants[0].inertia_inv, plants[1].inertia_inv)
    x0 = jnp.asarray([0.1, -0.05, 0.2, 0.03, -0.02, 0.04, 20.0, -15.0, 5.0, 10.0])
    runs, counts = [], []
    for plant in plants:
        counts.append(simulate_module._TRACE_COUNT)
        runs.append(
            simulate(plant, ZeroController(4), FaultScenario.healthy(4, 3), x0, dt=1e-3,
                     n_steps=7)  # fmt: skip
        )
    assert simulate_module._TRACE_COUNT == counts[1]  # the second plant: no new trace
    # ...and the shared program runs each plant's own inertia
    assert not np.allclose(runs[0].x[-1], runs[1].x[-1])


def test_controller_is_pd_on_measurements_with_allocation_and_saturation():
    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    traj = simulate(
        system,
        controller,
        sc.scenario("B"),
        sc.initial_state(system),
        dt=1e-3,
        n_steps=30000,
        save_every=10,
    )
    t, y, u = np.asarray(traj.t), np.asarray(traj.y), np.asarray(traj.u_cmd)
    ref = np.stack(reference_loop.reference(t[:, None]), 0)  # (2, N, 3)
    tau = np.array([22.5, 18, 15]) * (ref[0] - y[:, :3]) + np.array([12, 9, 7.5]) * (
        ref[1] - y[:, 3:]
    )
    expected = np.clip(tau @ np.linalg.pinv(np.asarray(sc.wheel_axes())).T, -0.14, 0.14)
    np.testing.assert_allclose(u, expected, atol=1e-15)
    assert np.abs(u).max() == pytest.approx(0.14)  # scenario B saturates the wheels


def test_nominal_closed_loop_tracks_the_reference():
    traj = sc.nominal_samples(sample_step=0.01)
    theta_ref = np.asarray(jax.vmap(sc.SinusoidalReference())(traj.t)[0])
    error = np.abs(np.asarray(traj.x[:, :3]) - theta_ref).max(0)
    # Observed: 0.36, 0.21, 0.09 mrad (PD without acceleration feed-forward); bound 0.5 mrad.
    assert (error < 5e-4).all(), error
    assert np.abs(np.asarray(traj.u_cmd)).max() < 0.14  # healthy tracking never saturates


def test_scenarios_match_the_specification():
    a, b, nominal = sc.scenario("A"), sc.scenario("B"), sc.scenario("nominal")
    np.testing.assert_allclose(a.eta(30.0), [1, 0.25, 0.5, 1])
    np.testing.assert_allclose(a.eta(40.0), [1, 0.25, 1, 1])
    np.testing.assert_allclose(a.eta(9.99), [1, 1, 1, 1])
    np.testing.assert_allclose(a.fs(30.0), [0, 0, 0])
    for t in (15.0, 22.2, 37.7, 50.0, 54.9, 55.0, 56.0):
        expected = [
            0.035 * math.sin(0.6 * math.pi * (t - 15)) if 15 <= t <= 50 else 0.0,
            -0.030 * math.cos(0.5 * math.pi * (t - 20)) if 20 <= t <= 55 else 0.0,
            0.0,
        ]
        np.testing.assert_allclose(b.fs(t), expected, atol=1e-16)
    np.testing.assert_allclose(b.eta(30.0), a.eta(30.0))
    np.testing.assert_allclose(nominal.eta(30.0), 1.0)
    with pytest.raises(ValueError, match="expected one of nominal, A, B"):
        sc.scenario("C")


def test_attitude_only_configuration_is_for_analysis():
    system = sc.Spacecraft(outputs=3)
    validate_system(system)
    x = jnp.arange(6.0) / 10
    np.testing.assert_allclose(system.h(x), x[:3])
    np.testing.assert_allclose(system.sensor_fault_matrix(), np.eye(3))
    np.testing.assert_allclose(sc.Spacecraft().sensor_fault_matrix(), np.eye(6, 3))
    with pytest.raises(ConfigurationError, match="outputs=6"):
        sc.AttitudePD(system)
    with pytest.raises(ConfigurationError, match="must be 6"):
        sc.Spacecraft(outputs=4)


def test_observer_start_and_noise_helpers():
    system = sc.Spacecraft()
    x0, xh0 = sc.initial_state(system), sc.observer_initial_state(system)
    np.testing.assert_allclose(xh0 - x0, [0.005, -0.005, 0.005, 0, 0, 0], atol=1e-17)
    ref0, dref0 = reference_loop.reference(0.0)
    np.testing.assert_allclose(x0, np.concatenate([ref0, dref0]))
    noise = sc.measurement_noise(1e-4, 2e-4)
    np.testing.assert_allclose(noise.measurement_std, [1e-4] * 3 + [2e-4] * 3)


def test_jax_simulator_matches_the_independent_numpy_loop():
    system = sc.Spacecraft()
    traj = simulate(
        system,
        sc.AttitudePD(system),
        sc.scenario("B"),
        sc.initial_state(system),
        dt=1e-3,
        n_steps=22000,
    )
    t, x, u = reference_loop.simulate(horizon=22.0, dt=1e-3)
    np.testing.assert_array_equal(np.asarray(traj.t), t)
    # Same arithmetic in another order: agreement to a few ulps over 22000 steps.
    np.testing.assert_allclose(np.asarray(traj.x), x, atol=1e-13)
    np.testing.assert_allclose(np.asarray(traj.u_cmd), u, atol=1e-13)
