r"""Fault profiles (pure functions of time) and fault scenarios.

Every profile is a scalar signal $p(t)$ that is exactly zero outside its window $[a, b]$
(a closed interval, tested at the sample times). One parametric family covers steps, ramps,
intermittent faults, biases, drifts and sinusoids, so that randomly drawn scenarios share one
pytree structure and a batch of them can be `vmap`-ped:

$$p(t) = \mathbb{1}[a \le t \le b]\;\mathrm{gate}(t)\,
  \big(c\,\rho(t) + r\,(t-a) + A \sin(\omega (t-a) + \varphi)\big),$$

with ramp $\rho(t) = \min(1, (t-a)/\tau_r)$ ($\rho = 1$ when $\tau_r = 0$) and the
intermittent gate on for the first fraction ``duty`` of every ``period`` after $a$. All
parameters are arrays, so new fault sizes or windows do not recompile a simulation. Profiles
compose by ``+``.
"""

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp

from .._core.errors import ShapeError
from .._core.types import Scalar, ScalarLike


class AbstractProfile(eqx.Module):
    """A scalar fault signal of time."""

    @abc.abstractmethod
    def __call__(self, t: ScalarLike) -> Scalar:
        """The signal's value at time ``t`` (s)."""

    def active(self, t: ScalarLike) -> jax.Array:
        """Whether the fault acts at ``t`` (by default: wherever the signal is non-zero)."""
        return self(t) != 0

    def __add__(self, other: "AbstractProfile") -> "SumProfile":
        if not isinstance(other, AbstractProfile):
            return NotImplemented
        return SumProfile((self, other))


def _f(value) -> jax.Array:
    arr = jnp.asarray(value, dtype=float)
    if arr.ndim != 0:
        raise ShapeError(f"fault profile parameters must be scalars, got shape {arr.shape}.")
    return arr


class FaultProfile(AbstractProfile):
    """The parametric profile of the module docstring. Build it with the functions below."""

    start: Scalar
    end: Scalar
    offset: Scalar
    rise: Scalar
    rate: Scalar
    amplitude: Scalar
    angular_frequency: Scalar
    phase: Scalar
    period: Scalar
    duty: Scalar

    def __init__(
        self,
        *,
        start: ScalarLike = 0.0,
        end: ScalarLike = math.inf,
        offset: ScalarLike = 0.0,
        rise: ScalarLike = 0.0,
        rate: ScalarLike = 0.0,
        amplitude: ScalarLike = 0.0,
        angular_frequency: ScalarLike = 0.0,
        phase: ScalarLike = 0.0,
        period: ScalarLike = 1.0,
        duty: ScalarLike = 1.0,
    ):
        self.start, self.end = _f(start), _f(end)
        self.offset, self.rise, self.rate = _f(offset), _f(rise), _f(rate)
        self.amplitude, self.angular_frequency, self.phase = (
            _f(amplitude),
            _f(angular_frequency),
            _f(phase),
        )
        self.period, self.duty = _f(period), _f(duty)

    def active(self, t: ScalarLike) -> jax.Array:
        """Whether the fault acts at ``t``: inside the window and, if intermittent, gated on."""
        tau = t - self.start
        inside = (t >= self.start) & (t <= self.end)
        # The gate is written so that duty >= 1 is "always on" whatever the period.
        gate = (self.duty >= 1.0) | (jnp.mod(tau, self.period) < self.duty * self.period)
        return inside & gate

    def __call__(self, t: ScalarLike) -> Scalar:
        active = self.active(t)
        # tau = 0 outside the window keeps a window that never opens (start = inf) finite
        tau = jnp.where(active, t - self.start, 0.0)
        safe_rise = jnp.where(self.rise > 0, self.rise, 1.0)
        ramp = jnp.where(self.rise > 0, jnp.clip(tau / safe_rise, 0.0, 1.0), 1.0)
        value = (
            self.offset * ramp
            + self.rate * tau
            + self.amplitude * jnp.sin(self.angular_frequency * tau + self.phase)
        )
        return jnp.where(active, value, 0.0)

    @classmethod
    def healthy(cls) -> "FaultProfile":
        """A profile whose window never opens: zero and inactive at every time, the same
        pytree as a fault (what `FaultScenario.uniform` puts on a healthy channel)."""
        return cls(start=math.inf, end=math.inf)


