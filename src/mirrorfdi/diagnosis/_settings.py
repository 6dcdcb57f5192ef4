r"""The estimator's, the decisions' and the calibration's settings of a case file: the
tables ``[estimator]``, ``[decisions]`` and ``[calibration]``, every key optional but the
observer's contraction rate.

Every time is a multiple of the observer's time constant $\tau = 1/\lambda$ unless the file
gives it (s): the effectiveness window $20\tau$ (the average over which a loss of
effectiveness is sized), its smoothing $\tau$, the dwell $1.25\tau$, the clearing time
$5\tau$, the arming delay $25\tau$ (the start transient of the state estimate and of the
adaptation, whose time constant is $4\tau$) and the grace after a fault $20\tau$. These are
the spacecraft case study's tuned values (docs/decisions.md) in units of its $\tau$ = 0.2 s;
on another model they are a starting point, stated in the report, not a tuned choice.

```toml
[estimator]
method = "md"                   # md, gd, ekf or ukf (the command's --method wins)
rate_per_s = 0.1                # lambda: the contraction rate of the LMI design (required)
input_scale = [5e-5, 5e-5]      # u_s of each faulty input (default: its RMS on a nominal run)
sensor_scale = [5e-3, ...]      # f_s scale of each sensor channel (default: 10 noise stds)
adaptation_rate_per_s = 0.025   # the actuator channels' adaptation rate (default lambda / 4)
sensor_adaptation_rate_per_s = 6.25e-4  # the sensor channels' (default 40 times slower)
# also: sigma_a, sigma_s (leaks, 1/s; 0), warmup_s (5 / lambda), alpha, beta, eps (the
# elastic net of MD: 0.01, 1, 1e-8), substeps (RK4 steps per sample; default from the
# fastest mode of the error dynamics), trained (a `mirrorfdi train --case` folder,
# relative to this file: its learned features instead of the fixed ones; MD and GD)

[decisions]
dwell_s = 12.5                  # and eta_window_s, eta_smooth_s, clear_after_s,
                                # arm_after_s, grace_s,
                                # actuator_floor (0.05), sensor_floor ([...], output
                                # units; default each sensor's scale), min_excitation
                                # ([...], input units; 0), false_alarm_rate_per_run
                                # (0.01), margin (1.2)
isolation = "hypotheses"        # or "thresholds" (the default): how channels are isolated
max_faults = 2                  # hypotheses: at most this many faulty channels at once
fit_window_s = 50.0             # hypotheses: the residual's trailing window (5 / lambda)
fit_share = 1e-3                # hypotheses: also a fit, what leaves this share of J_none

[calibration]
runs = 6                        # fault-free simulated runs under [controller]
files = ["healthy-1.csv"]       # or fault-free recordings (relative to the case file)
segment_s = 300.0               # or the file's own first seconds, declared fault-free
plant_tolerance = 0.0           # relative spread of the model's parameters in the runs
seed = 0
```
"""

import dataclasses
from pathlib import Path

import numpy as np

from ._case import Case, CaseError, _number, _vector, _where

METHODS = ("md", "gd", "ekf", "ukf")

