r"""Spacecraft attitude control with four reaction wheels in a pyramid (the paper's case study).

The model (`Spacecraft`, in ``_model``): attitude $\theta$ (3-2-1 Euler angles, rad) and its
rates, $I\dot\omega = -\omega \times I\omega + A u$ with $I = \mathrm{diag}(1, 1, 0.8)$
kg m$^2$, $A$ (3 x 4) the wheel axes and $u_i$ the torque (N m) wheel $i$ delivers to the
body along $+a_i$; with ``wheel_momentum=True`` the plant of a real spacecraft, whose wheels
spin with speeds $\Omega$ (states, n = 10); with ``measured_wheel_speeds=True`` the
estimators' model for telemetry that carries the tachometers' $\Omega$ (known inputs).

Faults: loss of effectiveness and torque bias on each wheel ($G_f = g$, $f_a = (\eta-1)u + b$),
additive sensor faults on the roll, pitch and yaw attitude measurements. Measurements: attitude
and rates (p = 6, default) or attitude only (p = 3, an analysis configuration).

Everything here is specific to the case study; no generic module imports it.
"""

import dataclasses
import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..._core.errors import ConfigurationError
from ..._core.numerics import array_module, device_array, float_array, matvec
from ..._core.types import Input, Output, Scalar, ScalarLike, State
from ...simulation import AbstractController, Noise
from ...systems import FaultScenario, ScenarioDistribution, loss_of_effectiveness, sinusoid
from ._model import AZIMUTHS_DEG as AZIMUTHS_DEG
from ._model import DEFAULT_ELEVATION as DEFAULT_ELEVATION
from ._model import INERTIA_DIAG as INERTIA_DIAG
from ._model import WHEEL_INERTIA as WHEEL_INERTIA
from ._model import Spacecraft as Spacecraft
from ._model import euler_rate_matrix as euler_rate_matrix
from ._model import rotation_matrix as rotation_matrix
from ._model import wheel_axes as wheel_axes
from ._observer import FEATURES as FEATURES
from ._observer import INPUT_SCALE as INPUT_SCALE
from ._observer import LAWS as LAWS
from ._observer import LEARNED_OVERRIDES as LEARNED_OVERRIDES
from ._observer import OBSERVER_DEFAULTS as OBSERVER_DEFAULTS
from ._observer import OBSERVER_RATE as OBSERVER_RATE
from ._observer import TRAINED_DIR as TRAINED_DIR
from ._observer import observer as observer
from ._observer import observer_design as observer_design

MAX_WHEEL_TORQUE = 0.14  # N m
KP = (22.5, 18.0, 15.0)
KD = (12.0, 9.0, 7.5)
REFERENCE_AMPLITUDE = (0.2, 0.15, 0.1)  # rad
REFERENCE_FREQUENCY = (0.2, 0.15, 0.1)  # rad/s
REFERENCE_PHASE = (0.0, 0.5, 1.0)  # rad
OBSERVER_OFFSET = (0.005, -0.005, 0.005)  # rad, initial attitude error of the observer
DT = 1e-3  # s
HORIZON = 60.0  # s
SCENARIOS = ("nominal", "A", "B")


class SinusoidalReference(eqx.Module):
    r"""$\theta_{ref,i}(t) = a_i \sin(w_i t + \varphi_i)$ (rad), with its exact derivative."""

    amplitude: Float[Array, " 3"]
    angular_frequency: Float[Array, " 3"]
    phase: Float[Array, " 3"]

    def __init__(
        self,
        amplitude=REFERENCE_AMPLITUDE,
        angular_frequency=REFERENCE_FREQUENCY,
        phase=REFERENCE_PHASE,
    ):
        self.amplitude = float_array(amplitude)
        self.angular_frequency = float_array(angular_frequency)
        self.phase = float_array(phase)

    def __call__(self, t: ScalarLike) -> tuple[Float[Array, " 3"], Float[Array, " 3"]]:
        """Reference attitude and attitude rate at ``t``."""
        arg = self.angular_frequency * t + self.phase
        return self.amplitude * jnp.sin(arg), self.amplitude * self.angular_frequency * jnp.cos(arg)

    def state(self, t: ScalarLike) -> Float[Array, " 6"]:
        """The reference state $(\\theta_{ref}, \\dot\\theta_{ref})$."""
        return jnp.concatenate(self(t))


