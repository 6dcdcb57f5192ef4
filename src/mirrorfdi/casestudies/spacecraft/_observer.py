r"""The case study's adaptive observer (`observer`): its defaults, chosen by the measurements
in docs/observers.md (`OBSERVER_DEFAULTS`), its contraction design along the nominal closed
loop (`observer_design`), and its fixed or learned features with each wheel's own torque.
"""

import functools
from pathlib import Path

from ..._core.errors import ConfigurationError
from ._model import Spacecraft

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
    # a fixed step count at 1 kHz (`AdaptiveObserver`'s step_share: a count that follows the
    # sensor law's stiffness, what `mirrorfdi diagnose` runs on telemetry)
    "step_share": None,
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


#: The contraction design at `OBSERVER_RATE` along the nominal closed loop, shipped with the
#: package (`write_observer_design` solves and writes it; tests/test_contraction.py solves it
#: again and compares), so that a process reads it instead of spending 3 to 4 s on the
#: nominal run and the LMI.
SHIPPED_DESIGN = Path(__file__).resolve().parent / "design" / "contraction.npz"


def observer_design(rate: float = OBSERVER_RATE):
    """The contraction design (constant M, L) of the observer at ``rate`` (1/s), imposed every
    2 s along the nominal closed loop: the shipped one at `OBSERVER_RATE`, else solved (once
    per process, and kept in `design_cache_dir` between processes)."""
    return _observer_design(float(rate))  # one cache entry whether rate is given or not


@functools.cache
def _observer_design(rate: float):
    from ...observers import load_design

    if rate == OBSERVER_RATE and SHIPPED_DESIGN.is_file():
        design = load_design(SHIPPED_DESIGN)
        if design.rate == rate:
            return design
    from ..._core.compilation import design_cache_dir

    return solve_observer_design(rate, cache=design_cache_dir())


def solve_observer_design(rate: float = OBSERVER_RATE, cache: Path | None = None):
    """`observer_design` solved afresh: the LMI imposed every 2 s along the nominal closed
    loop of `Spacecraft()` (``cache``: `design_observer_gain`'s)."""
    from ...observers import design_observer_gain

    from . import nominal_samples

    samples = nominal_samples(sample_step=2.0)
    return design_observer_gain(
        Spacecraft(), samples.x, samples.u_cmd, rate=float(rate), cache=cache
    )


def write_observer_design(path: Path = SHIPPED_DESIGN) -> None:
    """Solve the design at `OBSERVER_RATE` and write it where the package ships it (after a
    change of the model, the controller or the nominal run)."""
    from ...observers import save_design

    save_design(solve_observer_design(OBSERVER_RATE), path)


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
    from . import observer_initial_state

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
        phi_a = Rescaled(phi_a, scale)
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
        gamma_a=np.full(system.n_actuator_faults, p["gamma_a"]),
        gamma_s=np.full(system.n_sensor_faults, p["gamma_s"]),
        sigma_a=p["sigma_a"],
        sigma_s=p["sigma_s"],
        normalisation=p["normalisation"],
        actuator_map=mirror_map(system.n_actuator_faults),
        sensor_map=mirror_map(system.n_sensor_faults),
        x_hat0=observer_initial_state(system),
        substeps=p["substeps"],
        warmup=p["warmup"],
        dual=p["dual"],
        step_share=p["step_share"],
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
