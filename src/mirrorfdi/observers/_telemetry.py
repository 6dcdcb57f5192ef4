"""Recorded telemetry from a file, checked before any observer runs.

Three formats, one set of names (those of the system, spaces as underscores):

- ``.npz``: arrays ``t`` (N,), ``y`` (N, p) and ``u_cmd`` (N, m) (or ``u_applied``, used
  only when no command was recorded), as `mirrorfdi simulate` writes them; optional truth
  ``x``, ``eta``, ``fa``, ``fs``.
- ``.csv`` (header row) and ``.parquet``: a column ``t``, one column per output named
  after ``system.output_names`` and one per input named ``u_`` + ``system.input_names``.
  For the spacecraft: ``t`` (s), ``roll``, ``pitch``, ``yaw`` (rad), ``roll_rate``,
  ``pitch_rate``, ``yaw_rate`` (rad/s), ``u_wheel_1`` .. ``u_wheel_4`` (commanded torque,
  N m). A column ``u_...`` that is not one of the model's inputs is refused (an input the
  model does not have cannot be accounted for); other columns are ignored.

Optional signals besides the model's outputs and inputs (``signals``: name to width, e.g.
the spacecraft's ``{"wheel_speed": 4}``) are an array ``name`` (N, width) in an ``.npz`` and
the columns ``name_1`` .. ``name_width`` in a table: all of them or none.

Empty cells / NaN mark missing samples; gaps longer than ``max_gap`` seconds cannot be
bridged by holding the last sample and are refused, as are non-increasing timestamps and
an irregular sample rate.
"""

import dataclasses
import re
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .._core.errors import ShapeError
from ..systems import AbstractControlAffineSystem


def column_name(name: str) -> str:
    return name.replace(" ", "_")


def telemetry_columns(system: AbstractControlAffineSystem) -> tuple[list[str], list[str]]:
    """The output and input column names a CSV or Parquet file must have."""
    outputs = [column_name(n) for n in system.output_names]
    inputs = ["u_" + column_name(n) for n in system.input_names]
    return outputs, inputs


def signal_columns(name: str, width: int) -> list[str]:
    """The table columns of an optional signal: ``name_1`` .. ``name_width``."""
    return [f"{name}_{i}" for i in range(1, width + 1)]