_ESTIMATOR_KEYS = {
    "method",
    "rate_per_s",
    "input_scale",
    "sensor_scale",
    "adaptation_rate_per_s",
    "sensor_adaptation_rate_per_s",
    "sigma_a",
    "sigma_s",
    "warmup_s",
    "alpha",
    "beta",
    "eps",
    "substeps",
    "trained",
}
#: The decision times in units of the observer's time constant 1/lambda (module docstring).
_TIMES = {
    "eta_window_s": 20.0,
    "eta_smooth_s": 1.0,
    "dwell_s": 1.25,
    "clear_after_s": 5.0,
    "arm_after_s": 25.0,
    "grace_s": 20.0,
}
#: Isolation by fault hypotheses (`mirrorfdi.diagnosis._hypotheses`): the residual's window
#: in units of 1/lambda. Chosen on 7 three-tank records (the demo and the draws of seeds 100
#: to 105, benchmarks/threetank_hypotheses.py): 5, 10 and 20 / lambda isolated 14, 14 and
#: 13 of the 14 faults, with a wrong channel in 1, 1 and 6 records and median delays of
#: 112, 148 and 222 s.
FIT_WINDOW = 5.0
#: A hypothesis also fits where it leaves at most this share of the no-fault hypothesis's
#: residual: a large fault whose weights converge slowly (an input that varies little
#: about its mean) leaves a residual above the fault-free one under the right hypothesis,
#: yet a tiny share of what no fault leaves. On the same records (window 5 / lambda, no
#: hold) the shares 0, 1e-3, 3e-3 and 1e-2 isolated 14 of 14 faults each, with a wrong
#: channel in 1, 1, 1 and 2 records.
FIT_SHARE = 1e-3
ISOLATIONS = ("thresholds", "hypotheses")
_DECISION_KEYS = set(_TIMES) | {
    "isolation",
    "max_faults",
    "fit_window_s",
    "fit_share",
    "false_alarm_rate_per_run",
    "margin",
    "actuator_floor",
    "sensor_floor",
    "min_excitation",
}
_CALIBRATION_KEYS = {"runs", "files", "segment_s", "plant_tolerance", "seed"}
#: The actuator channels adapt this many times faster than the sensor channels by default.
#: A constant sensor bias and an offset of the state estimate look alike in steady state,
#: and so, with the offset, a slow input fault: a sensor law as fast as the actuators'
#: took up a pump's loss as biases of all three levels. On 6 random three-tank draws
#: (benchmarks/threetank_tuning.py, seeds 100-105; MD, fixed features) the ratios 1, 4, 10,
#: 20, 40 and 100 gave sensor RMSEs of 2.49, 0.90, 0.66, 0.64, 0.66 and 0.70 cm and leaks
#: of the faults into the healthy sensors of at most 10.5, 3.1, 1.3, 0.65, 0.34 and 0.16
#: cm: 40 is within 4 % of the best RMSE with half the leak of 20.
SENSOR_RATE_RATIO = 40.0
#: The elastic-net map of the spacecraft's observer (weights here are as dimensionless as
#: there: a fault of its channel's scale has weight 1).
ELASTIC_NET = {"alpha": 1e-2, "beta": 1.0, "eps": 1e-8}


@dataclasses.dataclass(frozen=True)
class EstimatorSettings:
    """``[estimator]``: ``rate`` lambda (1/s); scales of the faulty inputs and the sensor
    channels (None: from a nominal run and the noise); the adaptation rate (1/s)."""

    method: str
    rate: float
    input_scale: np.ndarray | None
    sensor_scale: np.ndarray | None
    adaptation_rate: float
    sensor_adaptation_rate: float
    sigma_a: float
    sigma_s: float
    warmup: float
    elastic_net: dict
    substeps: int | None
    trained: Path | None = None

    def to_json(self) -> dict:
        out = dataclasses.asdict(self)
        for k in ("input_scale", "sensor_scale"):
            out[k] = None if out[k] is None else np.asarray(out[k]).tolist()
        out["trained"] = None if self.trained is None else str(self.trained)
        return out