class SumProfile(AbstractProfile):
    """The sum of several profiles (e.g. a bias in one window and a sinusoid in another)."""

    parts: tuple[AbstractProfile, ...]

    def __call__(self, t: ScalarLike) -> Scalar:
        return sum((p(t) for p in self.parts[1:]), self.parts[0](t))

    def active(self, t: ScalarLike) -> jax.Array:
        return jnp.any(jnp.stack([p.active(t) for p in self.parts]))

    def __add__(self, other: AbstractProfile) -> "SumProfile":
        if not isinstance(other, AbstractProfile):
            return NotImplemented
        return SumProfile((*self.parts, other))


def step(size: ScalarLike, start: ScalarLike, end: ScalarLike = math.inf) -> FaultProfile:
    """Constant ``size`` on ``[start, end]``: an abrupt fault, or a bias."""
    return FaultProfile(start=start, end=end, offset=size)


bias = step


def ramp(
    size: ScalarLike, start: ScalarLike, end: ScalarLike = math.inf, *, rise: ScalarLike
) -> FaultProfile:
    """Grows linearly from 0 at ``start`` to ``size`` after ``rise`` seconds, then holds."""
    return FaultProfile(start=start, end=end, offset=size, rise=rise)


def intermittent(
    size: ScalarLike,
    start: ScalarLike,
    end: ScalarLike = math.inf,
    *,
    period: ScalarLike,
    duty: ScalarLike,
) -> FaultProfile:
    """``size`` during the first ``duty`` fraction of every ``period`` (s) inside the window."""
    return FaultProfile(start=start, end=end, offset=size, period=period, duty=duty)


def drift(rate: ScalarLike, start: ScalarLike, end: ScalarLike = math.inf) -> FaultProfile:
    """``rate * (t - start)`` inside the window (units of the channel per second)."""
    return FaultProfile(start=start, end=end, rate=rate)


def sinusoid(
    amplitude: ScalarLike,
    angular_frequency: ScalarLike,
    start: ScalarLike,
    end: ScalarLike = math.inf,
    *,
    phase: ScalarLike = 0.0,
) -> FaultProfile:
    """``amplitude * sin(angular_frequency * (t - start) + phase)`` inside the window (rad/s)."""
    return FaultProfile(
        start=start, end=end, amplitude=amplitude, angular_frequency=angular_frequency, phase=phase
    )


def loss_of_effectiveness(
    eta: ScalarLike,
    start: ScalarLike,
    end: ScalarLike = math.inf,
    *,
    rise: ScalarLike = 0.0,
    period: ScalarLike | None = None,
    duty: ScalarLike | None = None,
) -> FaultProfile:
    r"""The loss $1 - \eta$ of an actuator whose effectiveness drops to ``eta``.

    Abrupt by default; ``rise`` makes it a ramp from full effectiveness; ``period`` and ``duty``
    make it intermittent. Use it in `FaultScenario.build(effectiveness=...)`.
    """
    if (period is None) != (duty is None):
        raise ValueError("an intermittent fault needs both `period` and `duty`.")
    return FaultProfile(
        start=start,
        end=end,
        offset=1.0 - jnp.asarray(eta, dtype=float),
        rise=rise,
        period=1.0 if period is None else period,
        duty=1.0 if duty is None else duty,
    )


def _active(profiles: tuple[AbstractProfile | None, ...], t: ScalarLike) -> jax.Array:
    t = jnp.asarray(t, dtype=float)
    flags = [jnp.zeros(t.shape, bool) if p is None else p.active(t) for p in profiles]
    return jnp.stack(flags) if flags else jnp.zeros((0,), dtype=bool)


def _evaluate(profiles: tuple[AbstractProfile | None, ...], t: ScalarLike) -> jax.Array:
    t = jnp.asarray(t, dtype=float)
    values = [jnp.zeros_like(t) if p is None else p(t) for p in profiles]
    if not values:
        return jnp.zeros((0,), dtype=t.dtype)
    return jnp.stack(values)