@dataclasses.dataclass(frozen=True)
class Telemetry:
    """Telemetry at a fixed rate: ``t`` (N,), ``y`` (N, p), ``u`` (N, m); ``input_kind`` is
    ``"u_cmd"`` or ``"u_applied"``; ``truth`` holds x, eta, fa, fs when the file has them;
    ``signals`` the optional signals the file has, each (N, width)."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    input_kind: str
    truth: dict | None
    path: Path
    signals: dict = dataclasses.field(default_factory=dict)

    @property
    def sample_step(self) -> float:
        return float((self.t[-1] - self.t[0]) / (len(self.t) - 1))

    @property
    def missing(self) -> np.ndarray:
        complete = np.isfinite(self.y).all(1) & np.isfinite(self.u).all(1)
        for a in self.signals.values():
            complete &= np.isfinite(a).all(1)
        return ~complete


def _read_npz(path, system, signals):
    # the file handle is ours, so that a file NumPy cannot parse is still closed
    with open(path, "rb") as handle:
        try:
            data = np.load(handle)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
            detail = str(err) or type(err).__name__  # an empty file raises a bare EOFError
            raise ValueError(f"cannot read telemetry {path} as .npz: {detail}") from err
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError(f"telemetry {path} holds one array, not the arrays of an .npz.")
        with data:
            keys = set(data.files)
            missing = {"t", "y"} - keys
            if missing or not keys & {"u_cmd", "u_applied"}:
                raise ValueError(
                    f"telemetry {path} must hold arrays t, y and u_cmd (or u_applied); it "
                    f"holds {sorted(keys)}."
                )
            kind = "u_cmd" if "u_cmd" in keys else "u_applied"
            used = ["y", kind] + [k for k in signals if k in keys]
            used += ["x", "eta", "fa", "fs"] if {"x", "eta", "fa", "fs"} <= keys else []

            def numeric(key):  # only the arrays used are converted; others may be anything
                try:
                    return np.asarray(data[key], dtype=float)
                except (TypeError, ValueError) as err:
                    raise ValueError(
                        f"telemetry {path}: array {key!r} is not numeric ({err})."
                    ) from err

            arrays = {k: numeric(k) for k in used} | {"t": np.asarray(data["t"])}
    truth = None
    if "x" in arrays:
        truth = {k: arrays[k] for k in ("x", "eta", "fa", "fs")}
        bad = [k for k, v in truth.items() if v.shape[:1] != arrays["t"].shape]
        if bad:
            raise ValueError(
                f"telemetry {path}: the truth arrays {bad} do not have one row per sample of t "
                f"({arrays['t'].shape[0]})."
            )
    found = {k: arrays[k] for k in signals if k in arrays}
    for name, a in found.items():
        if a.shape != (arrays["t"].shape[0], signals[name]):
            raise ShapeError(
                f"telemetry {path}: {name} must have shape (N, {signals[name]}) with N = "
                f"{arrays['t'].shape[0]} samples of t, got {a.shape}."
            )
    return arrays["t"], arrays["y"], arrays[kind], kind, truth, found


def _refuse_unknown_columns(path, names, inputs, signals):
    """Columns that look like an input or a signal the model does not have."""
    for c in names:
        if c.startswith("u_") and c not in inputs:
            raise ValueError(
                f"telemetry {path} has the column {c!r}, an input the model does not have "
                f"(its inputs: {', '.join(inputs)}): what that input does cannot be accounted "
                "for, so the file is refused. Remove the column if it is not an input."
            )
        for name, width in signals.items():
            match = re.fullmatch(re.escape(name) + r"_(\d+)", c)
            if match and not 1 <= int(match.group(1)) <= width:
                raise ValueError(
                    f"telemetry {path} has the column {c!r}, but the model has {width} of "
                    f"them: {', '.join(signal_columns(name, width))}."
                )


def _read_table(path, system, signals, columns=None):
    import pyarrow.csv
    import pyarrow.parquet

    try:
        if path.suffix.lower() == ".csv":
            table = pyarrow.csv.read_csv(path)
        else:
            table = pyarrow.parquet.read_table(path)
    except Exception as err:  # pyarrow raises its own error types per format
        raise ValueError(f"cannot read telemetry {path}: {err}") from err
    time, outputs, inputs = ("t", *telemetry_columns(system)) if columns is None else columns
    # spaces around a name are an export's, not the name's
    table = table.rename_columns([c.strip() for c in table.column_names])
    names = table.column_names
    twice = sorted({c for c in names if names.count(c) > 1})
    if twice:
        raise ValueError(f"telemetry {path}: the columns {twice} appear more than once.")
    if table.num_rows == 0:
        raise ValueError(
            f"telemetry {path} has no data rows (a header with the columns {names} and "
            "nothing under it)."
        )
    if columns is None:  # with the case's own names, any other column is the user's
        _refuse_unknown_columns(path, names, inputs, signals)
    found = set(names)
    absent = [c for c in [time, *outputs, *inputs] if c not in found]
    if absent:
        hint = ""
        if len(names) == 1 and any(sep in names[0] for sep in ";\t|"):
            hint = " Its one column looks like several: are they separated by commas?"
        raise ValueError(
            f"telemetry {path} lacks the columns {absent}; expected {time} (s), the outputs "
            f"{outputs} and the commanded inputs {inputs}; it has {table.column_names}.{hint}"
        )

    def col(name):
        try:
            return table.column(name).to_numpy(zero_copy_only=False).astype(float)
        except (TypeError, ValueError) as err:
            raise ValueError(f"telemetry {path}: column {name!r} is not numeric ({err}).") from err

    y = np.stack([col(c) for c in outputs], axis=1)
    u = np.stack([col(c) for c in inputs], axis=1)
    extra = {}
    for name, width in signals.items():
        wanted = signal_columns(name, width)
        have = [c for c in wanted if c in found]
        if have and len(have) < width:
            lacking = [c for c in wanted if c not in found]
            raise ValueError(
                f"telemetry {path} has the columns {have} but lacks {lacking}: the {name} "
                f"columns come all {width} ({wanted[0]} .. {wanted[-1]}) or none."
            )
        if have:
            extra[name] = np.stack([col(c) for c in wanted], axis=1)
    return table.column(time).to_numpy(zero_copy_only=False), y, u, "u_cmd", None, extra


def _seconds(t: np.ndarray, path) -> tuple[np.ndarray, float]:
    """The time column as float64 seconds, and the relative precision it was stored with."""
    if not (np.issubdtype(t.dtype, np.floating) or np.issubdtype(t.dtype, np.integer)):
        raise ValueError(
            f"telemetry {path}: t must hold seconds as numbers, got values of type {t.dtype} "
            "(store a timestamp column as seconds since the first sample)."
        )
    precision = np.finfo(t.dtype).eps if np.issubdtype(t.dtype, np.floating) else 0.0
    return t.astype(float), max(float(precision), float(np.finfo(float).eps))


def check_fixed_rate(t: np.ndarray, where: str, precision: float = np.finfo(float).eps) -> float:
    """The sample step of increasing times ``t`` (s), or an error naming the first step that
    is not it. Timestamps written as t0 + k delta carry rounding of a unit of ``precision``
    times |t| each, so a step (and the typical step it is compared with) of a few; anything
    more than a millionth of a sample besides is a different sample rate or a dropped
    sample."""
    steps = np.diff(t)
    typical = float(np.median(steps))  # a dropped sample must not move the reference
    rounding = 8 * precision * float(np.max(np.abs(t)))
    off = np.abs(steps - typical) > 1e-6 * typical + rounding
    if off.any():
        k = int(np.argmax(off))
        raise ValueError(
            f"{where} must be at a fixed sample rate: the typical step is {typical:.9g} s but "
            f"t[{k + 1}] - t[{k}] = {steps[k]:.9g} s ({steps[k] / typical:.3g} steps). "
            "Resample it, or mark missing samples as NaN rows of y and u instead of removing "
            "them."
        )
    return float((t[-1] - t[0]) / (len(t) - 1))


def read_telemetry(
    path: Path | str,
    system: AbstractControlAffineSystem,
    *,
    max_gap: float = 1.0,
    signals: Mapping[str, int] | None = None,
    columns: tuple[str, Sequence[str], Sequence[str]] | None = None,
) -> Telemetry:
    """Read and check telemetry (``.npz``, ``.csv`` or ``.parquet``) for ``system``, with
    the optional ``signals`` (name: width) when the file has them. ``columns`` (time,
    outputs, inputs) names a table's columns instead of the default names (a case file's
    ``[telemetry]``); other columns are then ignored."""
    path = Path(path)
    signals = dict(signals or {})
    if not path.is_file():
        raise ValueError(f"telemetry file {path} does not exist.")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        t, y, u, kind, truth, extra = _read_npz(path, system, signals)
    elif suffix in (".csv", ".parquet"):
        t, y, u, kind, truth, extra = _read_table(path, system, signals, columns)
    else:
        raise ValueError(f"telemetry {path}: expected a .npz, .csv or .parquet file.")
    if t.ndim != 1:
        raise ShapeError(f"telemetry {path}: t must have shape (N,), got {t.shape}.")
    if len(t) < 2:
        raise ValueError(
            f"telemetry {path} has {'no data rows' if len(t) == 0 else 'one data row'}: at "
            "least two are needed, to know its sample rate."
        )
    t, precision = _seconds(t, path)
    for name, a, width in (("y", y, system.n_outputs), ("u", u, system.n_inputs)):
        if a.shape != (len(t), width):
            raise ShapeError(
                f"telemetry {path}: {name} must have shape ({len(t)}, {width}), got {a.shape}."
            )
    if not np.isfinite(t).all():
        k = int(np.argmin(np.isfinite(t)))
        raise ValueError(f"telemetry {path}: time must be finite, t[{k}] = {t[k]}.")
    steps = np.diff(t)
    if (steps <= 0).any():
        k = int(np.argmax(steps <= 0))
        raise ValueError(
            f"telemetry {path}: time must increase, but t[{k + 1}] = {t[k + 1]:.9g} s follows "
            f"t[{k}] = {t[k]:.9g} s."
        )
    delta = check_fixed_rate(t, f"telemetry {path}", precision)
    if precision > np.finfo(float).eps:  # stored in single precision: on the grid it meant
        t = t[0] + delta * np.arange(len(t))
    named = {"y": (y, system.output_names), "u": (u, system.input_names)}
    named |= {k: (a, signal_columns(k, a.shape[1])) for k, a in extra.items()}
    for what, (a, labels) in named.items():
        infinite = np.isinf(a)
        if infinite.any():
            k, j = np.argwhere(infinite)[0]
            raise ValueError(
                f"telemetry {path}: {what} holds {a[k, j]} ({column_name(labels[j])} at t = "
                f"{t[k]:.6g} s); a missing sample is an empty cell or NaN, not infinity."
            )
        empty = np.isnan(a).all(axis=0)
        if empty.any():
            raise ValueError(
                f"telemetry {path}: {column_name(labels[int(np.argmax(empty))])} holds no "
                "value at all."
            )
    tel = Telemetry(t=t, y=y, u=u, input_kind=kind, truth=truth, path=path, signals=extra)
    missing = tel.missing
    if missing[0]:
        raise ValueError(
            f"telemetry {path}: the first row has NaN in y, u or a signal: nothing to hold."
        )
    edges = np.diff(np.concatenate([[0], missing.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        gap = t[min(b, len(t) - 1)] - t[a - 1]
        if gap > max_gap:
            raise ValueError(
                f"telemetry {path}: {b - a} missing rows from t = {t[a]:.6g} s span "
                f"{gap:.6g} s, longer than the {max_gap:g} s that holding the last sample "
                "can bridge."
            )
    return tel
