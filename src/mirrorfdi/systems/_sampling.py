"""Seeded random fault scenarios for Monte Carlo.

Every drawn scenario has a `FaultProfile` on every channel (healthy channels get zero size),
so all draws share one pytree structure: a batch is `jax.vmap(sample_scenario)` over keys, and
the same key always gives the same scenario, bit for bit.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp

from ._faults import FaultProfile, FaultScenario


@dataclasses.dataclass(frozen=True)
class ScenarioDistribution:
    """Where random faults come from. Sizes are in each channel's own units.

    Each channel is faulty independently with the stated probability, so several faults at
    once are common. Windows start uniformly in ``start_fraction`` of the horizon and last at
    least ``min_duration`` seconds (or to the horizon).

    Actuator loss of effectiveness: eta uniform in ``eta_range``; kind drawn from
    (step, ramp, intermittent) with ``loss_kind_weights``. Actuator bias: magnitude uniform in
    ``bias_range`` with a random sign. Sensor faults: kind drawn from (bias, drift, sinusoid)
    with ``sensor_kind_weights``, size uniform in ``sensor_size_range`` with a random sign
    (a drift reaches that size at the window's end), sinusoid frequency uniform in
    ``sensor_frequency_hz`` and phase uniform in [0, 2 pi).
    """

    p_loss: float = 0.35
    eta_range: tuple[float, float] = (0.1, 1.0)
    loss_kind_weights: tuple[float, float, float] = (0.5, 0.25, 0.25)
    rise_range: tuple[float, float] = (1.0, 10.0)
    period_range: tuple[float, float] = (2.0, 10.0)
    duty_range: tuple[float, float] = (0.2, 0.8)
    p_bias: float = 0.1
    bias_range: tuple[float, float] = (0.005, 0.02)
    p_sensor: float = 0.3
    sensor_kind_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sensor_size_range: tuple[float, float] = (0.005, 0.04)
    sensor_frequency_hz: tuple[float, float] = (0.05, 0.5)
    start_fraction: tuple[float, float] = (0.1, 0.7)
    min_duration: float = 5.0

    def __post_init__(self):
        for name in ("p_loss", "p_bias", "p_sensor"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}.")
        for name in (
            "eta_range",
            "rise_range",
            "period_range",
            "duty_range",
            "bias_range",
            "sensor_size_range",
            "sensor_frequency_hz",
            "start_fraction",
        ):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}.")
        for name in ("loss_kind_weights", "sensor_kind_weights"):
            w = getattr(self, name)
            if len(w) != 3 or min(w) < 0 or sum(w) <= 0:
                raise ValueError(f"{name} must be three non-negative weights, got {w}.")


def _uniform(key, bounds):
    return jax.random.uniform(key, (), minval=bounds[0], maxval=bounds[1])


def _window(key, d: ScenarioDistribution, horizon):
    k_start, k_len = jax.random.split(key)
    start = _uniform(k_start, (d.start_fraction[0] * horizon, d.start_fraction[1] * horizon))
    room = jnp.maximum(horizon - start - d.min_duration, 0.0)
    end = jnp.minimum(start + d.min_duration + room * jax.random.uniform(k_len), horizon)
    return start, end


def _kind(key, weights):
    return jax.random.categorical(key, jnp.log(jnp.asarray(weights, dtype=float)))


def _signed(key, bounds):
    k_mag, k_sign = jax.random.split(key)
    return jnp.where(jax.random.bernoulli(k_sign), 1.0, -1.0) * _uniform(k_mag, bounds)


def _loss(key, d, horizon) -> FaultProfile:
    k_on, k_kind, k_eta, k_win, k_rise, k_per, k_duty = jax.random.split(key, 7)
    on = jax.random.bernoulli(k_on, d.p_loss)
    kind = _kind(k_kind, d.loss_kind_weights)
    start, end = _window(k_win, d, horizon)
    return FaultProfile(
        start=start,
        end=end,
        offset=jnp.where(on, 1.0 - _uniform(k_eta, d.eta_range), 0.0),
        rise=jnp.where(kind == 1, _uniform(k_rise, d.rise_range), 0.0),
        period=_uniform(k_per, d.period_range),
        duty=jnp.where(kind == 2, _uniform(k_duty, d.duty_range), 1.0),
    )


def _bias(key, d, horizon) -> FaultProfile:
    k_on, k_size, k_win = jax.random.split(key, 3)
    start, end = _window(k_win, d, horizon)
    on = jax.random.bernoulli(k_on, d.p_bias)
    return FaultProfile(
        start=start, end=end, offset=jnp.where(on, _signed(k_size, d.bias_range), 0)
    )


def _sensor(key, d, horizon) -> FaultProfile:
    k_on, k_kind, k_size, k_win, k_freq, k_phase = jax.random.split(key, 6)
    on = jax.random.bernoulli(k_on, d.p_sensor)
    kind = _kind(k_kind, d.sensor_kind_weights)
    start, end = _window(k_win, d, horizon)
    size = jnp.where(on, _signed(k_size, d.sensor_size_range), 0.0)
    return FaultProfile(
        start=start,
        end=end,
        offset=jnp.where(kind == 0, size, 0.0),
        rate=jnp.where(kind == 1, size / jnp.maximum(end - start, 1e-9), 0.0),
        amplitude=jnp.where(kind == 2, size, 0.0),
        angular_frequency=2 * math.pi * _uniform(k_freq, d.sensor_frequency_hz),
        phase=_uniform(k_phase, (0.0, 2 * math.pi)),
    )


def sample_scenario(
    key: jax.Array,
    n_actuator_faults: int,
    n_sensor_faults: int,
    horizon: float,
    distribution: ScenarioDistribution = ScenarioDistribution(),
) -> FaultScenario:
    """Draw one scenario over ``[0, horizon]`` seconds. `vmap` it over keys for a batch."""
    k_loss, k_bias, k_sensor = jax.random.split(key, 3)
    d = distribution
    return FaultScenario(
        effectiveness_loss=tuple(
            _loss(k, d, horizon) for k in jax.random.split(k_loss, n_actuator_faults)
        ),
        actuator_bias=tuple(
            _bias(k, d, horizon) for k in jax.random.split(k_bias, n_actuator_faults)
        ),
        sensor=tuple(_sensor(k, d, horizon) for k in jax.random.split(k_sensor, n_sensor_faults)),
    )


def sample_scenarios(
    seed: int,
    n_runs: int,
    n_actuator_faults: int,
    n_sensor_faults: int,
    horizon: float,
    distribution: ScenarioDistribution = ScenarioDistribution(),
) -> FaultScenario:
    """``n_runs`` scenarios from an integer seed, stacked along a leading axis of every leaf."""
    keys = jax.random.split(jax.random.key(seed), n_runs)
    return jax.vmap(
        lambda k: sample_scenario(k, n_actuator_faults, n_sensor_faults, horizon, distribution)
    )(keys)