class FaultScenario(eqx.Module):
    r"""What goes wrong, channel by channel, as pure functions of time.

    - ``effectiveness_loss[i]``: $1 - \eta_i(t)$ for actuator channel $i$ (``None``: healthy);
    - ``actuator_bias[i]``: additive $b_i(t)$ on the input of actuator channel $i$, in that
      input's units (a torque bias on a wheel, N m);
    - ``sensor[j]``: additive $f_{s,j}(t)$ on sensor channel $j$, in that output's units.

    The simulator turns these into $\eta(t)$, $f_a = (\eta - 1)u + b$ and $f_s(t)$.
    """

    effectiveness_loss: tuple[AbstractProfile | None, ...]
    actuator_bias: tuple[AbstractProfile | None, ...]
    sensor: tuple[AbstractProfile | None, ...]

    def __check_init__(self):
        if len(self.effectiveness_loss) != len(self.actuator_bias):
            raise ShapeError(
                "effectiveness_loss and actuator_bias must have one entry per actuator channel, "
                f"got {len(self.effectiveness_loss)} and {len(self.actuator_bias)}."
            )

    @property
    def n_actuator_faults(self) -> int:
        return len(self.effectiveness_loss)

    @property
    def n_sensor_faults(self) -> int:
        return len(self.sensor)

    @classmethod
    def build(
        cls,
        n_actuator_faults: int,
        n_sensor_faults: int,
        *,
        effectiveness: dict[int, AbstractProfile] | None = None,
        actuator_bias: dict[int, AbstractProfile] | None = None,
        sensor: dict[int, AbstractProfile] | None = None,
    ) -> "FaultScenario":
        """A scenario from ``{channel index (0-based): profile}`` maps; the rest are healthy.

        ``effectiveness`` takes loss profiles, e.g. `loss_of_effectiveness(0.25, 20, 50)`.
        """

        def tuple_of(what: str, mapping, size: int):
            mapping = dict(mapping or {})
            bad = [k for k in mapping if not 0 <= k < size]
            if bad:
                raise ShapeError(f"{what} channels must be in 0..{size - 1}, got {sorted(bad)}.")
            return tuple(mapping.get(k) for k in range(size))

        return cls(
            effectiveness_loss=tuple_of("effectiveness", effectiveness, n_actuator_faults),
            actuator_bias=tuple_of("actuator_bias", actuator_bias, n_actuator_faults),
            sensor=tuple_of("sensor", sensor, n_sensor_faults),
        )

    @classmethod
    def healthy(cls, n_actuator_faults: int, n_sensor_faults: int) -> "FaultScenario":
        """No fault on any channel."""
        return cls.build(n_actuator_faults, n_sensor_faults)

    def uniform(self) -> "FaultScenario":
        """The same scenario with a `FaultProfile` on every channel (`FaultProfile.healthy`
        where it had ``None``): equal values and flags at every time, and one pytree
        structure for every scenario of these channel counts whose profiles are plain
        `FaultProfile` (nominal, the case studies' scenarios, random draws), so that a
        compiled simulation serves them all (a `SumProfile` keeps its own structure)."""

        def fill(profiles):
            return tuple(FaultProfile.healthy() if p is None else p for p in profiles)

        return FaultScenario(
            effectiveness_loss=fill(self.effectiveness_loss),
            actuator_bias=fill(self.actuator_bias),
            sensor=fill(self.sensor),
        )

    def eta(self, t: ScalarLike) -> jax.Array:
        r"""Effectiveness $\eta(t)$, shape (n_actuator_faults,); 1 when healthy."""
        return 1.0 - _evaluate(self.effectiveness_loss, t)

    def bias(self, t: ScalarLike) -> jax.Array:
        """Additive actuator bias $b(t)$, shape (n_actuator_faults,)."""
        return _evaluate(self.actuator_bias, t)

    def fs(self, t: ScalarLike) -> jax.Array:
        """Sensor fault $f_s(t)$, shape (n_sensor_faults,)."""
        return _evaluate(self.sensor, t)

    def actuator_active(self, t: ScalarLike) -> jax.Array:
        """Which actuator channels are faulty at ``t`` (loss or bias inside its window)."""
        return _active(self.effectiveness_loss, t) | _active(self.actuator_bias, t)

    def sensor_active(self, t: ScalarLike) -> jax.Array:
        """Which sensor channels are faulty at ``t`` (inside the fault's window)."""
        return _active(self.sensor, t)
