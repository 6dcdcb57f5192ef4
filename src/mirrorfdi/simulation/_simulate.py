"""Closed-loop simulation: one function, one run; batches come from `vmap` outside it."""

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from .._core.errors import ConfigurationError, ShapeError, shape_error
from .._core.precision import require_x64
from .._core.types import ScalarLike, State
from ..systems import AbstractControlAffineSystem, FaultScenario, validate_system
from ..systems._base import structure_signature
from ._integrators import RK4, AbstractIntegrator
from ._interfaces import AbstractController, AbstractObserver, Noise
from ._trajectory import Trajectory

# Incremented each time `_simulate` is traced (a Python side effect runs only while tracing),
# so tests can prove that new numeric values reuse the compiled program.
_TRACE_COUNT = 0


def _concrete_float(value) -> float | None:
    """``float(value)``, or ``None`` when it is traced (under an outer jit or vmap)."""
    try:
        return float(value)
    except jax.errors.ConcretizationTypeError:
        return None


# Output shapes of controllers by structure: tracing one costs milliseconds per call.
_CONTROLLER_SHAPES: dict = {}


def _controller_output_shape(controller, n_outputs: int) -> tuple:
    """Shape of ``controller(t, y)``, traced once per controller structure."""
    key = (structure_signature(controller), n_outputs)
    try:
        return _CONTROLLER_SHAPES[key]
    except TypeError:  # an unhashable static field: trace every time
        key = None
    except KeyError:
        pass
    y = jax.ShapeDtypeStruct((n_outputs,), jnp.result_type(float))
    t = jax.ShapeDtypeStruct((), jnp.result_type(float))
    shape = tuple(jax.eval_shape(controller, t, y).shape)
    if key is not None:
        if len(_CONTROLLER_SHAPES) > 1024:
            _CONTROLLER_SHAPES.clear()
        _CONTROLLER_SHAPES[key] = shape
    return shape


def _validate(
    system, controller, scenario, x0, dt, n_steps, save_every, noise, key, observer, control_every
):
    validate_system(system)
    if not isinstance(controller, AbstractController):
        raise TypeError(
            f"controller must be an AbstractController, got {type(controller).__name__}."
        )
    if not isinstance(scenario, FaultScenario):
        raise TypeError(f"scenario must be a FaultScenario, got {type(scenario).__name__}.")
    if observer is not None and not isinstance(observer, AbstractObserver):
        raise TypeError(f"observer must be an AbstractObserver, got {type(observer).__name__}.")
    if (scenario.n_actuator_faults, scenario.n_sensor_faults) != (
        system.n_actuator_faults,
        system.n_sensor_faults,
    ):
        raise ShapeError(
            f"the scenario has {scenario.n_actuator_faults} actuator and "
            f"{scenario.n_sensor_faults} sensor channels, the system "
            f"{system.n_actuator_faults} and {system.n_sensor_faults}."
        )
    if jnp.shape(x0) != (system.n_states,):
        raise shape_error("x0", (system.n_states,), jnp.shape(x0))
    if jnp.shape(dt) != ():
        raise shape_error("dt", (), jnp.shape(dt))
    dt_value = _concrete_float(dt)
    if dt_value is not None and not dt_value > 0:
        raise ValueError(f"dt must be a positive step in seconds, got {dt_value}.")
    if not isinstance(n_steps, int) or isinstance(n_steps, bool) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive int, got {n_steps!r}.")
    if not isinstance(save_every, int) or save_every < 1 or n_steps % save_every:
        raise ConfigurationError(
            f"save_every must be a positive int that divides n_steps={n_steps}, got {save_every!r}."
        )
    if not isinstance(control_every, int) or isinstance(control_every, bool) or control_every < 1:
        raise ValueError(f"control_every must be a positive int, got {control_every!r}.")
    u_shape = _controller_output_shape(controller, system.n_outputs)
    if tuple(u_shape) != (system.n_inputs,):
        raise shape_error(f"{type(controller).__name__}(t, y)", (system.n_inputs,), u_shape)
    if noise is not None:
        if not isinstance(noise, Noise):
            raise TypeError(f"noise must be a Noise, got {type(noise).__name__}.")
        if jnp.shape(noise.measurement_std) != (system.n_outputs,):
            raise shape_error(
                "noise.measurement_std", (system.n_outputs,), jnp.shape(noise.measurement_std)
            )
        if jnp.shape(noise.process_std) != (system.n_states,):
            raise shape_error("noise.process_std", (system.n_states,), jnp.shape(noise.process_std))
        if key is None:
            raise ValueError("noise needs a PRNG key: pass key=jax.random.key(seed).")


