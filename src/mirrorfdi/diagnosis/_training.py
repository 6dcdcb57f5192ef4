r"""Learned features for a case (`mirrorfdi train --case CASE.toml`): random fault runs of
the case's own closed loop, and the existing learning code (`mirrorfdi.learning`) on them.

The optional ``[training]`` table of the case file:

```toml
[training]
runs = 192                # training runs (and validation_runs = 32, test_runs = 32)
horizon_s = 1800.0        # per run (default: [simulation] horizon_s)
sample_step_s = 2.5       # the samples the networks learn from (default: 1 / (4 lambda))
max_steps = 3000          # optimiser steps per network
mode = "basis"            # or "regression" (docs/learning.md)
seed = 0
```

What is drawn, when the file does not say, is the spacecraft case study's distribution in
the units of the case: a loss of effectiveness of eta in [0.1, 1], a bias of 0.5 to 2
input scales on a faulty input, sensor faults of 1 to 8 sensor scales (bias, drift or
sinusoid), and every time (windows, ramps, intermittence, sinusoid periods, segments) the
spacecraft's in units of its observer's time constant (0.2 s) times the case's $1/\lambda$.
The networks are the spacecraft's: the actuator network passes each faulty input through
(divided by its scale: the exact basis of a loss of effectiveness) beside 12 learned
features at RMS 0.2, the sensor network's 12 learned ones at RMS 0.01 beside the
constant; their inputs are the state perturbed by a hundredth of its RMS along the nominal
run (an observer's error), and the input. These are starting points carried over, not
choices tuned on the case.
"""

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ._case import Case, CaseError, _number, _where
from ._settings import _count, _table, estimator_settings

#: The spacecraft's observer time constant (s), the unit its training times are tuned in.
SPACECRAFT_TIME_CONSTANT = 0.2
_TRAINING_KEYS = {
    "runs",
    "validation_runs",
    "test_runs",
    "horizon_s",
    "sample_step_s",
    "max_steps",
    "mode",
    "seed",
}


def _scaled_distribution(time_factor: float, input_scale: float, sensor_scale: float):
    from ..systems import ScenarioDistribution

    d = ScenarioDistribution()

    def times(pair):
        return (pair[0] * time_factor, pair[1] * time_factor)

    return dataclasses.replace(
        d,
        rise_range=times(d.rise_range),
        period_range=times(d.period_range),
        min_duration=d.min_duration * time_factor,
        sensor_frequency_hz=(
            d.sensor_frequency_hz[0] / time_factor,
            d.sensor_frequency_hz[1] / time_factor,
        ),
        bias_range=(0.5 * input_scale, 2.0 * input_scale),
        sensor_size_range=(1.0 * sensor_scale, 8.0 * sensor_scale),
    )


def training_setup(case: Case, *, quick: bool = False):
    """``(DatasetSpec, {"fa": TrainConfig, "fs": TrainConfig}, scales)`` of ``case``
    (module docstring); ``quick``: 24 / 8 / 8 runs and 400 steps."""
    from ..learning import DatasetSpec, TrainConfig
    from ._case import nominal_run
    from ._estimator import channel_scales

    table = _table(case, "training", _TRAINING_KEYS)
    settings = estimator_settings(case)
    tau = 1.0 / settings.rate
    nominal = nominal_run(case)
    input_scale, sensor_scale = channel_scales(case, settings, nominal)
    model = case.model
    step = _number(case.path, "training", "sample_step_s", table.get("sample_step_s", tau / 4))
    every = round(step / case.dt)
    if every < 1 or abs(every * case.dt - step) > 1e-6 * step:
        raise CaseError(
            f"{_where(case.path, 'training', 'sample_step_s')} = {step:g} s is not a whole "
            f"number of the case's steps dt_s = {case.dt:g} s."
        )
    horizon = _number(case.path, "training", "horizon_s", table.get("horizon_s", case.horizon))
    horizon = every * case.dt * max(1, round(horizon / (every * case.dt)))
    counts = (24, 8, 8) if quick else (192, 32, 32)
    n_train, n_val, n_test = (
        _count(case, "training", k, table.get(k, c), 1)
        for k, c in zip(("runs", "validation_runs", "test_runs"), counts)
    )
    x_rms = np.sqrt(np.mean(np.square(np.asarray(nominal.x)), axis=0))
    spec = DatasetSpec(
        n_train=n_train,
        n_validation=n_val,
        n_test=n_test,
        horizon=horizon,
        dt=case.dt,
        sample_every=every,
        measurement_noise=tuple(float(v) for v in case.noise_std),
        state_perturbation=tuple(float(v) for v in 1e-2 * x_rms),
        seed=_count(case, "training", "seed", table.get("seed", 0), 0),
        distribution=_scaled_distribution(
            tau / SPACECRAFT_TIME_CONSTANT,
            float(np.median(input_scale)),
            float(np.median(sensor_scale)),
        ),
    )
    mode = table.get("mode", "basis")
    if mode not in ("basis", "regression"):
        raise CaseError(
            f"{_where(case.path, 'training', 'mode')} {mode!r}: expected basis or regression."
        )
    max_steps = _count(case, "training", "max_steps", table.get("max_steps", 3000), 1)
    common = TrainConfig(
        mode=mode,
        max_steps=min(max_steps, 400) if quick else max_steps,
        segment=5.0 * tau / SPACECRAFT_TIME_CONSTANT,
    )
    faulty = list(model.actuator_fault_inputs)
    actuator = dataclasses.replace(
        common,
        passthrough=tuple(model.n_states + j for j in faulty),
        passthrough_scale=tuple(float(v) for v in input_scale),
        learned_rms=0.2,
    )
    sensor = dataclasses.replace(common, learned_rms=0.01)
    return spec, {"fa": actuator, "fs": sensor}, (input_scale, sensor_scale)


def train_case(
    case: Case,
    out: Path,
    *,
    quick: bool = False,
    mode: str | None = None,
    progress: Callable[..., None] | None = None,
) -> dict:
    """Simulate (or reuse, `mirrorfdi.learning.load_or_generate`) the training runs in
    ``out/data.npz``, train both networks, write them into ``out`` (`save_estimators`) and
    return their metadata. ``mode`` replaces ``[training] mode``; ``progress(stage, done,
    total[, loss])`` as `mirrorfdi train` takes it (stages ``data``, ``fa``, ``fs``)."""
    import jax.numpy as jnp

    from ..learning import load_or_generate, save_estimators, train_estimators

    out = Path(out)
    spec, configs, (input_scale, sensor_scale) = training_setup(case, quick=quick)
    if mode is not None:
        configs = {t: dataclasses.replace(c, mode=mode) for t, c in configs.items()}
    report = None if progress is None else (lambda stage: lambda *a: progress(stage, *a))
    data = load_or_generate(
        out / "data.npz",
        case.model,
        case.controller,
        jnp.asarray(case.initial_state),
        spec,
        progress=None if report is None else report("data"),
    )
    results, trained = train_estimators(data, configs, progress=progress)
    info = {
        "case": case.name,
        "case_file": str(case.path),
        "data_seed": spec.seed,
        "dataset": spec.to_json(),
        "input_scale": [float(v) for v in input_scale],
        "sensor_scale": [float(v) for v in sensor_scale],
        "quick": quick,
        **trained,
    }
    save_estimators(out, case.model, results["fa"].estimator, results["fs"].estimator, info)
    return json.loads((out / "metadata.json").read_text())
