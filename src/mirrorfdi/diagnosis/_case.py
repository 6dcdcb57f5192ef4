"""A case file: everything the generic commands need to know about a user's own system,
written once in TOML (read with the standard library's `tomllib`).

```toml
[model]
class = "mypackage.pumps:PumpRig"   # an AbstractControlAffineSystem subclass
path = "src"                         # optional: searched for the module, relative to this file
parameters = { area = 0.0154 }       # keywords of the class

[controller]                         # the loop of the fault-free calibration runs
class = "mypackage.pumps:LevelLoop"  # an AbstractController; called as Class(model, **parameters)
parameters = {}
initial_state = [0.5, 0.2, 0.35]     # the plant's state at t = 0, in the model's units

[simulation]
dt_s = 0.1                           # integration and sample step
horizon_s = 1800.0                   # length of a calibration run
sample_step_s = 10.0                 # operating points of the isolability analysis

[telemetry]                          # optional: how a file names the signals
time = "t"
outputs = { h1 = "level_1_m" }       # model output name -> column (default: the same name)
inputs = { Q1 = "pump_1_m3s" }       # model input name -> column (default: the same name)
scale = { level_1_m = 0.01 }         # column -> factor to the model's units (a column in cm)
rate_hz = 10.0                       # expected sample rate, checked

[noise]
outputs = [5e-4, 5e-4, 5e-4]         # white-noise std of each output, the model's units
```

`load_case` checks every key before anything is simulated: a missing key, a class that
cannot be imported or is of the wrong kind, a value of the wrong type or size is refused
with the file, the table and the key in the message.
"""

import dataclasses
import importlib
import sys
import tomllib
from pathlib import Path

import numpy as np

from .._core.errors import ConfigurationError

_TABLES = {
    "model": {"class", "path", "parameters"},
    "controller": {"class", "path", "parameters", "initial_state"},
    "simulation": {"dt_s", "horizon_s", "sample_step_s"},
    "telemetry": {"time", "outputs", "inputs", "scale", "rate_hz"},
    "noise": {"outputs"},
    "estimator": None,  # read by the diagnosis layer; any keys
    "decisions": None,
    "calibration": None,
    "training": None,
    "case": None,
}


@dataclasses.dataclass(frozen=True)
class Case:
    """A loaded, checked case file: ``model`` and ``controller`` built, every array in the
    model's units. ``raw`` is the file's tables as read."""

    path: Path
    name: str
    model: object
    controller: object
    initial_state: np.ndarray
    dt: float
    horizon: float
    sample_step: float
    time_column: str
    output_columns: tuple[str, ...]
    input_columns: tuple[str, ...]
    column_scale: dict
    rate_hz: float | None
    noise_std: np.ndarray
    raw: dict


class CaseError(ConfigurationError):
    """A case file that cannot be used, with the key at fault named."""


def _where(path: Path, table: str, key: str | None = None) -> str:
    return f"case file {path}: [{table}]" + (f" {key}" if key else "")


def _import(path: Path, table: str, spec: str, extra_path: str | None):
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise CaseError(
            f"{_where(path, table, 'class')} must be 'package.module:Class', got {spec!r}."
        )
    module_name, _, attr = spec.partition(":")
    if extra_path is not None:
        folder = (path.parent / extra_path).resolve()
        if not folder.is_dir():
            raise CaseError(f"{_where(path, table, 'path')} {extra_path!r}: no folder {folder}.")
        if str(folder) not in sys.path:
            sys.path.insert(0, str(folder))
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise CaseError(
            f"{_where(path, table, 'class')} {spec!r}: cannot import {module_name!r} ({err}). "
            "Install it, or give [" + table + "] path, the folder that holds it."
        ) from err
    try:
        return getattr(module, attr)
    except AttributeError:
        raise CaseError(
            f"{_where(path, table, 'class')} {spec!r}: {module_name} has no {attr!r}."
        ) from None


def _number(path, table, key, value, *, positive=True):
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CaseError(f"{_where(path, table, key)} must be a number, got {value!r}.")
    if positive and not value > 0:
        raise CaseError(f"{_where(path, table, key)} must be positive, got {value!r}.")
    return float(value)


def _vector(path, table, key, value, size, what):
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CaseError(f"{_where(path, table, key)} must be numbers, got {value!r}.") from None
    if out.shape != (size,):
        raise CaseError(
            f"{_where(path, table, key)} has {out.size} values; the model has {size} {what}."
        )
    return out


def _mapping(path, table, key, value, names, what):
    value = {} if value is None else value
    if not isinstance(value, dict):
        raise CaseError(f"{_where(path, table, key)} must be a table, got {value!r}.")
    unknown = sorted(set(value) - set(names))
    if unknown:
        raise CaseError(
            f"{_where(path, table, key)} names {unknown}, not {what} of the model "
            f"({', '.join(names)})."
        )
    return tuple(str(value.get(n, n)) for n in names)