def simulate(
    system: AbstractControlAffineSystem,
    controller: AbstractController,
    scenario: FaultScenario,
    x0: State,
    *,
    dt: ScalarLike,
    n_steps: int,
    t0: ScalarLike = 0.0,
    noise: Noise | None = None,
    key: jax.Array | None = None,
    observer: AbstractObserver | None = None,
    integrator: AbstractIntegrator = RK4(),
    save_every: int = 1,
    control_every: int = 1,
    blowup: ScalarLike = 1e6,
) -> Trajectory:
    r"""Simulate the faulty closed loop with the sampled-data convention.

    At each sample $t_k = t_0 + k\,dt$, $k = 0, \dots, n$:

    1. measure $y_k = h(x_k) + E f_s(t_k) + v_k$ ($v_k$ from ``noise``);
    2. command $u_k$ = ``controller(t_k, y_k)`` on every ``control_every``-th sample
       ($k$ a multiple of it), else hold $u_k = u_{k-1}$: a control loop slower than the
       integration step, with a zero-order hold;
    3. form $f_{a,k} = (\eta(t_k) - 1)\,u_k + b(t_k)$, so the actuators deliver
       $\eta(t_k) u_k + b(t_k)$;
    4. hold $u_k$, $f_{a,k}$ and the process disturbance $d_k$ over $[t_k, t_k + dt)$ and
       integrate $\dot x = f(x) + g(x)u_k + G_f(x) f_{a,k} + d_k$ with ``integrator``;
    5. step the ``observer`` (if any) with the same $y_k$ and $u_k$.

    Records every ``save_every``-th sample, $n/\text{save\_every} + 1$ in all (the first at
    $t_0$, the last at $t_0 + n\,dt$). A state that becomes non-finite or exceeds ``blowup``
    in absolute value marks the run as diverged (`Trajectory.diverged_step`); call
    `Trajectory.raise_if_diverged` before using an eagerly computed result.

    **Arguments:**

    - ``x0``: initial state, shape (n_states,).
    - ``dt``: step (s). Numeric values (``dt``, ``t0``, ``blowup``, gains, fault sizes) are
      traced, so changing them does not recompile; ``n_steps`` and ``save_every`` are static.
    - ``key``: PRNG key, required with ``noise``; split once per step.
    - ``scenario``: its fault windows and sizes are data too: scenarios whose channels all
      hold a plain `FaultProfile` or ``None`` (healthy) share one compiled program
      (`FaultScenario.uniform`).
    - ``control_every``: the control period in steps (static), e.g. 10 for a 100 Hz loop
      at ``dt`` = 1 ms. The plant, the observer and the record see the held command.

    **Raises** `ShapeError` on wrong shapes, before any work is done.
    """
    require_x64("mirrorfdi.simulation.simulate")
    x0 = jnp.asarray(x0, dtype=float)
    dt = jnp.asarray(dt, dtype=float)
    _validate(
        system,
        controller,
        scenario,
        x0,
        dt,
        n_steps,
        save_every,
        noise,
        key,
        observer,
        control_every,
    )
    if key is None:
        key = jax.random.key(0)  # unused without noise, but keeps one program shape
    return _simulate(
        system,
        controller,
        scenario.uniform(),  # nominal, A, B and random draws: one compiled program
        x0,
        dt,
        jnp.asarray(t0, dtype=float),
        key,
        noise,
        observer,
        integrator,
        jnp.asarray(blowup, dtype=float),
        n_steps,
        save_every,
        control_every,
    )


