"""The system class every analysis, simulation and estimator works on."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.errors import ShapeError, shape_error
from .._core.numerics import matvec
from .._core.types import ActuatorFault, Input, Output, SensorFault, State


class AbstractControlAffineSystem(eqx.Module):
    r"""A control-affine model with actuator and sensor fault channels.

    $$\dot x = f(x) + g(x)\,u + G_f(x)\,f_a + d, \qquad y = h(x) + E\,f_s,$$

    with $x \in \mathbb{R}^n$, $u \in \mathbb{R}^m$, $y \in \mathbb{R}^p$, actuator fault
    signals $f_a \in \mathbb{R}^{q_a}$ entering along the columns of $G_f(x)$ and sensor fault
    signals $f_s \in \mathbb{R}^{q_s}$ along the columns of the constant matrix $E$.

    Actuator channel $i$ is tied to input $k_i$ = ``actuator_fault_inputs[i]``: a loss of
    effectiveness $\eta_i$ and an additive bias $b_i$ on that input make
    $f_{a,i} = (\eta_i - 1)\,u_{k_i} + b_i$. With $G_{f,i} = g_{k_i}$ (the usual choice, and the
    case study's) this is exactly the plant driven by the faulty input.

    Subclasses implement `f`, `g`, `h`, `actuator_fault_map` and `sensor_fault_matrix`, and
    declare the dimensions and channel names as fields or properties. Everything else (the
    faulty dynamics, the measured output, the fault signal) is derived here once and used by
    every layer. Call `validate_system` once at an API boundary to check all shapes.
    """

    n_states: eqx.AbstractVar[int]
    n_inputs: eqx.AbstractVar[int]
    n_outputs: eqx.AbstractVar[int]
    actuator_fault_inputs: eqx.AbstractVar[tuple[int, ...]]
    n_sensor_faults: eqx.AbstractVar[int]
    state_names: eqx.AbstractVar[tuple[str, ...]]
    input_names: eqx.AbstractVar[tuple[str, ...]]
    output_names: eqx.AbstractVar[tuple[str, ...]]
    sensor_fault_names: eqx.AbstractVar[tuple[str, ...]]

    @abc.abstractmethod
    def f(self, x: State) -> State:
        """Drift vector field $f(x)$, shape (n_states,)."""

    @abc.abstractmethod
    def g(self, x: State) -> Float[Array, "n_states n_inputs"]:
        """Input matrix $g(x)$, shape (n_states, n_inputs)."""

    @abc.abstractmethod
    def h(self, x: State) -> Output:
        """Fault-free output map $h(x)$, shape (n_outputs,)."""

    @abc.abstractmethod
    def actuator_fault_map(self, x: State) -> Float[Array, "n_states n_actuator_faults"]:
        """Actuator fault signatures $G_f(x)$, one column per channel."""

    @abc.abstractmethod
    def sensor_fault_matrix(self) -> Float[Array, "n_outputs n_sensor_faults"]:
        """Constant sensor fault matrix $E$, one column per channel."""

    @property
    def n_actuator_faults(self) -> int:
        """$q_a$, the number of actuator fault channels."""
        return len(self.actuator_fault_inputs)

    @property
    def actuator_fault_names(self) -> tuple[str, ...]:
        """Channel names: the names of the inputs the channels act on."""
        return tuple(self.input_names[k] for k in self.actuator_fault_inputs)

    def input_field(self, x: State, u: Input) -> State:
        r"""$g(x)\,u$. A model may override it with a closed form that never builds $g(x)$,
        for speed only: `check_model_products` must hold (the tests check every shipped model).
        """
        return matvec(self.g(x), u)

    def actuator_fault_field(self, x: State, fa: ActuatorFault) -> State:
        r"""$G_f(x)\,f_a$; overridable for speed under the same rule as `input_field`."""
        return matvec(self.actuator_fault_map(x), fa)

    def dynamics(self, x: State, u: Input, fa: ActuatorFault, d: State | None = None) -> State:
        r"""The faulty vector field $f(x) + g(x)u + G_f(x) f_a\ (+\, d)$."""
        dx = self.f(x) + self.input_field(x, u) + self.actuator_fault_field(x, fa)
        return dx if d is None else dx + d

    def output(self, x: State, fs: SensorFault) -> Output:
        """The measured output $h(x) + E f_s$ (noise is added by the simulator)."""
        return self.h(x) + matvec(self.sensor_fault_matrix(), fs)

    def actuator_fault_signal(
        self, u: Input, eta: ActuatorFault, bias: ActuatorFault
    ) -> ActuatorFault:
        r"""$f_{a,i} = (\eta_i - 1)\,u_{k_i} + b_i$ for commanded input $u$."""
        idx = jnp.asarray(self.actuator_fault_inputs, dtype=int)
        return (eta - 1.0) * u[idx] + bias

    def applied_input(self, u: Input, fa: ActuatorFault) -> Input:
        """The input the actuators deliver: $u$ with $u_{k_i}$ replaced by $u_{k_i} + f_{a,i}$."""
        idx = jnp.asarray(self.actuator_fault_inputs, dtype=int)
        return u.at[idx].add(fa)


def _names_ok(what: str, names: tuple[str, ...], expected: int) -> None:
    if len(names) != expected:
        raise ShapeError(f"{what} must list {expected} names, got {len(names)}: {names!r}.")


def structure_signature(tree) -> tuple:
    """A hashable key for what decides traced shapes: the pytree structure (static fields
    included) and every array leaf's shape and dtype; other leaves count by identity."""
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple(
        (tuple(leaf.shape), str(leaf.dtype)) if hasattr(leaf, "dtype") else ("id", id(leaf))
        for leaf in leaves
    )


# Signatures of systems that passed `validate_system`: tracing the model functions costs
# milliseconds, which adds up when a Monte-Carlo loop calls `simulate` many times.
_VALIDATED: set = set()


def validate_system(system: AbstractControlAffineSystem) -> None:
    """Check that every model function returns the shape its dimensions promise.

    Raises `ShapeError` naming the function, the expected and the actual shape. Uses
    `jax.eval_shape`, so nothing is computed; a system of an already validated structure is
    not traced again.
    """
    if not isinstance(system, AbstractControlAffineSystem):
        raise TypeError(f"expected an AbstractControlAffineSystem, got {type(system).__name__}.")
    try:
        key = structure_signature(system)
        hash(key)
    except TypeError:  # an unhashable static field: validate every time
        key = None
    if key is not None and key in _VALIDATED:
        return
    _validate_system(system)
    if key is not None:
        if len(_VALIDATED) > 1024:
            _VALIDATED.clear()
        _VALIDATED.add(key)


def _validate_system(system: AbstractControlAffineSystem) -> None:
    n, m, p = system.n_states, system.n_inputs, system.n_outputs
    qa, qs = system.n_actuator_faults, system.n_sensor_faults
    idx = system.actuator_fault_inputs
    bad = [k for k in idx if not 0 <= k < m]
    if bad:
        raise ShapeError(
            f"actuator_fault_inputs must index inputs 0..{m - 1}, got {idx!r} (bad: {bad})."
        )
    if len(set(idx)) != len(idx):
        raise ShapeError(f"actuator_fault_inputs must not repeat an input, got {idx!r}.")
    _names_ok("state_names", system.state_names, n)
    _names_ok("input_names", system.input_names, m)
    _names_ok("output_names", system.output_names, p)
    _names_ok("sensor_fault_names", system.sensor_fault_names, qs)

    x = jax.ShapeDtypeStruct((n,), jnp.result_type(float))
    expected = {
        "f(x)": (system.f, (n,)),
        "g(x)": (system.g, (n, m)),
        "h(x)": (system.h, (p,)),
        "actuator_fault_map(x)": (system.actuator_fault_map, (n, qa)),
    }
    for what, (fun, shape) in expected.items():
        try:
            out = jax.eval_shape(fun, x)
        except Exception as err:  # a model that cannot run on an (n,) state says why
            raise ShapeError(
                f"{type(system).__name__}.{what} failed on a state of shape ({n},): {err}"
            ) from err
        if tuple(out.shape) != shape:
            raise shape_error(f"{type(system).__name__}.{what}", shape, out.shape)
    e_shape = jax.eval_shape(system.sensor_fault_matrix).shape
    if tuple(e_shape) != (p, qs):
        raise shape_error(f"{type(system).__name__}.sensor_fault_matrix()", (p, qs), e_shape)


def check_model_products(
    system: AbstractControlAffineSystem,
    x: State,
    u: Input,
    fa: ActuatorFault,
    *,
    rtol: float = 1e-12,
    atol: float = 1e-14,
) -> None:
    """Raise `AssertionError` unless `input_field` and `actuator_fault_field` equal the
    matrix products $g(x)u$ and $G_f(x)f_a$ at the given point (for models that override
    them)."""
    import numpy as np

    np.testing.assert_allclose(
        system.input_field(x, u), system.g(x) @ u, rtol=rtol, atol=atol, err_msg="g(x) u"
    )
    np.testing.assert_allclose(
        system.actuator_fault_field(x, fa),
        system.actuator_fault_map(x) @ fa,
        rtol=rtol,
        atol=atol,
        err_msg="Gf(x) fa",
    )
