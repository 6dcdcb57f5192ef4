"""Windowed isolability: sensitivities through the simulator and Cramér–Rao bounds."""

import math

import numpy as np
import pytest

from mirrorfdi import geometry as geo
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.simulation import ReplayController, simulate
from mirrorfdi.systems import FaultScenario, bias, loss_of_effectiveness


@pytest.fixture(scope="module")
def nominal():
    return sc.nominal_samples(sample_step=1e-3, horizon=8.0)


def _outputs(system, controller, x_start, t_start, eta, b, n_steps=2000):
    scenario = FaultScenario.build(
        4,
        3,
        effectiveness={i: loss_of_effectiveness(e, t_start) for i, e in enumerate(eta)},
        sensor={j: bias(v, t_start) for j, v in enumerate(b)},
    )
    traj = simulate(
        system, controller, scenario, x_start, dt=1e-3, n_steps=n_steps, t0=t_start, save_every=10
    )
    return np.asarray(traj.y).reshape(-1)


@pytest.mark.parametrize("loop", ["open", "closed"])
def test_sensitivities_match_finite_differences_of_the_simulator(nominal, loop):
    system = sc.Spacecraft()
    k0 = 5000
    t_start, x_start = float(nominal.t[k0]), nominal.x[k0]
    controller = (
        ReplayController(t_start, 1e-3, nominal.u_cmd[k0:])
        if loop == "open"
        else sc.AttitudePD(system)
    )
    s_faults, s_state = geo.window_sensitivities(
        system, controller, x_start, t_start, window=2.0, dt=1e-3, sample_step=0.01
    )
    assert s_faults.shape == (201 * 6, 7) and s_state.shape == (201 * 6, 6)
    eta0, b0 = np.ones(4), np.zeros(3)
    for k, h in [(1, 1e-4), (2, 1e-4), (4, 1e-6), (6, 1e-6)]:
        de, db = np.zeros(4), np.zeros(3)
        if k < 4:
            de[k] = h
        else:
            db[k - 4] = h
        fd = (
            _outputs(system, controller, x_start, t_start, eta0 + de, b0 + db)
            - _outputs(system, controller, x_start, t_start, eta0 - de, b0 - db)
        ) / (2 * h)
        # central differences: O(h^2) truncation plus rounding ~1e-16 / h of the outputs
        np.testing.assert_allclose(s_faults[:, k], fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())


def test_cramer_rao_equals_the_dense_fisher_inverse(nominal):
    system = sc.Spacecraft()
    r = geo.windowed_isolability(
        system, sc.AttitudePD(system), nominal, t0=5.0, window=2.0, loop="closed", noise_std=1e-4
    )
    s = r.sensitivities
    fisher = s.T @ s / 1e-4**2
    np.testing.assert_allclose(r.crlb_std, np.sqrt(np.diag(np.linalg.inv(fisher))), rtol=1e-6)
    np.testing.assert_allclose(r.crlb_std_single, 1e-4 / np.linalg.norm(s, axis=0), rtol=1e-12)
    assert (r.crlb_std >= r.crlb_std_single).all()  # knowing the others can only help
    assert r.rank == 7


def test_wheels_become_isolable_over_a_window_and_more_so_with_length(nominal):
    system = sc.Spacecraft()
    short, long_ = (
        geo.windowed_isolability(system, None, nominal, t0=5.0, window=w, loop="open")
        for w in (0.5, 2.5)
    )
    wheels = slice(0, 4)
    # instantaneously every wheel angle is 0; over a window they are positive and grow
    assert (short.angles[wheels] > 1e-3).all()
    assert (long_.angles[wheels] > short.angles[wheels]).all()
    assert (long_.crlb_std[wheels] < short.crlb_std[wheels]).all()


def test_decoupled_yaw_bias_is_not_identifiable(nominal):
    system = sc.Spacecraft()
    r = geo.windowed_isolability(
        system,
        sc.AttitudePD(system),
        nominal,
        t0=5.0,
        window=1.0,
        loop="closed",
        variant="decoupled",
    )
    data = r.to_json()
    # yaw enters neither f nor g: a constant yaw-sensor bias is exactly a yaw offset
    assert data["parameters"]["b_yaw"]["angle_deg"] < 1e-9
    assert data["parameters"]["b_yaw"]["crlb_std"] is None
    assert r.rank == 12 and set(data["parameters"]) == {
        "eta1",
        "eta2",
        "eta3",
        "eta4",
        "b_roll",
        "b_pitch",
        "b_yaw",
    }
    assert math.isfinite(data["parameters"]["eta1"]["crlb_std"])


def test_bad_windows_are_rejected(nominal):
    system = sc.Spacecraft()
    with pytest.raises(ValueError, match="inside the recorded"):
        geo.windowed_isolability(system, None, nominal, t0=7.5, window=2.0)
    with pytest.raises(ValueError, match="loop"):
        geo.windowed_isolability(system, None, nominal, t0=1.0, window=1.0, loop="half")
