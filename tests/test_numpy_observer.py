"""The JAX co-simulation of the adaptive observer against the independent NumPy observer of
benchmarks/numpy_observer.py, in the scenario B closed loop, for both adaptation laws."""

import inspect

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpy_observer as reference_observer
import pytest

from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.observers import AdaptiveObserver
from mirrorfdi.simulation import simulate

DT = 1e-3
HORIZON = 0.5
# Same arithmetic in another order (sums, matrix products, the normalisation as a product),
# so each step differs by a few ulps. The estimation error is contracting (the LMI design at
# 5/s) and the weights integrate bounded residuals, so these differences do not grow over
# the 500-sample windows. Observed, as a fraction of each array's largest entry: x_hat
# 4e-16; the weights 5e-16 to 5e-15 with the faults active, and at most 5e-13 from the
# start, where the actuator weights stay below 1.2e-4 and an absolute floor of 1e-17 to
# 1e-16 dominates. The bound leaves more than two orders of magnitude of margin.
RTOL = 1e-10
# From the start (no fault yet: the observer converges from its offset), and from 20.5 s,
# where every fault of scenario B is active (wheel 2 at 25 %, wheel 3 at 50 %, roll and pitch
# sensor sinusoids) and the weights grow to about 10 mN m and 40 mrad. The second window
# starts clear of the fault switching instants, so no sample time lands a rounding away from
# a switch.
WINDOWS = (0.0, 20.5)
# The weights are held for this long after the first sample of the window from the start
# (the case study's own warm-up, 1 s, would outlast the window): both sides must hold them
# and then adapt. A whole number of samples, as the case study's: a step adapts when its
# midpoint is past the warm-up, half a sample from any rounding.
WARMUP = {0.0: 0.25, 20.5: 0.0}
# The NumPy observer integrates the primal law (its weights, 8 RK4 steps per sample, the
# case study's default before the dual form): the JAX observer is checked on the same
# arithmetic; the dual form is checked against the primal in test_observers.py.
PRIMAL = {"dual": False, "substeps": 8}


def co_simulate(system, observer, t0, horizon=HORIZON):
    """JAX and NumPy co-simulations from the reference state at t0, the observer offset by
    `OBSERVER_OFFSET` from it and zero weights."""
    controller = sc.AttitudePD(system)
    x0 = jnp.concatenate(controller.reference(t0))
    observer = eqx.tree_at(
        lambda o: o.x_hat0, observer, x0.at[:3].add(jnp.asarray(sc.OBSERVER_OFFSET))
    )
    traj = simulate(
        system,
        controller,
        sc.scenario("B"),
        x0,
        dt=DT,
        n_steps=round(horizon / DT),
        t0=t0,
        observer=observer,
    )
    numpy_obs = reference_observer.NumpyObserver(observer)
    t, x, u, flat = reference_observer.simulate(numpy_obs, horizon, DT, t0=t0)
    return traj, (t, x, u, *numpy_obs.unpack(flat))


@pytest.fixture(scope="module")
def runs():
    """Both co-simulations of each law on each window (the NumPy side costs seconds)."""
    system = sc.Spacecraft()
    out = {}
    for law in sc.LAWS:
        for t0 in WINDOWS:
            observer = sc.observer(system, law, warmup=WARMUP[t0], **PRIMAL)
            out[law, t0] = co_simulate(system, observer, t0)
    return system, out


def assert_observer_states_agree(jax_states, x_hat, wa, ws):
    """Each array within RTOL of its largest entry (jax_states: an ObserverState)."""
    for name, jax_value, numpy_value in (
        ("x_hat", jax_states.x_hat, x_hat),
        ("wa", jax_states.wa, wa),
        ("ws", jax_states.ws, ws),
    ):
        jax_value = np.asarray(jax_value)
        assert jax_value.shape == numpy_value.shape, name
        scale = np.abs(jax_value).max()
        assert scale > 0, name  # the estimate and both weight matrices really move
        np.testing.assert_allclose(numpy_value, jax_value, rtol=0, atol=RTOL * scale, err_msg=name)


