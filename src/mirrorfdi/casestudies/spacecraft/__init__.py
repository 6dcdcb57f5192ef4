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
import functools
import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._core.errors import ConfigurationError
from ..._core.numerics import matvec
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
#: Observer defaults, chosen by the measurements in docs/observers.md.
OBSERVER_RATE = 5.0  # 1/s, contraction rate of the LMI design
INPUT_SCALE = 0.01  # N m, wheel torques in the features are u / INPUT_SCALE
OBSERVER_DEFAULTS = {
    # with the raw law (normalisation None), 3 of {2, 3, 5, 10}: within 2 % of the best
    # actuator RMSE (2) on the tuning scenarios, with 12 % lower sensor RMSE
    "gamma_a": 3.0,
    # value of the actuator features' constant (bias) feature: its weight adapts 4x faster
    # than at 1, which took the RMSE on the tuning scenarios from 1.09 to 0.99 mN m on the
    # actuators and from 0.102 to 0.086 mrad on the sensors (raw law; docs/observers.md)
    "bias_feature": 2.0,
    # value multiplying the wheel torques that are passed through as features (u / u_s): the
    # same span, their weights adapting torque_feature^2 times as fast
    "torque_feature": 1.0,
    # wheel i's estimate uses torque i alone among the torques passed through as features
    # (and every learned feature and the constant): a loss of wheel i scales u_i, and the
    # other wheels' torques only let it take up part of their faults while those start;
    # 0.99 -> 0.84 mN m actuator RMSE on the tuning scenarios (docs/observers.md)
    "own_torque_only": True,
    "gamma_s": 800.0,
    "sigma_a": 0.0,
    # 1/s: a constant yaw bias and a yaw offset give the same outputs; the leak settles the
    # split on the offset (docs/observers.md)
    "sigma_s": 0.1,
    # the raw law: on the tuning scenarios, with the warm-up, the faster sensor law and the
    # bias feature, it beat the normalised one (c = 1) on the sensor faults by 41 % and on
    # the actuator faults by 4 % (docs/observers.md)
    "normalisation": None,
    "alpha": 1e-2,
    "beta": 1.0,
    "eps": 1e-8,
    # the last layers integrated in their dual variables, 2 RK4 steps per 1 ms sample: on
    # the 8 tuning scenarios the fewest steps whose worst error against the converged flow
    # (0.0037 mrad in fs_hat, 5.3e-6 mN m in fa_hat) is below that of the primal law at 8
    # sub-steps (0.017 mrad, 2.1e-4 mN m), the earlier default; 1 step: 0.05 mrad
    # (docs/adaptation.md, benchmarks/dual_form.py)
    "dual": True,
    "substeps": 2,
    # s: five time constants of the contraction design, so that the weights do not learn
    # the observer's initial attitude error (a yaw offset and a yaw-sensor bias look alike)
    "warmup": 5.0 / OBSERVER_RATE,
}
#: Settings that differ with the learned features: none (the tuning scenarios, apart from
#: the held-out ones, gave the same choices for both feature maps; docs/learning.md).
LEARNED_OVERRIDES: dict = {}
LAWS = ("md", "gd")
FEATURES = ("learned", "fixed")
#: The trained estimators shipped with the package (`mirrorfdi train spacecraft` rewrites them).
TRAINED_DIR = Path(__file__).resolve().parent / "trained"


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
        self.amplitude = jnp.asarray(amplitude, dtype=float)
        self.angular_frequency = jnp.asarray(angular_frequency, dtype=float)
        self.phase = jnp.asarray(phase, dtype=float)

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
        self.kp = jnp.asarray(kp, dtype=float)
        self.kd = jnp.asarray(kd, dtype=float)
        self.allocation = jnp.linalg.pinv(system.axes)
        self.max_torque = jnp.asarray(max_torque, dtype=float)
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


def observer_design(rate: float = OBSERVER_RATE):
    """The contraction design (constant M, L) of the observer at ``rate`` (1/s), imposed every
    2 s along the nominal closed loop (solved once per rate and kept)."""
    return _observer_design(float(rate))  # one cache entry whether rate is given or not


@functools.cache
def _observer_design(rate: float):
    from ...observers import design_observer_gain

    samples = nominal_samples(sample_step=2.0)
    return design_observer_gain(Spacecraft(), samples.x, samples.u_cmd, rate=rate)


