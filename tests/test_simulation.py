"""The simulator: integrators, sampled-data convention, batching, recompilation, divergence."""

import math
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from helpers import LinearSystem, ModelCopy, OutputFeedback, ZeroController
from mirrorfdi import ConfigurationError, DivergenceError, ShapeError
from mirrorfdi.simulation import RK4, AbstractController, Euler, Noise, simulate
from mirrorfdi.simulation import _simulate as simulate_module
from mirrorfdi.systems import FaultProfile, FaultScenario, bias, sample_scenarios, sinusoid, step


def _integrate(integrator, fun, x0, t1, n):
    dt = t1 / n

    def body(k, x):
        return integrator.step(fun, k * dt, x, dt)

    return jax.lax.fori_loop(0, n, body, jnp.asarray(x0))


@pytest.mark.parametrize("integrator", [RK4(), Euler()], ids=["RK4", "Euler"])
def test_convergence_order_on_a_known_solution(integrator):
    # x' = x cos t has x(t) = x0 exp(sin t): time-varying, nonlinear in t.
    def fun(t, x):
        return x * jnp.cos(t)

    exact = math.exp(math.sin(2.0))
    errors = [abs(float(_integrate(integrator, fun, 1.0, 2.0, n)) - exact) for n in (20, 40, 80)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    # Observed order within 0.15 of the theoretical one at these step sizes.
    assert all(abs(o - integrator.order) < 0.15 for o in orders), orders


def test_rk4_traces_its_field_once_under_a_trace_and_computes_the_same_step():
    calls = []

    def fun(t, x):
        calls.append(t)
        return jnp.stack([x[1], -jnp.sin(x[0]) + jnp.cos(t)])

    x0, t0, dt = jnp.asarray([0.3, -0.2]), 0.4, 0.05
    eager = RK4().step(fun, t0, x0, dt)
    assert len(calls) == 4  # outside a trace each stage calls the field
    calls.clear()
    traced = jax.jit(lambda t, x: RK4().step(fun, t, x, dt))(t0, x0)
    assert len(calls) == 1  # one trace for the four stages (the call XLA inlines)
    # the four stages written out by hand, in the same order of operations
    h = 0.5 * dt
    k1 = fun(t0, x0)
    k2 = fun(t0 + h, x0 + h * k1)
    k3 = fun(t0 + h, x0 + h * k2)
    k4 = fun(t0 + dt, x0 + dt * k3)
    by_hand = x0 + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    # eager and compiled differ only by XLA's fusion of the arithmetic: a few roundings
    np.testing.assert_allclose(traced, by_hand, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(eager, by_hand)


def test_simulate_traces_its_sample_once_whatever_save_every(spacecraft_setup):
    # the recorded sample, the unrecorded ones and the final one are one traced function
    sc, system, controller, x0 = spacecraft_setup
    scenario = sc.scenario("B")
    traces = []

    class Counted(AbstractController):
        inner: AbstractController

        def __call__(self, t, y):
            traces.append(1)
            return self.inner(t, y)

    counted = Counted(controller)
    simulate_module._controller_output_shape(counted, system.n_outputs)  # the check's trace
    for every in (1, 5):
        traces.clear()
        simulate(system, counted, scenario, x0, dt=1e-3, n_steps=20, save_every=every)
        assert len(traces) == 1, every


def test_simulate_reproduces_the_matrix_exponential():
    a = np.array([[0.0, 1.0], [-4.0, -0.4]])
    sys = LinearSystem(a, np.zeros((2, 1)), np.eye(2), np.zeros((2, 0)))
    x0 = np.array([1.0, 0.0])
    traj = simulate(sys, ZeroController(1), FaultScenario.healthy(1, 0), x0, dt=0.01, n_steps=500)
    exact = np.stack([scipy.linalg.expm(a * t) @ x0 for t in np.asarray(traj.t)])
    # RK4 global error ~ C dt^4 T: 1e-8 here is 100x above what is observed.
    np.testing.assert_allclose(traj.x, exact, atol=1e-8)
    assert traj.t.shape == (501,) and float(traj.t[-1]) == pytest.approx(5.0)


def test_sampled_data_hold_is_exact_for_a_linear_plant():
    # With u held over each step, x_{k+1} = Ad x_k + Bd u_k exactly (zero-order hold).
    a = np.array([[0.0, 1.0], [-2.0, -0.5]])
    b = np.array([[0.0], [1.0]])
    k = np.array([[1.5, 0.7]])
    sys = LinearSystem(a, b, np.eye(2), np.zeros((2, 0)))
    dt, n = 0.01, 500
    traj = simulate(
        sys,
        OutputFeedback(jnp.asarray(k)),
        FaultScenario.healthy(1, 0),
        np.array([1.0, -0.5]),
        dt=dt,
        n_steps=n,
    )
    m = scipy.linalg.expm(np.block([[a, b], [np.zeros((1, 3))]]) * dt)
    ad, bd = m[:2, :2], m[:2, 2:]
    x = np.array([1.0, -0.5])
    # RK4 is the degree-4 Taylor polynomial of the step's exponential: local error about
    # (||A|| dt)^5 / 5! = 3e-11 per step here, at most 500 of them accumulate: 2e-8.
    for i in range(n):
        u = -k @ x
        np.testing.assert_allclose(traj.u_cmd[i], u, atol=2e-8)
        np.testing.assert_allclose(traj.x[i], x, atol=2e-8)
        x = ad @ x + bd @ u


def test_a_slower_control_loop_holds_its_command_exactly():
    # Control every 5th step: u_j = -K x_{5i} for j in [5i, 5i + 5), and over those steps the
    # plant is the exact hold x_{j+1} = Ad x_j + Bd u_j, as for a loop at every step.
    a = np.array([[0.0, 1.0], [-2.0, -0.5]])
    b = np.array([[0.0], [1.0]])
    k = np.array([[1.5, 0.7]])
    sys = LinearSystem(a, b, np.eye(2), np.zeros((2, 0)))
    dt, n, every = 0.01, 500, 5
    traj = simulate(
        sys,
        OutputFeedback(jnp.asarray(k)),
        FaultScenario.healthy(1, 0),
        np.array([1.0, -0.5]),
        dt=dt,
        n_steps=n,
        control_every=every,
        observer=ModelCopy(jnp.array([1.0, -0.5])),
    )
    m = scipy.linalg.expm(np.block([[a, b], [np.zeros((1, 3))]]) * dt)
    ad, bd = m[:2, :2], m[:2, 2:]
    x = np.array([1.0, -0.5])
    for i in range(n):
        if i % every == 0:
            u = -k @ x
        # the same RK4 bound as for the loop at every step (2e-8 over 500 steps)
        np.testing.assert_allclose(traj.u_cmd[i], u, atol=2e-8)
        np.testing.assert_allclose(traj.x[i], x, atol=2e-8)
        x = ad @ x + bd @ u
    held = np.asarray(traj.u_cmd).reshape(-1)[: n // every * every].reshape(-1, every)
    assert (held == held[:, :1]).all()  # held to the bit
    # the observer integrates with the same held command: it copies the plant to rounding
    np.testing.assert_allclose(traj.observer, traj.x, atol=1e-13)
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="control_every must be a positive int"):
            simulate(
                sys, OutputFeedback(jnp.asarray(k)), FaultScenario.healthy(1, 0),
                np.array([1.0, -0.5]), dt=dt, n_steps=n, control_every=bad,
            )  # fmt: skip


def test_observer_slot_sees_the_same_held_input(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup
    traj = simulate(
        system,
        controller,
        sc.scenario("nominal"),
        x0,
        dt=1e-3,
        n_steps=2000,
        observer=ModelCopy(x0),
    )
    # Same model, same held u, same start: identical to rounding at every sample.
    np.testing.assert_allclose(traj.observer, traj.x, atol=1e-13)


def test_fault_signals_and_applied_input(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup
    scenario = FaultScenario.build(
        4,
        3,
        effectiveness={1: sc.loss_of_effectiveness(0.25, 2.0, 5.0)},
        actuator_bias={3: bias(0.01, 3.0, 4.0)},
        sensor={0: sinusoid(0.02, 2.0, 1.0, 6.0)},
    )
    traj = simulate(system, controller, scenario, x0, dt=1e-3, n_steps=7000)
    t, u, ua = np.asarray(traj.t), np.asarray(traj.u_cmd), np.asarray(traj.u_applied)
    inside = (t >= 2.0) & (t <= 5.0)
    np.testing.assert_allclose(ua[inside, 1], 0.25 * u[inside, 1], rtol=1e-14)
    np.testing.assert_array_equal(ua[~inside, 1], u[~inside, 1])
    in_bias = (t >= 3.0) & (t <= 4.0)
    np.testing.assert_allclose(ua[in_bias, 3], u[in_bias, 3] + 0.01, rtol=1e-14)
    np.testing.assert_array_equal(ua[~in_bias, 3], u[~in_bias, 3])
    np.testing.assert_allclose(traj.fa, ua - u, atol=1e-16)
    np.testing.assert_allclose(traj.eta[:, 1], np.where(inside, 0.25, 1.0))
    fs = np.where((t >= 1) & (t <= 6), 0.02 * np.sin(2.0 * (t - 1.0)), 0.0)
    np.testing.assert_allclose(traj.fs[:, 0], fs, atol=1e-15)
    np.testing.assert_allclose(traj.y[:, 0], traj.x[:, 0] + fs, atol=1e-15)


def test_batch_is_the_vmap_of_single_runs(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup
    scenarios = sample_scenarios(11, 3, 4, 3, 3.0, sc.fault_distribution())
    keys = jax.random.split(jax.random.key(5), 3)
    noise = sc.measurement_noise(1e-4, 1e-4)

    def run(scenario, key):
        return simulate(
            system,
            controller,
            scenario,
            x0,
            dt=1e-3,
            n_steps=3000,
            noise=noise,
            key=key,
            save_every=10,
        )

    batch = eqx.filter_vmap(run)(scenarios, keys)
    assert batch.x.shape == (3, 301, 6)
    for i in range(3):
        one = run(jax.tree.map(lambda a: a[i], scenarios), keys[i])
        for name in ("x", "y", "u_cmd", "u_applied", "eta", "fa", "fs"):
            np.testing.assert_allclose(
                getattr(batch[i], name), getattr(one, name), rtol=1e-12, atol=1e-15
            )


def test_save_every_keeps_exactly_the_decimated_samples(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup
    full = simulate(system, controller, sc.scenario("B"), x0, dt=1e-3, n_steps=30000)
    coarse = simulate(
        system, controller, sc.scenario("B"), x0, dt=1e-3, n_steps=30000, save_every=100
    )
    for name in ("t", "x", "y", "u_cmd", "eta", "fs"):
        np.testing.assert_array_equal(getattr(coarse, name), getattr(full, name)[::100])


def test_noise_is_keyed_and_has_the_requested_std(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup
    noise = sc.measurement_noise(1e-3, 2e-3)

    def run(key):
        return simulate(
            system,
            controller,
            sc.scenario("nominal"),
            x0,
            dt=1e-3,
            n_steps=20000,
            noise=noise,
            key=key,
        )

    a, b, c = run(jax.random.key(1)), run(jax.random.key(1)), run(jax.random.key(2))
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    v = np.asarray(a.y - a.x)
    # std of 20001 samples: relative standard error 0.5%; 3% is > 5 standard errors.
    np.testing.assert_allclose(v.std(0), [1e-3] * 3 + [2e-3] * 3, rtol=0.03)
    assert abs(np.corrcoef(v[:-1, 0], v[1:, 0])[0, 1]) < 0.03  # white


def test_new_numeric_values_do_not_recompile(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup

    def scen(eta, amp, start):
        return FaultScenario.build(
            4,
            3,
            effectiveness={1: sc.loss_of_effectiveness(eta, start, 50.0)},
            sensor={0: sinusoid(amp, 2.0, start, 50.0)},
        )

    def run(dt, ctrl, scenario, std):
        return simulate(
            system,
            ctrl,
            scenario,
            x0,
            dt=dt,
            n_steps=200,
            noise=sc.measurement_noise(std, std),
            key=jax.random.key(0),
        )

    run(1e-3, controller, scen(0.5, 0.01, 0.05), 1e-4)
    before = simulate_module._TRACE_COUNT
    run(2e-3, controller, scen(0.3, 0.02, 0.1), 1e-3)
    run(
        5e-4,
        sc.AttitudePD(system, kp=(1.0, 2.0, 3.0), kd=(4.0, 5.0, 6.0)),
        scen(0.9, 0.03, 0.02),
        0.0,
    )
    run(1e-3, controller, scen(0.1, 0.0, 0.0), 2e-4)
    assert simulate_module._TRACE_COUNT == before
    # ...whereas a new static value (the number of steps) does compile again.
    simulate(
        system,
        controller,
        scen(0.5, 0.01, 0.05),
        x0,
        dt=1e-3,
        n_steps=201,
        noise=sc.measurement_noise(1e-4, 1e-4),
        key=jax.random.key(0),
    )
    assert simulate_module._TRACE_COUNT == before + 1


def test_scenarios_of_one_structure_share_one_compiled_program(spacecraft_setup, monkeypatch):
    sc, system, controller, x0 = spacecraft_setup
    drawn = sample_scenarios(3, 2, 4, 3, 1.0, sc.fault_distribution())
    scenarios = {
        "nominal": sc.scenario("nominal"),
        "A": sc.scenario("A"),
        "B": sc.scenario("B"),
        "drawn": jax.tree.map(lambda a: a[0], drawn),
    }
    # The uniform form is the same scenario: equal values and flags, healthy channels
    # exactly zero, at times inside, at the edges of and outside every window.
    t = jnp.asarray([-1e9, 0.0, 9.999, 10.0, 20.0, 35.0, 35.001, 50.0, 55.0, 1e9])
    for scen in scenarios.values():
        uni = scen.uniform()
        for fn in ("eta", "bias", "fs", "actuator_active", "sensor_active"):
            np.testing.assert_array_equal(
                jax.vmap(getattr(uni, fn))(t), jax.vmap(getattr(scen, fn))(t), err_msg=fn
            )
    healthy = FaultScenario.build(4, 3, effectiveness={0: FaultProfile.healthy()})
    assert not bool(jnp.any(jax.vmap(healthy.actuator_active)(t)))
    np.testing.assert_array_equal(jax.vmap(healthy.eta)(t), np.ones((t.size, 4)))

    def run(scen):  # 15.7 s: A's and B's faults, and all drawn ones, act
        return simulate(system, controller, scen, x0, dt=0.1, n_steps=157).raise_if_diverged()

    before = simulate_module._TRACE_COUNT
    runs = {name: run(scen) for name, scen in scenarios.items()}
    assert simulate_module._TRACE_COUNT == before + 1  # 157 steps of 0.1 s: new here
    # Each run is, bit for bit, the one its scenario's own program gives.
    with monkeypatch.context() as m:
        m.setattr(FaultScenario, "uniform", lambda self: self)
        for name, scen in scenarios.items():
            own = run(scen)
            for field in ("x", "y", "u_cmd", "eta", "fa", "fs"):
                np.testing.assert_array_equal(
                    getattr(runs[name], field), getattr(own, field), err_msg=f"{name} {field}"
                )
    assert simulate_module._TRACE_COUNT == before + 4  # nominal, A, B; drawn is uniform
    assert not np.array_equal(runs["B"].fs, runs["nominal"].fs)


class Unstable(LinearSystem):
    pass


def test_divergence_is_reported_not_returned_silently():
    sys = Unstable(np.array([[1.0]]), np.zeros((1, 1)), np.eye(1), np.zeros((1, 0)))
    traj = simulate(
        sys,
        ZeroController(1),
        FaultScenario.healthy(1, 0),
        np.array([1.0]),
        dt=0.01,
        n_steps=2000,
        blowup=1e3,
    )
    # exp(t) passes 1e3 at t = ln(1000) = 6.908 s
    step_index = int(traj.diverged_step)
    assert abs(step_index * 0.01 - math.log(1e3)) < 0.011
    assert not bool(traj.ok)
    with pytest.raises(DivergenceError, match=r"t = 6.9\d* s"):
        traj.raise_if_diverged()

    from mirrorfdi.plots import trajectory_plot

    with pytest.raises(DivergenceError):
        trajectory_plot(traj, sys)


class NaNAfterOne(LinearSystem):
    def f(self, x):
        return jnp.where(x[0] > 1.5, jnp.nan, 1.0) * jnp.ones_like(x)


def test_nan_is_reported_with_its_time():
    sys = NaNAfterOne(np.zeros((1, 1)), np.zeros((1, 1)), np.eye(1), np.zeros((1, 0)))
    traj = simulate(
        sys, ZeroController(1), FaultScenario.healthy(1, 0), np.array([1.0]), dt=0.01, n_steps=200
    )
    # x = 1 + t crosses 1.5 at t = 0.5; the first non-finite state follows the next step.
    assert 0.5 <= int(traj.diverged_step) * 0.01 <= 0.53
    with pytest.raises(DivergenceError):
        traj.raise_if_diverged()


@pytest.mark.parametrize(
    "save_every, n_steps, diverged",
    [(1, 2, -1), (1, 3, 3), (2, 2, -1), (2, 4, 3), (2, 6, 3)],
)
def test_a_divergence_counts_up_to_the_last_sample_and_not_in_the_step_after_it(
    save_every, n_steps, diverged
):
    """x = 1 + t turns non-finite in the step from x = 1.4 (its last RK4 stage is at 1.6):
    at k = 3 with dt = 0.2. The step after the last sample is integrated and discarded, so
    its NaN is not the run's."""
    sys = NaNAfterOne(np.zeros((1, 1)), np.zeros((1, 1)), np.eye(1), np.zeros((1, 0)))
    traj = simulate(
        sys,
        ZeroController(1),
        FaultScenario.healthy(1, 0),
        np.array([1.0]),
        dt=0.2,
        n_steps=n_steps,
        save_every=save_every,
    )
    assert int(traj.diverged_step) == diverged
    assert traj.x.shape == (n_steps // save_every + 1, 1)
    finite = np.isfinite(np.asarray(traj.x[:, 0]))
    np.testing.assert_array_equal(finite, np.arange(finite.size) * save_every < 3)


def test_batch_divergence_names_the_runs():
    sys = LinearSystem(np.array([[1.0]]), np.zeros((1, 1)), np.eye(1), np.zeros((1, 0)))
    x0s = jnp.array([[1e-6], [1.0], [1e-6]])

    def run(x0):
        return simulate(
            sys,
            ZeroController(1),
            FaultScenario.healthy(1, 0),
            x0,
            dt=0.01,
            n_steps=800,
            blowup=1e3,
        )

    batch = jax.vmap(run)(x0s)
    np.testing.assert_array_equal(np.asarray(batch.ok), [True, False, True])
    with pytest.raises(DivergenceError, match="run 1 at"):
        batch.raise_if_diverged()


def test_bad_arguments_raise_before_any_work(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup
    scen = sc.scenario("A")
    kw = dict(dt=1e-3, n_steps=10)
    with pytest.raises(ShapeError, match=r"x0 must have shape \(6,\), got shape \(5,\)"):
        simulate(system, controller, scen, x0[:5], **kw)
    with pytest.raises(ShapeError, match="the scenario has 2 actuator"):
        simulate(system, controller, FaultScenario.healthy(2, 3), x0, **kw)
    with pytest.raises(ShapeError, match=r"ZeroController\(t, y\) must have shape \(4,\)"):
        simulate(system, ZeroController(3), scen, x0, **kw)
    with pytest.raises(ValueError, match="PRNG key"):
        simulate(system, controller, scen, x0, noise=sc.measurement_noise(), **kw)
    with pytest.raises(ShapeError, match=r"noise.measurement_std must have shape \(6,\)"):
        simulate(
            system,
            controller,
            scen,
            x0,
            noise=Noise(jnp.ones(3), jnp.zeros(6)),
            key=jax.random.key(0),
            **kw,
        )
    with pytest.raises(ConfigurationError, match="divides n_steps=10"):
        simulate(system, controller, scen, x0, dt=1e-3, n_steps=10, save_every=3)
    with pytest.raises(ValueError, match="positive step"):
        simulate(system, controller, scen, x0, dt=-1e-3, n_steps=10)
    with pytest.raises(ValueError, match="n_steps must be a positive int"):
        simulate(system, controller, scen, x0, dt=1e-3, n_steps=10.0)
    with pytest.raises(TypeError, match="FaultScenario"):
        simulate(system, controller, None, x0, **kw)
    with pytest.raises(TypeError, match="AbstractController"):
        simulate(system, lambda t, y: y, scen, x0, **kw)


def test_simulate_refuses_32_bit_mode():
    code = (
        "import jax.numpy as jnp\n"
        "from mirrorfdi.casestudies import spacecraft as sc\n"
        "from mirrorfdi.simulation import simulate\n"
        "s = sc.Spacecraft()\n"
        "try:\n"
        "    simulate(s, sc.AttitudePD(s), sc.scenario('A'), sc.initial_state(s), dt=1e-3,"
        " n_steps=5)\n"
        "except RuntimeError as e:\n"
        "    print('refused:', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "refused:" in out.stdout and "enable_x64" in out.stdout


def test_importing_mirrorfdi_changes_no_jax_setting():
    code = (
        "import jax, mirrorfdi, mirrorfdi.cli, mirrorfdi.casestudies.spacecraft\n"
        "print(jax.config.jax_enable_x64)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_step_and_bias_helpers_are_not_confused():
    assert float(step(1.0, 0.0, 1.0)(0.5)) == float(bias(1.0, 0.0, 1.0)(0.5)) == 1.0


def test_vmap_over_step_size_and_gains(spacecraft_setup):
    sc, system, controller, x0 = spacecraft_setup
    dts = jnp.array([1e-3, 2e-3])
    kps = jnp.array([[22.5, 18.0, 15.0], [10.0, 10.0, 10.0]])

    def run(dt, kp):
        ctrl = eqx.tree_at(lambda c: c.kp, controller, kp)
        return simulate(system, ctrl, sc.scenario("A"), x0, dt=dt, n_steps=500)

    batch = jax.vmap(run)(dts, kps)
    for i in range(2):
        np.testing.assert_allclose(batch.x[i], run(float(dts[i]), kps[i]).x, rtol=1e-12)
    np.testing.assert_allclose(batch.t[:, -1], [0.5, 1.0])