class AttitudePD(AbstractController):
    r"""PD attitude control with pseudo-inverse allocation and wheel saturation.

    $u = \mathrm{sat}(A^+ [K_p(\theta_{ref} - \theta_m) + K_d(\dot\theta_{ref} - \dot\theta_m)])$

    $\theta_m$, $\dot\theta_m$ are the *measured* attitude and rates (faults and noise included),
    $A^+$ the pseudo-inverse allocation, sat the per-wheel limit (N m). The command is saturated
    here, so ``u_cmd`` is what the wheels are asked for and can deliver when healthy.
    """

    kp: Float[Array, " 3"]
    kd: Float[Array, " 3"]
    allocation: Float[Array, "4 3"]
    max_torque: Scalar
    reference: SinusoidalReference

    def __init__(
        self, system: Spacecraft, *, kp=KP, kd=KD, max_torque=MAX_WHEEL_TORQUE, reference=None
    ):
        if system.n_outputs != 6:
            raise ConfigurationError(
                "the PD controller needs measured attitude *and* rates (outputs=6); the outputs=3 "
                "spacecraft is an analysis configuration. Simulate with outputs=6 and analyse the "
                "trajectory with outputs=3."
            )
        xp = array_module(kp, kd, system.axes, max_torque)
        self.kp = device_array(xp.asarray(kp, dtype=float))
        self.kd = device_array(xp.asarray(kd, dtype=float))
        self.allocation = device_array(xp.linalg.pinv(xp.asarray(system.axes)))
        self.max_torque = device_array(xp.asarray(max_torque, dtype=float))
        self.reference = SinusoidalReference() if reference is None else reference

    def __call__(self, t: Scalar, y: Output) -> Input:
        theta_ref, rate_ref = self.reference(t)
        torque = self.kp * (theta_ref - y[:3]) + self.kd * (rate_ref - y[3:6])
        return jnp.clip(matvec(self.allocation, torque), -self.max_torque, self.max_torque)


