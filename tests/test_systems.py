"""Models, shape validation, fault profiles and the scenario sampler."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import LinearSystem
from mirrorfdi import ShapeError
from mirrorfdi.systems import (
    FaultProfile,
    FaultScenario,
    ScenarioDistribution,
    bias,
    drift,
    intermittent,
    loss_of_effectiveness,
    ramp,
    sample_scenario,
    sample_scenarios,
    sinusoid,
    step,
    validate_system,
)

RNG = np.random.default_rng(0)
A = RNG.normal(size=(3, 3))
B = RNG.normal(size=(3, 2))
C = RNG.normal(size=(2, 3))
E = np.eye(2)


def test_dynamics_and_output_are_the_matrix_products():
    sys = LinearSystem(A, B, C, E)
    validate_system(sys)
    x, u, fa, fs = RNG.normal(size=3), RNG.normal(size=2), RNG.normal(size=2), RNG.normal(size=2)
    np.testing.assert_allclose(sys.dynamics(x, u, fa), A @ x + B @ u + B @ fa, rtol=1e-13)
    np.testing.assert_allclose(sys.output(x, fs), C @ x + fs, rtol=1e-13)
    d = RNG.normal(size=3)
    np.testing.assert_allclose(sys.dynamics(x, u, fa, d), A @ x + B @ (u + fa) + d, rtol=1e-13)


def test_loe_fault_signal_equals_the_plant_with_a_weakened_input():
    # fa = (eta - 1) u + b with Gf = g must equal the plant driven by eta * u + b.
    sys = LinearSystem(A, B, C, E)
    x, u = RNG.normal(size=3), RNG.normal(size=2)
    eta, b = np.array([0.3, 1.0]), np.array([0.0, 0.05])
    fa = sys.actuator_fault_signal(jnp.asarray(u), jnp.asarray(eta), jnp.asarray(b))
    u_applied = eta * u + b
    np.testing.assert_allclose(sys.applied_input(jnp.asarray(u), fa), u_applied, rtol=1e-13)
    np.testing.assert_allclose(
        sys.dynamics(x, u, fa), A @ x + B @ u_applied, rtol=1e-12, atol=1e-14
    )


def test_channels_on_a_subset_of_inputs():
    sys = LinearSystem(A, B, C, E, actuator_fault_inputs=(1,))
    validate_system(sys)
    assert sys.n_actuator_faults == 1 and sys.actuator_fault_names == ("u1",)
    u = jnp.array([2.0, 3.0])
    fa = sys.actuator_fault_signal(u, jnp.array([0.5]), jnp.array([0.0]))
    np.testing.assert_allclose(sys.applied_input(u, fa), [2.0, 1.5])


class WrongG(LinearSystem):
    def g(self, x):
        return jnp.zeros((3, 5))


class WrongH(LinearSystem):
    def h(self, x):
        return x


class WrongE(LinearSystem):
    def sensor_fault_matrix(self):
        return jnp.eye(3)


@pytest.mark.parametrize(
    "cls, match",
    [
        (WrongG, r"g\(x\) must have shape \(3, 2\), got shape \(3, 5\)"),
        (WrongH, r"h\(x\) must have shape \(2,\), got shape \(3,\)"),
        (WrongE, r"sensor_fault_matrix\(\) must have shape \(2, 2\), got shape \(3, 3\)"),
    ],
)
def test_wrong_model_shapes_name_expected_and_actual(cls, match):
    with pytest.raises(ShapeError, match=match):
        validate_system(cls(A, B, C, E))


def test_bad_actuator_channels_are_rejected():
    with pytest.raises(ShapeError, match="must index inputs 0..1"):
        validate_system(LinearSystem(A, B, C, E, actuator_fault_inputs=(0, 2)))
    with pytest.raises(ShapeError, match="must not repeat"):
        validate_system(LinearSystem(A, B, C, E, actuator_fault_inputs=(1, 1)))


def test_validate_rejects_non_systems():
    with pytest.raises(TypeError, match="AbstractControlAffineSystem"):
        validate_system(object())


# --- fault profiles -------------------------------------------------------------------------


def test_step_is_exactly_zero_outside_a_closed_window():
    p = step(0.7, 10.0, 20.0)
    assert float(p(10.0)) == 0.7 and float(p(20.0)) == 0.7 and float(p(15.0)) == 0.7
    assert float(p(np.nextafter(10.0, 0))) == 0.0 and float(p(np.nextafter(20.0, 30))) == 0.0
    assert bias is step


def test_ramp_drift_sinusoid_intermittent_closed_forms():
    r = ramp(0.6, 5.0, 50.0, rise=4.0)
    np.testing.assert_allclose([r(5.0), r(6.0), r(9.0), r(30.0), r(51.0)], [0, 0.15, 0.6, 0.6, 0])
    d = drift(0.01, 2.0, 12.0)
    np.testing.assert_allclose([d(1.0), d(2.0), d(7.0), d(12.0), d(12.5)], [0, 0, 0.05, 0.1, 0])
    s = sinusoid(0.035, 0.6 * math.pi, 15.0, 50.0)
    ts = np.array([15.0, 17.3, 49.9])
    np.testing.assert_allclose(
        jax.vmap(s)(ts), 0.035 * np.sin(0.6 * math.pi * (ts - 15.0)), rtol=1e-13, atol=1e-16
    )
    i = intermittent(0.4, 10.0, 30.0, period=4.0, duty=0.25)
    # on for the first second of every 4 s period after t = 10
    np.testing.assert_allclose(
        [i(10.0), i(10.9), i(11.1), i(14.5), i(15.5), i(31.0)], [0.4, 0.4, 0, 0.4, 0, 0]
    )


def test_loss_of_effectiveness_in_terms_of_eta():
    loss = loss_of_effectiveness(0.25, 20.0, 50.0)
    sc = FaultScenario.build(4, 3, effectiveness={1: loss})
    np.testing.assert_allclose(sc.eta(30.0), [1, 0.25, 1, 1])
    np.testing.assert_allclose(sc.eta(10.0), [1, 1, 1, 1])
    ramped = loss_of_effectiveness(0.5, 0.0, rise=10.0)
    np.testing.assert_allclose(1 - ramped(5.0), 0.75)
    with pytest.raises(ValueError, match="both `period` and `duty`"):
        loss_of_effectiveness(0.5, 0.0, period=2.0)


def test_profiles_compose_by_addition():
    p = step(1.0, 0.0, 10.0) + sinusoid(0.5, 1.0, 5.0, 15.0) + drift(0.1, 12.0, 20.0)
    for t in [2.0, 7.0, 13.0, 25.0]:
        expected = (
            (1.0 if t <= 10 else 0.0)
            + (0.5 * math.sin(t - 5.0) if 5 <= t <= 15 else 0.0)
            + (0.1 * (t - 12.0) if 12 <= t <= 20 else 0.0)
        )
        np.testing.assert_allclose(p(t), expected, rtol=1e-13)


@settings(deadline=None, max_examples=40)
@given(
    start=st.floats(0, 50),
    length=st.floats(0, 50),
    offset=st.floats(-2, 2),
    rate=st.floats(-1, 1),
    amplitude=st.floats(-1, 1),
    t=st.floats(-10, 120),
)
def test_any_profile_vanishes_outside_its_window(start, length, offset, rate, amplitude, t):
    p = FaultProfile(
        start=start,
        end=start + length,
        offset=offset,
        rate=rate,
        amplitude=amplitude,
        angular_frequency=2.0,
        rise=1.0,
        duty=0.5,
        period=3.0,
    )
    if t < start or t > start + length:
        assert float(p(t)) == 0.0


def test_profile_parameters_must_be_scalars():
    with pytest.raises(ShapeError, match="scalars"):
        step(jnp.ones(2), 0.0, 1.0)


def test_scenario_build_rejects_bad_channels():
    with pytest.raises(ShapeError, match=r"sensor channels must be in 0..2, got \[3\]"):
        FaultScenario.build(4, 3, sensor={3: bias(0.1, 0.0)})
    with pytest.raises(ShapeError, match="one entry per actuator channel"):
        FaultScenario((None,), (None, None), ())


# --- the sampler ----------------------------------------------------------------------------


def _leaves(tree):
    return [np.asarray(a) for a in jax.tree.leaves(tree)]


def test_sampler_is_reproducible_bit_for_bit_and_seeds_differ():
    a = sample_scenarios(7, 16, 4, 3, 60.0)
    b = sample_scenarios(7, 16, 4, 3, 60.0)
    c = sample_scenarios(8, 16, 4, 3, 60.0)
    assert all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(b)))
    assert not all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(c)))


def test_sampled_batch_is_the_vmap_of_single_draws():
    keys = jax.random.split(jax.random.key(3), 5)
    batch = jax.vmap(lambda k: sample_scenario(k, 4, 3, 60.0))(keys)
    one = sample_scenario(keys[2], 4, 3, 60.0)
    assert all(np.array_equal(x[2], y) for x, y in zip(_leaves(batch), _leaves(one)))


def test_sampled_scenarios_respect_the_distribution():
    d = ScenarioDistribution(p_loss=0.4, p_bias=0.2, p_sensor=0.3)
    n = 4000
    batch = sample_scenarios(0, n, 4, 3, 60.0, d)
    ts = jnp.linspace(0.0, 60.0, 241)
    eta = jax.vmap(lambda sc: jax.vmap(sc.eta)(ts))(batch)  # (n, T, 4)
    assert float(eta.min()) >= 0.1 - 1e-12 and float(eta.max()) <= 1.0 + 1e-12
    loss_on = np.stack([np.asarray(p.offset) != 0 for p in batch.effectiveness_loss], 1)
    bias_on = np.stack([np.asarray(p.offset) != 0 for p in batch.actuator_bias], 1)
    sensor_on = np.stack(
        [
            (np.asarray(p.offset) != 0) | (np.asarray(p.rate) != 0) | (np.asarray(p.amplitude) != 0)
            for p in batch.sensor
        ],
        1,
    )
    # Bernoulli frequencies within 4 standard errors (false failure rate ~ 1e-4 per check).
    for on, p in [(loss_on, 0.4), (bias_on, 0.2), (sensor_on, 0.3)]:
        assert abs(on.mean() - p) < 4 * math.sqrt(p * (1 - p) / on.size)
    # several faults at once do occur
    assert (loss_on.sum(1) + bias_on.sum(1) + sensor_on.sum(1) >= 2).mean() > 0.3
    starts = np.asarray(batch.sensor[0].start)
    ends = np.asarray(batch.sensor[0].end)
    assert starts.min() >= 6.0 and starts.max() <= 42.0 and (ends <= 60.0).all()
    assert ((ends - starts) >= 5.0 - 1e-9).all()
    biases = np.abs(np.asarray(batch.actuator_bias[0].offset))
    assert biases[biases > 0].min() >= 0.005 and biases.max() <= 0.02


def test_distribution_rejects_nonsense():
    with pytest.raises(ValueError, match="probability"):
        ScenarioDistribution(p_loss=1.5)
    with pytest.raises(ValueError, match="low <= high"):
        ScenarioDistribution(eta_range=(0.9, 0.2))


def test_validation_is_cached_by_structure_but_never_hides_an_error():
    good = LinearSystem(A, B, C, E)
    validate_system(good)
    validate_system(LinearSystem(A + 1.0, B, C, E))  # same structure: cached
    for _ in range(2):  # a failing structure is never cached
        with pytest.raises(ShapeError):
            validate_system(WrongG(A, B, C, E))


@pytest.mark.parametrize("name", ["linear", "spacecraft", "spacecraft-wheels", "spacecraft-p3"])
def test_model_products_equal_the_matrices(name):
    from mirrorfdi.casestudies import spacecraft as sc
    from mirrorfdi.systems import check_model_products

    system = {
        "linear": lambda: LinearSystem(A, B, C, E),
        "spacecraft": sc.Spacecraft,
        "spacecraft-wheels": lambda: sc.Spacecraft(wheel_momentum=True, elevation=0.4),
        "spacecraft-p3": lambda: sc.Spacecraft(outputs=3),
    }[name]()
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = jnp.asarray(rng.uniform(-1, 1, system.n_states))
        u = jnp.asarray(rng.normal(size=system.n_inputs))
        fa = jnp.asarray(rng.normal(size=system.n_actuator_faults))
        check_model_products(system, x, u, fa)