def observer(
    system: Spacecraft | None = None,
    law: str = "md",
    features: str = "fixed",
    *,
    trained: Path | None = None,
    design=None,
    **overrides,
):
    r"""The case study's adaptive observer.

    ``features="fixed"``: actuators $\phi_a = (u / u_s, b)$ with $u_s$ = `INPUT_SCALE`,
    sensors $\phi_s = 1$; ``"learned"``: the trained networks' features from ``trained``
    (default: the estimators shipped in `TRAINED_DIR`), with their trained last layer as
    the prior when the training mode gives one, and the actuator network's constant
    feature set to $b$ too. $b$ is ``bias_feature`` (`Rescaled`: the same span, the bias
    weights adapting $b^2$ times as fast as with 1); ``torque_feature`` multiplies the
    passed-through torques $u / u_s$ in the same way. ``own_torque_only``: wheel $i$'s
    weights on the other wheels' torques are structural zeros (`AdaptiveObserver`'s
    ``actuator_mask``); the learned features and the constant stay shared.
    ``law`` ``"md"`` adapts with the elastic-net mirror map (``alpha``, ``beta``, ``eps``,
    $\xi = 1$), ``"gd"`` with the Euclidean map; gains, sigma-modification and the
    normalisation constant are `OBSERVER_DEFAULTS` unless overridden (``rate`` picks the
    contraction design; ``design``, a `ContractionDesign`, replaces it). Starts at
    `observer_initial_state` with zero weights. On the model with measured wheel speeds
    (``Spacecraft(measured_wheel_speeds=True)``) every feature map sees the wheel torques
    only (`OnInputs`). ``dual`` (default True): the last layers integrated in their dual
    variables (`AdaptiveObserver`); ``dual=False, substeps=8`` is the primal law as it
    was the default before.
    """
    import numpy as np

    from ...adaptation import ElasticNet
    from ...observers import AdaptiveObserver, Constant, InputAndBias, OnInputs, Rescaled

    system = Spacecraft() if system is None else system
    if system.wheel_momentum or system.n_outputs != 6:
        raise ConfigurationError(
            "the case-study observer is designed for the default model or the model with "
            f"measured wheel speeds (n = 6, p = 6), got n = {system.n_states}, "
            f"p = {system.n_outputs}."
        )
    if law not in LAWS:
        raise ValueError(f"unknown law {law!r}: expected one of {', '.join(LAWS)}.")
    if features not in FEATURES:
        raise ValueError(f"unknown features {features!r}: expected one of {', '.join(FEATURES)}.")
    rate = overrides.pop("rate", OBSERVER_RATE)
    unknown = set(overrides) - set(OBSERVER_DEFAULTS)
    if unknown:
        raise TypeError(
            f"unknown observer settings {sorted(unknown)}: expected {sorted(OBSERVER_DEFAULTS)}."
        )
    p = {**OBSERVER_DEFAULTS, **(LEARNED_OVERRIDES if features == "learned" else {}), **overrides}
    design = observer_design(rate) if design is None else design
    # the feature maps see the wheel torques only: the measured wheel speeds are known
    # signals of the model, not inputs a fault scales
    commands = Spacecraft() if system.measured_wheel_speeds else system

    def mirror_map(n):
        if law == "gd":
            return None
        return ElasticNet(alpha=p["alpha"], beta=p["beta"], eps=p["eps"], xi=np.ones(n))

    if features == "fixed":
        phi_a, phi_s, wa0, ws0 = (
            InputAndBias(commands.n_inputs, input_scale=INPUT_SCALE),
            Constant(),
            None,
            None,
        )
    else:
        from ...learning import load_estimators

        est_a, est_s, meta = load_estimators(TRAINED_DIR if trained is None else trained, commands)
        phi_a, phi_s = est_a.features, est_s.features
        wa0, ws0 = (est_a.w, est_s.w) if meta.get("prior") else (None, None)
    torque_of_row = _torque_of_row(phi_a, commands)
    mask = _own_torque_mask(torque_of_row, commands) if p["own_torque_only"] else None
    if mask is not None and wa0 is not None:
        wa0 = mask * wa0
    scale = np.where([k is not None for k in torque_of_row], p["torque_feature"], 1.0)
    scale[-1] = p["bias_feature"]  # both feature maps end with their constant
    if np.any(scale != 1.0):
        phi_a = Rescaled(phi_a, jnp.asarray(scale))
        wa0 = None if wa0 is None else wa0 / scale[:, None]
    if system.measured_wheel_speeds:
        torques = range(commands.n_inputs)
        phi_a, phi_s = OnInputs(phi_a, torques), OnInputs(phi_s, torques)
    return AdaptiveObserver(
        gain=design.gain,
        metric=design.metric,
        actuator_features=phi_a,
        sensor_features=phi_s,
        wa0=wa0,
        ws0=ws0,
        actuator_mask=mask,
        gamma_a=jnp.full(system.n_actuator_faults, p["gamma_a"]),
        gamma_s=jnp.full(system.n_sensor_faults, p["gamma_s"]),
        sigma_a=p["sigma_a"],
        sigma_s=p["sigma_s"],
        normalisation=p["normalisation"],
        actuator_map=mirror_map(system.n_actuator_faults),
        sensor_map=mirror_map(system.n_sensor_faults),
        x_hat0=observer_initial_state(system),
        substeps=p["substeps"],
        warmup=p["warmup"],
        dual=p["dual"],
    )


def _torque_of_row(features, system: Spacecraft) -> list[int | None]:
    """For each actuator feature, the wheel whose torque it passes through (None if none)."""
    from ...observers import InputAndBias

    if isinstance(features, InputAndBias):  # (u / u_s, 1)
        return list(range(features.n_inputs)) + [None]
    # LearnedFeatures: (passed-through entries of (x, u), learned, 1)
    n = system.n_states
    rows = [k - n if k >= n else None for k in features.passthrough]
    return rows + [None] * (features.n_features - len(rows))


def _own_torque_mask(torque_of_row: list[int | None], system: Spacecraft):
    """The actuator mask (n_features, 4) that keeps, among the features that are a torque
    passed through, only wheel i's own in column i; every other feature in every column."""
    import numpy as np

    mask = np.ones((len(torque_of_row), system.n_actuator_faults))
    for row, wheel in enumerate(torque_of_row):
        if wheel is not None:
            mask[row] = np.arange(system.n_actuator_faults) == wheel
    return mask


def measurement_noise(
    attitude_std: float = 1e-4, rate_std: float = 1e-4, *, system: Spacecraft | None = None
) -> Noise:
    """White measurement noise on attitude (rad) and rates (rad/s); no process noise."""
    system = Spacecraft() if system is None else system
    std = jnp.concatenate([jnp.full(3, attitude_std), jnp.full(3, rate_std)])[: system.n_outputs]
    return Noise(measurement_std=std, process_std=jnp.zeros(system.n_states))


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