@dataclasses.dataclass(frozen=True)
class DecisionSettings:
    """``[decisions]``, times in s (module docstring); floors and the excitation gate
    per channel, in the channel's units."""

    eta_window_s: float
    eta_smooth_s: float
    dwell_s: float
    clear_after_s: float
    arm_after_s: float
    grace_s: float
    false_alarm_rate_per_run: float
    margin: float
    actuator_floor: float
    sensor_floor: np.ndarray | None  # None: each sensor channel's scale
    min_excitation: np.ndarray
    isolation: str = "thresholds"
    max_faults: int = 2
    fit_window_s: float = 50.0
    fit_share: float = FIT_SHARE

    def to_json(self) -> dict:
        return {
            k: v.tolist() if isinstance(v, np.ndarray) else v
            for k, v in dataclasses.asdict(self).items()
        }

    def floor(self, n_actuators: int, sensor_scale: np.ndarray) -> np.ndarray:
        """The least threshold of each channel, actuators then sensors: a sensor's floor
        defaults to its channel's scale (10 noise stds unless the case gives it), which a
        fault elsewhere leaks into a healthy sensor's estimate and fault-free runs cannot
        show (on the three-tank's tuning draws the leak was at most 0.34 cm, the scale
        0.5 cm)."""
        sensors = sensor_scale if self.sensor_floor is None else self.sensor_floor
        return np.concatenate([np.full(n_actuators, self.actuator_floor), sensors])


@dataclasses.dataclass(frozen=True)
class CalibrationSettings:
    """``[calibration]``: where the fault-free data come from."""

    runs: int
    files: tuple[Path, ...]
    segment_s: float | None
    plant_tolerance: float
    seed: int


def _table(case: Case, name: str, keys: set) -> dict:
    table = case.raw.get(name, {})
    extra = sorted(set(table) - keys)
    if extra:
        raise CaseError(
            f"{_where(case.path, name)} has unknown keys {extra}; expected some of {sorted(keys)}."
        )
    return table


def _optional_vector(case, table, key, values, size, what):
    value = values.get(key)
    if value is None:
        return None
    out = _vector(case.path, table, key, value, size, what)
    if not (out > 0).all():
        raise CaseError(f"{_where(case.path, table, key)} must be positive, got {out.tolist()}.")
    return out


def _count(case, table, key, value, least):
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise CaseError(
            f"{_where(case.path, table, key)} must be a whole number >= {least}, got {value!r}."
        )
    return value


def estimator_settings(case: Case, method: str | None = None) -> EstimatorSettings:
    """``[estimator]`` of ``case``, checked; ``method`` overrides the file's."""
    est = _table(case, "estimator", _ESTIMATOR_KEYS)
    method = method or est.get("method", "md")
    if method not in METHODS:
        raise CaseError(
            f"{_where(case.path, 'estimator', 'method')} {method!r}: expected one of "
            f"{', '.join(METHODS)}."
        )
    if "rate_per_s" not in est:
        raise CaseError(
            f"{_where(case.path, 'estimator')} has no 'rate_per_s': the observer's contraction "
            "rate (1/s), a few times faster than the plant's slowest mode you want to see "
            "through (docs/own-system.md)."
        )
    rate = _number(case.path, "estimator", "rate_per_s", est["rate_per_s"])
    model = case.model
    number = {
        k: _number(case.path, "estimator", k, est[k], positive=False)
        for k in ("sigma_a", "sigma_s", "warmup_s", "alpha", "beta", "eps")
        if k in est
    }
    substeps = est.get("substeps")
    trained = est.get("trained")
    if trained is not None and not isinstance(trained, str):
        raise CaseError(f"{_where(case.path, 'estimator', 'trained')} must be a folder's path.")
    return EstimatorSettings(
        method=method,
        rate=rate,
        input_scale=_optional_vector(
            case, "estimator", "input_scale", est, model.n_actuator_faults, "faulty inputs"
        ),
        sensor_scale=_optional_vector(
            case, "estimator", "sensor_scale", est, model.n_sensor_faults, "sensor channels"
        ),
        adaptation_rate=_number(
            case.path,
            "estimator",
            "adaptation_rate_per_s",
            est.get("adaptation_rate_per_s", rate / 4.0),
        ),
        sensor_adaptation_rate=_number(
            case.path,
            "estimator",
            "sensor_adaptation_rate_per_s",
            est.get("sensor_adaptation_rate_per_s", rate / 4.0 / SENSOR_RATE_RATIO),
        ),
        sigma_a=number.get("sigma_a", 0.0),
        sigma_s=number.get("sigma_s", 0.0),
        warmup=number.get("warmup_s", 5.0 / rate),
        elastic_net={k: number.get(k, v) for k, v in ELASTIC_NET.items()},
        substeps=None if substeps is None else _count(case, "estimator", "substeps", substeps, 1),
        trained=None if trained is None else case.path.parent / trained,
    )


