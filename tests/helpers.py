"""Small models with known answers, and other helpers shared by the tests."""

import equinox as eqx
import jax.numpy as jnp

from mirrorfdi.simulation import AbstractController, AbstractObserver
from mirrorfdi.systems import AbstractControlAffineSystem


class LinearSystem(AbstractControlAffineSystem):
    """x' = A x + B u + G fa, y = C x + E fs: every answer is a matrix product."""

    a: jnp.ndarray
    b: jnp.ndarray
    c: jnp.ndarray
    e: jnp.ndarray
    actuator_fault_inputs: tuple[int, ...] = eqx.field(static=True)

    def __init__(self, a, b, c, e, actuator_fault_inputs=None):
        self.a, self.b, self.c, self.e = (jnp.asarray(m, dtype=float) for m in (a, b, c, e))
        m = self.b.shape[1]
        self.actuator_fault_inputs = (
            tuple(range(m)) if actuator_fault_inputs is None else tuple(actuator_fault_inputs)
        )

    @property
    def n_states(self):
        return self.a.shape[0]

    @property
    def n_inputs(self):
        return self.b.shape[1]

    @property
    def n_outputs(self):
        return self.c.shape[0]

    @property
    def n_sensor_faults(self):
        return self.e.shape[1]

    @property
    def state_names(self):
        return tuple(f"x{i}" for i in range(self.n_states))

    @property
    def input_names(self):
        return tuple(f"u{i}" for i in range(self.n_inputs))

    @property
    def output_names(self):
        return tuple(f"y{i}" for i in range(self.n_outputs))

    @property
    def sensor_fault_names(self):
        return tuple(f"s{i}" for i in range(self.n_sensor_faults))

    def f(self, x):
        return self.a @ x

    def g(self, x):
        del x
        return self.b

    def h(self, x):
        return self.c @ x

    def actuator_fault_map(self, x):
        return self.b[:, list(self.actuator_fault_inputs)]

    def sensor_fault_matrix(self):
        return self.e


class ZeroController(AbstractController):
    n_inputs: int = eqx.field(static=True)

    def __call__(self, t, y):
        del t
        return jnp.zeros(self.n_inputs, dtype=y.dtype)


class OutputFeedback(AbstractController):
    """u = -K y."""

    k: jnp.ndarray

    def __call__(self, t, y):
        del t
        return -self.k @ y


class ModelCopy(AbstractObserver):
    """Integrates the fault-free model with the measured input, from a given state.

    Without faults or noise and started on the plant's state it must reproduce the plant.
    """

    x_hat0: jnp.ndarray

    def init(self, system, t0):
        del system, t0
        return self.x_hat0

    def step(self, system, state, t, y, u, dt):
        del t, y
        from mirrorfdi.simulation import RK4

        zero = jnp.zeros(system.n_actuator_faults, dtype=state.dtype)
        return RK4().step(lambda _t, x: system.dynamics(x, u, zero), 0.0, state, dt)


def cli_said(result) -> str:
    """What a CLI run reported (its exception and output), with rich's box borders and line
    wrapping undone, so that a message can be matched as one line."""
    return " ".join((str(result.exception) + result.output).replace("│", " ").split())


def learned_observer_run(n_steps: int = 1200, save_every: int = 40):
    """``run(key)``: Scenario B with the case study's learned MD observer (past its 1 s
    warm-up at the default 1200 samples), measurement noise of 1e-4 drawn from ``key``; a
    function of the key alone, so that a batch of keys is a batch of runs."""
    from mirrorfdi.casestudies import spacecraft as sc
    from mirrorfdi.casestudies.spacecraft import _reproduce as rep
    from mirrorfdi.simulation import simulate

    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    observer = rep.method_observer(system, "md")
    noise = sc.measurement_noise(1e-4, 1e-4, system=system)
    x0 = sc.initial_state(system, controller.reference)

    def run(key):
        return simulate(system, controller, sc.scenario("B"), x0, dt=1e-3, n_steps=n_steps,
                        noise=noise, key=key, observer=observer, save_every=save_every)

    return run


class ToyChunk:
    """Rows that depend on the run id only, as a campaign's do; run ``fail`` raises, and a
    chunk takes ``pause`` seconds. Picklable: executors ship it to other processes."""

    def __init__(self, fail: int | None = None, pause: float = 0.0):
        self.fail, self.pause = fail, pause

    def __call__(self, ids):
        import math
        import time

        from mirrorfdi.campaign import RunFailed

        time.sleep(self.pause)
        rows = []
        for i in ids:
            if i == self.fail:
                raise RunFailed(i, "fault", "ValueError: no such wheel", "Traceback ...")
            rows.append({"run": i, "value": math.sin(i) * 1e-3, "label": f"r{i}"})
        return rows


#: The source of a module written as a user would, never imported by the package: x1' = -a x1
#: + b (u + fa), x2' = a x1 - c x2, y = x + fs; u = k (r - y1) + A sin(t / 2), two tanks in a
#: row, linear (so that its output map is a matrix written by hand), the pump's command
#: excited so that a loss and a bias differ. The case-file tests write it next to a case.
TWO_TANKS_MODULE = """
import jax.numpy as jnp

from mirrorfdi.simulation import AbstractController
from mirrorfdi.systems import AbstractControlAffineSystem


class TwoTanks(AbstractControlAffineSystem):
    a: float
    b: float
    c: float
    n_states = 2
    n_inputs = 1
    n_outputs = 2
    actuator_fault_inputs = (0,)
    n_sensor_faults = 2
    state_names = ("x1", "x2")
    input_names = ("pump",)
    output_names = ("level_1", "level_2")
    sensor_fault_names = ("sensor 1", "sensor 2")

    def __init__(self, a=0.5, b=2.0, c=0.25):
        self.a, self.b, self.c = a, b, c

    def f(self, x):
        return jnp.stack([-self.a * x[0], self.a * x[0] - self.c * x[1]])

    def g(self, x):
        return jnp.stack([self.b + 0.0 * x[0], 0.0 * x[0]])[:, None]

    def h(self, x):
        return x

    def actuator_fault_map(self, x):
        return self.g(x)

    def sensor_fault_matrix(self):
        return jnp.eye(2)


class Hold(AbstractController):
    gain: float
    target: float
    amplitude: float

    def __init__(self, model, gain=1.0, target=1.0, amplitude=0.25):
        self.gain, self.target, self.amplitude = gain, target, amplitude

    def __call__(self, t, y):
        return jnp.atleast_1d(self.gain * (self.target - y[0]) + self.amplitude * jnp.sin(0.5 * t))
"""