def scenario(name: str) -> FaultScenario:
    """The paper's scenarios: ``"nominal"`` (healthy), ``"A"`` (actuators), ``"B"`` (both).

    A: wheel 2 eta = 0.25 on [20, 50] s, wheel 3 eta = 0.5 on [10, 35] s. B: A plus roll sensor
    0.035 sin(0.6 pi (t - 15)) rad on [15, 50] s and pitch -0.030 cos(0.5 pi (t - 20)) rad on
    [20, 55] s; yaw healthy.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}: expected one of {', '.join(SCENARIOS)}.")
    if name == "nominal":
        return FaultScenario.healthy(4, 3)
    wheels = {1: loss_of_effectiveness(0.25, 20.0, 50.0), 2: loss_of_effectiveness(0.5, 10.0, 35.0)}
    sensors = {}
    if name == "B":
        sensors = {
            0: sinusoid(0.035, 0.6 * math.pi, 15.0, 50.0),
            # -0.030 cos(w (t - 20)) = -0.030 sin(w (t - 20) + pi/2)
            1: sinusoid(-0.030, 0.5 * math.pi, 20.0, 55.0, phase=0.5 * math.pi),
        }
    return FaultScenario.build(4, 3, effectiveness=wheels, sensor=sensors)


def fault_distribution() -> ScenarioDistribution:
    """Random faults sized for this case study: wheel biases up to 0.02 N m (14% of the
    torque limit), attitude sensor faults 5 to 40 mrad."""
    return ScenarioDistribution(bias_range=(0.005, 0.02), sensor_size_range=(0.005, 0.04))


def initial_state(
    system: Spacecraft,
    reference: SinusoidalReference | None = None,
    *,
    attitude_offset=None,
    wheel_speed=None,
) -> State:
    """The plant starts on the reference state, ``attitude_offset`` (3,) (rad, roll, pitch,
    yaw) off it when given, with its wheels (when modelled) at ``wheel_speed`` (4,) (rad/s,
    relative to the body), at rest by default."""
    x = (SinusoidalReference() if reference is None else reference).state(0.0)
    if attitude_offset is not None:
        x = x.at[:3].add(jnp.asarray(attitude_offset, dtype=float))
    if not system.wheel_momentum:
        if wheel_speed is not None:
            raise ConfigurationError("wheel speeds need the plant with wheel_momentum=True.")
        return x
    speed = jnp.zeros(4) if wheel_speed is None else jnp.asarray(wheel_speed, dtype=float)
    if speed.shape != (4,):
        raise ConfigurationError(f"wheel_speed must have shape (4,), got {speed.shape}.")
    return jnp.concatenate([x, speed])


def observer_initial_state(
    system: Spacecraft, reference: SinusoidalReference | None = None
) -> State:
    """The observer starts 0.005, -0.005, 0.005 rad off in roll, pitch, yaw, with exact rates."""
    x0 = initial_state(system, reference)
    return x0.at[:3].add(jnp.asarray(OBSERVER_OFFSET))


def measurement_noise(
    attitude_std: float = 1e-4, rate_std: float = 1e-4, *, system: Spacecraft | None = None
) -> Noise:
    """White measurement noise on attitude (rad) and rates (rad/s); no process noise."""
    system = Spacecraft() if system is None else system
    std = np.concatenate([np.full(3, attitude_std), np.full(3, rate_std)])[: system.n_outputs]
    zeros = np.zeros(system.n_states)
    return Noise(measurement_std=float_array(std), process_std=float_array(zeros))


def control_steps(control_rate: float, dt: float = DT) -> int:
    """The period of a control loop at ``control_rate`` (Hz) in steps of ``dt`` (s); a
    `ValueError` unless it is a whole number of them."""
    steps = round(1.0 / (control_rate * dt))
    if steps < 1 or abs(steps * dt * control_rate - 1.0) > 1e-9:
        raise ValueError(
            f"the control rate {control_rate:g} Hz must be a whole number of steps of "
            f"dt = {dt:g} s (a period of {1 / control_rate:g} s)."
        )
    return steps


def run_scenario(
    name: str,
    *,
    horizon: float = HORIZON,
    dt: float = DT,
    noise_std: float = 0.0,
    seed: int = 0,
    elevation: float = DEFAULT_ELEVATION,
    wheel_momentum: bool = False,
    observer=None,
    save_every: int = 1,
    attitude_noise: float | None = None,
    rate_noise: float | None = None,
    control_rate: float | None = None,
    attitude_offset=None,
    wheel_speed0=None,
    plant: Spacecraft | None = None,
    faults: FaultScenario | None = None,
    reference: SinusoidalReference | None = None,
):
    """Simulate scenario ``name`` with the case-study controller, from the reference state.

    ``noise_std`` is the white-noise std on attitude (rad) and rates (rad/s), drawn from
    ``seed``; ``attitude_noise`` and ``rate_noise`` replace it for each. ``observer`` (e.g.
    `observer`) is co-simulated on the same samples. ``control_rate`` (Hz, default: every
    step ``dt``) runs the controller at its own rate with a zero-order hold (a whole number
    of steps). The plant starts ``attitude_offset`` (rad) off the reference, its wheels
    (``wheel_momentum``) at ``wheel_speed0`` (rad/s). ``plant`` replaces the simulated
    spacecraft (e.g. with other inertia or tilted axes), while the controller allocates
    with the nominal axes of ``elevation``, as on board; ``faults`` replaces the
    scenario's faults and ``reference`` the attitude reference. Returns a `CaseStudyRun`;
    raises `DivergenceError` if the run diverged.
    """
    from ...simulation import simulate
    from .. import CaseStudyRun

    n_steps = round(horizon / dt)
    if n_steps < 1 or abs(n_steps * dt - horizon) > 1e-9 * max(1.0, horizon):
        raise ValueError(f"horizon {horizon} s must be a whole number of steps dt = {dt} s.")
    control_every = 1 if control_rate is None else control_steps(control_rate, dt)
    system = Spacecraft(elevation=elevation, wheel_momentum=wheel_momentum)
    system = system if plant is None else plant
    controller = AttitudePD(Spacecraft(elevation=elevation), reference=reference)
    # Zero noise is drawn too (and adds exactly 0): one compiled simulation serves every
    # noise level, clean runs included.
    noise = measurement_noise(
        noise_std if attitude_noise is None else attitude_noise,
        noise_std if rate_noise is None else rate_noise,
        system=system,
    )
    trajectory = simulate(
        system,
        controller,
        scenario(name) if faults is None else faults,
        initial_state(
            system,
            controller.reference,
            attitude_offset=attitude_offset,
            wheel_speed=wheel_speed0,
        ),
        dt=dt,
        n_steps=n_steps,
        noise=noise,
        key=jax.random.key(seed),
        observer=observer,
        save_every=save_every,
        control_every=control_every,
    ).raise_if_diverged()
    reference = jax.vmap(controller.reference)(trajectory.t)[0]
    return CaseStudyRun(
        system=system,
        trajectory=trajectory,
        reference=jnp.asarray(reference).__array__(),
        tracked=(0, 1, 2),
        scale=180.0 / math.pi,
        unit="deg",
        input_unit="N m",
    )


def nominal_samples(*, sample_step: float = 0.1, horizon: float = HORIZON, dt: float = DT):
    """The fault-free closed loop sampled every ``sample_step`` s: the operating points of
    the isolability analysis (simulated at ``dt``, recorded every ``sample_step``)."""
    from ...simulation import simulate

    every = round(sample_step / dt)
    n_steps = round(horizon / dt)
    if every < 1 or abs(every * dt - sample_step) > 1e-12 or n_steps % every:
        raise ValueError(
            f"sample_step {sample_step} s must be a whole number of steps dt = {dt} s that "
            f"divides the horizon {horizon} s."
        )
    system = Spacecraft()
    controller = AttitudePD(system)
    return simulate(
        system,
        controller,
        scenario("nominal"),
        initial_state(system, controller.reference),
        dt=dt,
        n_steps=n_steps,
        save_every=every,
    ).raise_if_diverged()


def random_reference_run(key):
    """A run's controller and initial state for training data: the case-study reference with
    phases uniform in [0, 2 pi) and amplitudes scaled by U[0.5, 1.5] per axis, started on it
    (so the attitude is no clock of the scenario's time)."""
    k_a, k_p = jax.random.split(key)
    reference = SinusoidalReference(
        amplitude=jnp.asarray(REFERENCE_AMPLITUDE)
        * jax.random.uniform(k_a, (3,), minval=0.5, maxval=1.5),
        phase=jax.random.uniform(k_p, (3,), maxval=2 * math.pi),
    )
    system = Spacecraft()
    return AttitudePD(system, reference=reference), reference.state(0.0)


def training_setup(quick: bool = False):
    """``(DatasetSpec, {"fa": TrainConfig, "fs": TrainConfig})`` of the case study's fault
    estimators. The data: random scenarios of `fault_distribution` over 60 s (30 s quick),
    noise 1e-4 on every output, and network inputs perturbed by 2 mrad (mrad/s), the size
    of the observer's errors. The actuator network passes the wheel torques through as
    features u / `INPUT_SCALE` (the exact basis of a loss of effectiveness, as in the fixed
    features) beside 12 learned ones at RMS 0.2; the sensor network's 12 learned features
    sit at RMS 0.01 beside the constant, so that the online law moves them slowly
    (docs/learning.md)."""
    from ...learning import DatasetSpec, TrainConfig

    counts = dict(n_train=24, n_validation=8, n_test=8) if quick else {}
    spec = DatasetSpec(
        **counts,
        horizon=30.0 if quick else HORIZON,
        measurement_noise=(1e-4,),
        state_perturbation=(2e-3,),
        distribution=fault_distribution(),
    )
    common = TrainConfig(max_steps=400 if quick else 3000)
    sensor = dataclasses.replace(common, learned_rms=0.01)
    system = Spacecraft()
    actuator = dataclasses.replace(
        common,
        # the network's inputs are (x, u): u starts at index n_states
        passthrough=tuple(range(system.n_states, system.n_states + system.n_inputs)),
        passthrough_scale=(INPUT_SCALE,) * system.n_inputs,
        learned_rms=0.2,
    )
    return spec, {"fa": actuator, "fs": sensor}


def train(out: Path, *, quick: bool = False, mode: str | None = None, progress=None) -> dict:
    """Generate (or reuse) the data set in ``out/data.npz``, train both estimators, write
    them to ``out`` with their metadata, and return that metadata. ``progress(stage, done,
    total)`` reports data generation (``"data"``) and training (``"fa"``, ``"fs"``)."""
    from ...learning import load_or_generate, save_estimators, train_estimators

    out = Path(out)
    spec, configs = training_setup(quick)
    if mode is not None:
        configs = {t: dataclasses.replace(c, mode=mode) for t, c in configs.items()}
    system = Spacecraft()
    controller = AttitudePD(system)
    report = None if progress is None else (lambda stage: lambda *a: progress(stage, *a))
    data = load_or_generate(
        out / "data.npz",
        system,
        controller,
        initial_state(system),
        spec,
        setup=random_reference_run,
        progress=None if report is None else report("data"),
    )
    results, trained = train_estimators(data, configs, progress=progress)
    info = {"data_seed": spec.seed, "dataset": spec.to_json(), "quick": quick, **trained}
    save_estimators(out, system, results["fa"].estimator, results["fs"].estimator, info)
    return json.loads((out / "metadata.json").read_text())


from ._campaign import campaign as campaign  # noqa: E402
from ._diagnose import diagnose as diagnose  # noqa: E402
from ._reproduce import ETA_SETTINGS as ETA_SETTINGS  # noqa: E402
from ._reproduce import reproduce as reproduce  # noqa: E402
from ._telemetry import operator_telemetry as operator_telemetry  # noqa: E402