def decision_settings(case: Case, rate: float, isolation: str | None = None) -> DecisionSettings:
    """``[decisions]`` of ``case``, the times defaulting to multiples of 1 / ``rate``;
    ``isolation`` overrides the file's."""
    dec = _table(case, "decisions", _DECISION_KEYS)
    model = case.model
    times = {
        k: _number(
            case.path, "decisions", k, dec.get(k, share / rate), positive=k != "eta_smooth_s"
        )
        for k, share in _TIMES.items()
    }
    rate_fa = _number(
        case.path,
        "decisions",
        "false_alarm_rate_per_run",
        dec.get("false_alarm_rate_per_run", 0.01),
    )
    if not rate_fa < 1:
        raise CaseError(
            f"{_where(case.path, 'decisions', 'false_alarm_rate_per_run')} must be below 1, "
            f"got {rate_fa!r}."
        )
    margin = _number(case.path, "decisions", "margin", dec.get("margin", 1.2))
    if margin < 1:
        raise CaseError(f"{_where(case.path, 'decisions', 'margin')} must be >= 1, got {margin}.")
    sensor_floor = dec.get("sensor_floor")
    isolation = isolation or dec.get("isolation", "thresholds")
    if isolation not in ISOLATIONS:
        raise CaseError(
            f"{_where(case.path, 'decisions', 'isolation')} {isolation!r}: expected one of "
            f"{', '.join(ISOLATIONS)}."
        )
    gate = dec.get("min_excitation", [0.0] * model.n_actuator_faults)
    return DecisionSettings(
        **times,
        false_alarm_rate_per_run=rate_fa,
        margin=margin,
        actuator_floor=_number(
            case.path,
            "decisions",
            "actuator_floor",
            dec.get("actuator_floor", 0.05),
            positive=False,
        ),
        sensor_floor=None
        if sensor_floor is None
        else _vector(
            case.path,
            "decisions",
            "sensor_floor",
            sensor_floor,
            model.n_sensor_faults,
            "sensor channels",
        ),
        min_excitation=_vector(
            case.path, "decisions", "min_excitation", gate, model.n_actuator_faults, "faulty inputs"
        ),
        isolation=isolation,
        max_faults=_count(case, "decisions", "max_faults", dec.get("max_faults", 2), 1),
        fit_window_s=_number(
            case.path, "decisions", "fit_window_s", dec.get("fit_window_s", FIT_WINDOW / rate)
        ),
        fit_share=_number(
            case.path, "decisions", "fit_share", dec.get("fit_share", FIT_SHARE), positive=False
        ),
    )


def calibration_settings(case: Case) -> CalibrationSettings:
    """``[calibration]`` of ``case``; the files relative to the case file."""
    cal = _table(case, "calibration", _CALIBRATION_KEYS)
    files = cal.get("files", [])
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise CaseError(f"{_where(case.path, 'calibration', 'files')} must be a list of paths.")
    paths = tuple((case.path.parent / f) for f in files)
    for p in paths:
        if not p.is_file():
            raise CaseError(f"{_where(case.path, 'calibration', 'files')}: no file {p}.")
    segment = cal.get("segment_s")
    return CalibrationSettings(
        runs=_count(case, "calibration", "runs", cal.get("runs", 6), 1),
        files=paths,
        segment_s=None
        if segment is None
        else _number(case.path, "calibration", "segment_s", segment),
        plant_tolerance=_number(
            case.path,
            "calibration",
            "plant_tolerance",
            cal.get("plant_tolerance", 0.0),
            positive=False,
        ),
        seed=_count(case, "calibration", "seed", cal.get("seed", 0), 0),
    )
