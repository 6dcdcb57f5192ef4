"""The observer's step count that follows the sensor law's stiffness (``step_share``).

`AdaptiveObserver.fastest_rate` is checked against the spectral radius of the whole field's
Jacobian (autodiff, NumPy's eigenvalues), and the adaptive step against fixed counts of RK4
steps: the count it takes must be the one its rule names, including an interval that turns
stiff within itself.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.observers import AdaptiveObserver, ObserverState

DT = 0.01  # s, a 100 Hz telemetry sample
BIAS = 5e-3  # rad: a sensor bias that turns the sensor law stiff within one sample


@pytest.fixture(scope="module")
def case():
    system = sc.Spacecraft()
    observer = sc.observer(system, "md", "fixed", substeps=1, step_share=0.5)
    return system, observer


@eqx.filter_jit  # one program per observer structure, not each operation dispatched
def _step(observer, system, state, y, u):
    return observer.counted_step(system, state, 1.0, y, u, DT)


def _state(observer, system, ws):
    """The observer at its start with sensor weights ``ws`` (in the dual variables) and
    adaptation on from t = 0."""
    s = observer.init(system, 0.0)
    theta = observer.sensor_map.grad_potential(ws)
    return ObserverState(x_hat=s.x_hat, wa=s.wa, ws=theta, adapt_from=0.0 * s.adapt_from)


def _spectral_radius(system, observer, state, y, u):
    flat, unravel = ravel_pytree(state)

    def field(v):
        return ravel_pytree(observer.rates(system, unravel(v), y, u, 1.0))[0]

    return float(np.abs(np.linalg.eigvals(np.asarray(jax.jacfwd(field)(flat)))).max())


def test_the_sensor_laws_rate_is_the_fields_fastest_mode_once_a_sensor_fault_is_active(case):
    system, observer = case
    u = jnp.zeros(system.n_inputs)
    # sensor weights of 1 mrad, far above sqrt(eps) = 0.1 mrad: the elastic net's curvature is
    # beta there, and the rate approaches gamma_s |phi|^2 / beta = 800 1/s
    active = _state(observer, system, jnp.full((1, 3), 1e-3))
    y = system.output(active.x_hat, jnp.full(3, 1e-3))
    rate = float(observer.fastest_rate(system, active, u))
    assert 700.0 < rate < 800.0
    # the rest of the field (the contraction design, 5 1/s, and the state's own modes) adds
    # a few 1/s: measured within 6 1/s along Scenario B
    assert abs(_spectral_radius(system, observer, active, y, u) - rate) < 0.02 * rate
    # inactive weights: the curvature alpha / sqrt(eps) slows the law a hundredfold
    idle = _state(observer, system, jnp.zeros((1, 3)))
    assert float(observer.fastest_rate(system, idle, u)) == pytest.approx(800.0 / 101.0, rel=1e-12)


def _count(system, observer, state, u):
    """The RK4 steps the rule names for ``state``: ceil(DT * rate / step_share)."""
    return int(np.ceil(DT * float(observer.fastest_rate(system, state, u)) / observer.step_share))


def test_a_non_stiff_interval_takes_the_floor_and_a_stiff_one_as_many_steps_as_the_rule_says(
    case,
):
    system, observer = case
    u = jnp.zeros(system.n_inputs)
    idle = _state(observer, system, jnp.zeros((1, 3)))
    y0 = system.output(idle.x_hat, jnp.zeros(3))
    # DT * 8 / 0.5 < 1: one step, as the fixed single step
    assert _count(system, observer, idle, u) == 1
    single = sc.observer(system, "md", "fixed", substeps=1)
    _assert_same(
        _step(observer, system, idle, y0, u)[0], _step(single, system, idle, y0, u)[0]
    )
    # weights active at the start: ceil(DT * 728 / 0.5) = 15 steps, and the end asks no more
    active = _state(observer, system, jnp.full((1, 3), 1e-3))
    n = _count(system, observer, active, u)
    assert n > 4
    y = system.output(active.x_hat, jnp.full(3, 1e-3))
    fixed = _step(sc.observer(system, "md", "fixed", substeps=n), system, active, y, u)[0]
    assert _count(system, observer, fixed, u) <= n
    _assert_same(_step(observer, system, active, y, u)[0], fixed)


def test_a_sensor_fault_that_starts_within_an_interval_is_resolved_from_the_first_try(case):
    system, observer = case
    u = jnp.zeros(system.n_inputs)
    idle = _state(observer, system, jnp.zeros((1, 3)))
    y = system.output(idle.x_hat, jnp.full(3, BIAS))
    # inactive at the start (one step would do), but the Euler prediction of the end is
    # active: the interval is stepped as finely as the prediction asks, once
    assert _count(system, observer, idle, u) == 1
    predicted = jax.tree.map(
        lambda a, b: a + DT * b, idle, observer.rates(system, idle, y, u, 1.0)
    )
    n = _count(system, observer, predicted, u)
    assert n > 4
    out, taken = _step(observer, system, idle, y, u)
    assert int(taken) == n
    fixed = _step(sc.observer(system, "md", "fixed", substeps=n), system, idle, y, u)[0]
    _assert_same(out, fixed)
    # a single step overshoots the resolved flow: it is not an accuracy the rule gives away
    one = _step(sc.observer(system, "md", "fixed", substeps=1), system, idle, y, u)[0]
    assert np.abs(np.asarray(one.ws - out.ws)).max() > 0.5 * np.abs(np.asarray(out.ws)).max()


def _stiff_at_the_end(k, threshold, sign):
    """An observer class whose rate is slow on one side of a threshold of state component
    ``k`` and fast on the other: set so that an interval's start and its Euler prediction
    lie on the slow side and its RK4 end on the fast one."""

    class StiffAtTheEnd(AdaptiveObserver):
        def fastest_rate(self, system, state, u):
            del system, u
            return jnp.where(sign * (state.x_hat[k] - threshold) > 0, 1000.0, 10.0)

    return StiffAtTheEnd


def test_an_interval_whose_end_asks_for_more_steps_is_integrated_again_with_as_many(case):
    system, observer = case
    u = jnp.zeros(system.n_inputs)
    idle = _state(observer, system, jnp.zeros((1, 3)))
    y = system.output(idle.x_hat, jnp.full(3, 1e-4))  # a slow interval: one step resolves it
    single = sc.observer(system, "md", "fixed", substeps=1)
    end = _step(single, system, idle, y, u)[0].x_hat
    predicted = idle.x_hat + DT * observer.rates(system, idle, y, u, 1.0).x_hat
    # a component whose Euler prediction lies between its start and its RK4 end, so that a
    # threshold between the two leaves the start on the prediction's side
    start = idle.x_hat
    between = (np.sign(end - start) == np.sign(predicted - start)) & (
        np.abs(end - start) > np.abs(predicted - start)
    )
    assert between.any()
    k = int(np.argmax(np.where(between, np.abs(np.asarray(end - predicted)), -1.0)))
    sign = float(np.sign(end[k] - predicted[k]))
    threshold = float(0.5 * (end[k] + predicted[k]))
    scripted = _stiff_at_the_end(k, threshold, sign)(**_fields(observer))
    # start and prediction: ceil(0.01 * 10 / 0.5) = 1 step; the end: 1000 1/s, 20 steps
    out, taken = _step(scripted, system, idle, y, u)
    fixed = _step(sc.observer(system, "md", "fixed", substeps=20), system, idle, y, u)[0]
    assert bool(sign * (fixed.x_hat[k] - threshold) > 0)  # and 20 asks for no more
    assert int(taken) == 1 + 20
    _assert_same(out, fixed)


def _fields(observer):
    """The keyword arguments that build ``observer`` again."""
    names = (
        "gain metric actuator_features sensor_features actuator_map sensor_map gamma_a "
        "gamma_s sigma_a sigma_s x_hat0 normalisation wa0 ws0 actuator_mask sensor_mask "
        "substeps warmup dual step_share"
    ).split()
    return {k: getattr(observer, k) for k in names}


def test_a_batch_of_intervals_takes_each_its_own_count(case):
    system, observer = case
    u = jnp.zeros(system.n_inputs)
    states = [
        _state(observer, system, jnp.zeros((1, 3))),
        _state(observer, system, jnp.full((1, 3), 1e-3)),
    ]
    ys = [system.output(s.x_hat, jnp.full(3, b)) for s, b in zip(states, (0.0, 1e-3))]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *states)
    out = jax.vmap(lambda s, y: _step(observer, system, s, y, u)[0])(batch, jnp.stack(ys))
    for i, (s, y) in enumerate(zip(states, ys)):
        alone = _step(observer, system, s, y, u)[0]
        _assert_same(jax.tree.map(lambda a, i=i: a[i], out), alone)


@pytest.mark.parametrize("share", [0.0, -1.0, float("nan"), float("inf"), "1", True])
def test_step_share_must_be_a_positive_number(case, share):
    system, _ = case
    with pytest.raises(ValueError, match="step_share must be a positive number"):
        sc.observer(system, "md", "fixed", step_share=share)


def _assert_same(a: ObserverState, b: ObserverState):
    # the same RK4 steps in two programs: equal to a few roundings
    for x, y in zip(a.monitored, b.monitored):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-300)


def test_a_counted_step_traces_the_observers_field_once(case, monkeypatch):
    # the prediction of the interval's end and the RK4 stages of every count share one trace
    system, observer = case
    calls = []
    dynamics = type(system).dynamics

    def counted(self, *args, **kwargs):
        calls.append(1)
        return dynamics(self, *args, **kwargs)

    monkeypatch.setattr(type(system), "dynamics", counted)
    u = jnp.zeros(system.n_inputs)
    state = _state(observer, system, jnp.full((1, 3), 1e-3))
    y = system.output(state.x_hat, jnp.full(3, 1e-3))
    jax.eval_shape(lambda s: observer.counted_step(system, s, 1.0, y, u, DT), state)
    assert len(calls) == 1