@eqx.filter_jit
def _simulate(
    system,
    controller,
    scenario,
    x0,
    dt,
    t0,
    key,
    noise,
    observer,
    integrator,
    blowup,
    n_steps,
    save_every,
    control_every=1,
):
    global _TRACE_COUNT
    _TRACE_COUNT += 1
    obs0 = None if observer is None else observer.init(system, t0)

    n, p = system.n_states, system.n_outputs

    def sample_and_step(carry):
        x, obs, k, diverged, key, u_held = carry
        if noise is not None:
            key, k_meas, k_proc = jax.random.split(key, 3)
        t = t0 + k * dt
        y = system.output(x, scenario.fs(t))
        if noise is not None:
            y = y + noise.measurement_std * jax.random.normal(k_meas, y.shape, y.dtype)
        u = controller(t, y)
        if control_every > 1:  # static: a loop that commands every step computes as before
            u = jnp.where(k % control_every == 0, u, u_held)
        fa = system.actuator_fault_signal(u, scenario.eta(t), scenario.bias(t))
        d = None
        if noise is not None:
            d = noise.process_std * jax.random.normal(k_proc, x.shape, x.dtype)
        x_next = integrator.step(lambda _t, x_: system.dynamics(x_, u, fa, d), t, x, dt)
        obs_next = None if observer is None else observer.step(system, obs, t, y, u, dt)
        bad = ~jnp.all(jnp.isfinite(x_next)) | jnp.any(jnp.abs(x_next) > blowup)
        diverged = jnp.where((diverged < 0) & bad, k + 1, diverged)
        # One concatenated record per step: on CPU every recorded array costs a separate
        # update per step, and the fault signals are cheaper to recompute afterwards.
        record = (jnp.concatenate([x, y, u]), obs)
        return (x_next, obs_next, k + 1, diverged, key, u), record

    # traced once for its three calls below (a call XLA inlines: the same program)
    sample_and_step = jax.jit(sample_and_step)

    def chunk(carry, _):
        carry, record = sample_and_step(carry)
        carry = lax.fori_loop(0, save_every - 1, lambda _, c: sample_and_step(c)[0], carry)
        return carry, record

    diverged0 = jnp.where(jnp.all(jnp.isfinite(x0)) & jnp.all(jnp.abs(x0) <= blowup), -1, 0)
    u0 = jnp.zeros(system.n_inputs, dtype=x0.dtype)  # replaced at k = 0, which always commands
    carry0 = (x0, obs0, jnp.asarray(0), diverged0, key, u0)
    n_records = n_steps // save_every
    carry, records = lax.scan(chunk, carry0, None, length=n_records)
    diverged = carry[3]
    # The final sample is measured like the others; the step it would integrate is discarded.
    _, last = sample_and_step(carry)
    xyu, obs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), records, last)
    t = t0 + dt * (save_every * jnp.arange(n_records + 1))
    x, y, u = xyu[:, :n], xyu[:, n : n + p], xyu[:, n + p :]
    eta, fs = jax.vmap(scenario.eta)(t), jax.vmap(scenario.fs)(t)
    fa = jax.vmap(system.actuator_fault_signal)(u, eta, jax.vmap(scenario.bias)(t))
    return Trajectory(
        t=t,
        x=x,
        y=y,
        u_cmd=u,
        u_applied=jax.vmap(system.applied_input)(u, fa),
        eta=eta,
        fa=fa,
        fs=fs,
        observer=obs,
        diverged_step=diverged,
        dt=dt,
    )