@pytest.mark.parametrize("law", sc.LAWS)
@pytest.mark.parametrize("t0", WINDOWS)
def test_numpy_observer_reproduces_the_jax_co_simulation(runs, law, t0):
    _, results = runs
    traj, (t, x, u, x_hat, wa, ws) = results[law, t0]
    np.testing.assert_allclose(np.asarray(traj.t), t, rtol=1e-15)
    # the plants agree as in test_jax_simulator_matches_the_independent_numpy_loop
    np.testing.assert_allclose(np.asarray(traj.x), x, atol=1e-13)
    np.testing.assert_allclose(np.asarray(traj.u_cmd), u, atol=1e-13)
    assert_observer_states_agree(traj.observer, x_hat, wa, ws)
    if t0 > 0:
        assert np.abs(wa).max() > 1e-3 and np.abs(ws).max() > 1e-2  # faults are being learned
    # weights at sample k come from the steps at samples j < k, held while t_j + DT/2 < t0 + WARMUP
    held = np.asarray(traj.t) < t0 + WARMUP[t0] + DT / 2
    assert held.sum() < len(held)
    for w in (wa, ws, np.asarray(traj.observer.wa), np.asarray(traj.observer.ws)):
        assert not np.any(w[held]), "the weights moved during the warm-up"


def test_the_two_laws_differ_by_far_more_than_the_tolerance(runs):
    """The elastic-net inverse Hessian is exercised: mirror descent and gradient descent give
    clearly different weights on the same window."""
    _, results = runs
    wa = {law: results[law, WINDOWS[1]][1][4] for law in sc.LAWS}
    assert np.abs(wa["md"] - wa["gd"]).max() > 1e3 * RTOL * np.abs(wa["md"]).max()


def test_each_sample_takes_the_observers_substeps(runs):
    """One observer step from each of the first 10 samples of the md window at 20.5 s (the
    weights leave zero there, where the elastic-net law is stiff) with another number of RK4
    steps per sample than the case study's (1, or 3 if it uses 1; the windows above check
    its own): the NumPy step follows ``substeps``, and the two differ by far more than the
    tolerance (by up to 10 % of the weights' increment)."""
    if "substeps" not in inspect.signature(AdaptiveObserver).parameters:
        pytest.skip("this AdaptiveObserver has no substeps setting")
    system, results = runs
    traj = results["md", WINDOWS[1]][0]
    k = slice(0, 10)
    states = jax.tree.map(lambda a: a[k], traj.observer)
    t, y, u = traj.t[k], traj.y[k], traj.u_cmd[k]
    o = sc.observer(system, "md", **PRIMAL)
    fields = (
        "gain metric actuator_features sensor_features actuator_map sensor_map gamma_a "
        "gamma_s sigma_a sigma_s normalisation x_hat0"
    ).split()
    increments = {}
    for substeps in (o.substeps, 1 if o.substeps > 1 else 3):
        observer = AdaptiveObserver(**{f: getattr(o, f) for f in fields}, substeps=substeps)
        numpy_obs = reference_observer.NumpyObserver(observer)
        numpy_next = np.stack(
            [
                numpy_obs.step(
                    numpy_obs.pack(states.x_hat[i], states.wa[i], states.ws[i]),
                    np.asarray(y[i]),
                    np.asarray(u[i]),
                    DT,
                )
                for i in range(len(t))
            ]
        )
        if substeps != o.substeps:  # the case study's own is checked on the windows
            step = jax.jit(jax.vmap(lambda s, t_, y_, u_: observer.step(system, s, t_, y_, u_, DT)))
            assert_observer_states_agree(step(states, t, y, u), *numpy_obs.unpack(numpy_next))
        increments[substeps] = numpy_obs.unpack(numpy_next)[1] - np.asarray(states.wa)
    first, other = increments.values()
    assert np.abs(other - first).max() > 1e3 * RTOL * np.abs(first).max()


def test_numpy_observer_with_the_learned_features_reproduces_the_jax_co_simulation():
    """The shipped learned features (tanh MLPs of x_hat and u, re-evaluated at every RK4
    stage) in the window where every fault is active: the same tolerance."""
    system = sc.Spacecraft()
    observer = sc.observer(system, "md", "learned", warmup=0.0, **PRIMAL)
    traj, (t, x, u, x_hat, wa, ws) = co_simulate(system, observer, WINDOWS[1], horizon=0.2)
    np.testing.assert_allclose(np.asarray(traj.x), x, atol=1e-13)
    assert wa.shape[1:] == (observer.actuator_features.n_features, 4)
    assert_observer_states_agree(traj.observer, x_hat, wa, ws)