def load_case(path) -> Case:
    """Read and check the case file at ``path`` (module docstring); build its model and
    controller. Raises `CaseError` naming the table and key at fault."""
    from ..simulation import AbstractController
    from ..systems import AbstractControlAffineSystem, validate_system

    path = Path(path)
    if not path.is_file():
        raise CaseError(f"no case file {path}.")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise CaseError(f"case file {path} is not valid TOML: {err}.") from None
    unknown = sorted(set(raw) - set(_TABLES))
    if unknown:
        raise CaseError(
            f"case file {path}: unknown tables {unknown}; expected some of {sorted(_TABLES)}."
        )
    for table in ("model", "controller", "simulation"):
        if table not in raw:
            raise CaseError(f"case file {path} has no [{table}] table.")
    for table, keys in _TABLES.items():
        if keys is not None and table in raw:
            extra = sorted(set(raw[table]) - keys)
            if extra:
                raise CaseError(
                    f"{_where(path, table)} has unknown keys {extra}; expected some of "
                    f"{sorted(keys)}."
                )

    def need(table, key):
        if key not in raw[table]:
            raise CaseError(f"{_where(path, table)} has no {key!r}.")
        return raw[table][key]

    def build(table, *args):
        cls = _import(path, table, need(table, "class"), raw[table].get("path"))
        parameters = raw[table].get("parameters", {})
        if not isinstance(parameters, dict):
            raise CaseError(f"{_where(path, table, 'parameters')} must be a table.")
        try:
            return cls, cls(*args, **parameters)
        except TypeError as err:
            raise CaseError(
                f"{_where(path, table, 'parameters')}: {cls.__name__}(...) refused them: {err}."
            ) from None

    cls, model = build("model")
    if not isinstance(model, AbstractControlAffineSystem):
        raise CaseError(
            f"{_where(path, 'model', 'class')} {cls.__name__} is not an "
            "AbstractControlAffineSystem (mirrorfdi.systems)."
        )
    try:
        validate_system(model)
    except Exception as err:  # a shape error names the function
        raise CaseError(f"{_where(path, 'model')} {cls.__name__}: {err}") from None
    cls, controller = build("controller", model)
    if not isinstance(controller, AbstractController):
        raise CaseError(
            f"{_where(path, 'controller', 'class')} {cls.__name__} is not an "
            "AbstractController (mirrorfdi.simulation)."
        )
    x0 = _vector(
        path, "controller", "initial_state", need("controller", "initial_state"),
        model.n_states, "states",
    )  # fmt: skip
    sim = raw["simulation"]
    dt = _number(path, "simulation", "dt_s", need("simulation", "dt_s"))
    horizon = _number(path, "simulation", "horizon_s", need("simulation", "horizon_s"))
    step = _number(path, "simulation", "sample_step_s", sim.get("sample_step_s", dt))
    for key, value in (("horizon_s", horizon), ("sample_step_s", step)):
        if abs(value / dt - round(value / dt)) > 1e-9 * (value / dt):
            raise CaseError(
                f"{_where(path, 'simulation', key)} = {value:g} s is not a whole number of "
                f"steps dt_s = {dt:g} s."
            )
    tel = raw.get("telemetry", {})
    outputs = _mapping(path, "telemetry", "outputs", tel.get("outputs"), model.output_names,
                       "outputs")  # fmt: skip
    inputs = _mapping(path, "telemetry", "inputs", tel.get("inputs"), model.input_names,
                      "inputs")  # fmt: skip
    time_column = str(tel.get("time", "t"))
    scale = tel.get("scale", {})
    columns = set(outputs) | set(inputs)
    bad = sorted(set(scale) - columns) if isinstance(scale, dict) else None
    if bad is None or bad:
        raise CaseError(
            f"{_where(path, 'telemetry', 'scale')} must map output and input columns "
            f"({', '.join(sorted(columns))}) to factors; got {scale!r}."
        )
    scale = {c: _number(path, "telemetry", f"scale.{c}", v) for c, v in scale.items()}
    rate = tel.get("rate_hz")
    rate = None if rate is None else _number(path, "telemetry", "rate_hz", rate)
    noise = raw.get("noise", {}).get("outputs", [0.0] * model.n_outputs)
    noise = _vector(path, "noise", "outputs", noise, model.n_outputs, "outputs")
    if (noise < 0).any():
        raise CaseError(f"{_where(path, 'noise', 'outputs')} must be >= 0, got {noise.tolist()}.")
    return Case(
        path=path,
        name=str(raw.get("case", {}).get("name", path.stem)),
        model=model,
        controller=controller,
        initial_state=x0,
        dt=dt,
        horizon=horizon,
        sample_step=step,
        time_column=time_column,
        output_columns=outputs,
        input_columns=inputs,
        column_scale=scale,
        rate_hz=rate,
        noise_std=noise,
        raw=raw,
    )


def nominal_run(case: Case, *, sample_step: float | None = None):
    """The case's fault-free closed loop over its horizon, recorded every ``sample_step``
    (default: the case's ``sample_step_s``): a `mirrorfdi.simulation.Trajectory`."""
    import jax.numpy as jnp

    from ..simulation import simulate
    from ..systems import FaultScenario

    step = case.sample_step if sample_step is None else sample_step
    return simulate(
        case.model,
        case.controller,
        FaultScenario.healthy(case.model.n_actuator_faults, case.model.n_sensor_faults),
        jnp.asarray(case.initial_state),
        dt=case.dt,
        n_steps=round(case.horizon / case.dt),
        save_every=max(1, round(step / case.dt)),
    ).raise_if_diverged()
