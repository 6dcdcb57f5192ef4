"""Methods side by side on records whose truth is known: every method diagnoses every
record (`diagnose`, the same calibration source for all), and the results are scored and
tabulated (`compare_methods`). What a case study's reproduction runs on its scenarios."""

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..metrics import markdown_table
from ._case import Case
from ._diagnose import channels, diagnose


def alarms_from_events(t: np.ndarray, events: list[dict], names: Sequence[str]) -> np.ndarray:
    """The alarm (N, c) that diagnosis.json's ``events`` describe on the samples ``t``: on
    from each event's detection to its clearing (or the end)."""
    alarm = np.zeros((len(t), len(names)), dtype=bool)
    for e in events:
        end = np.inf if e["cleared_at"] is None else e["cleared_at"]
        alarm[:, list(names).index(e["channel"])] |= (t >= e["detected_at"]) & (t < end)
    return alarm


def score(result: dict, truth: dict, model) -> dict:
    """One diagnosis against its truth: fault windows detected and missed, the largest
    delay, false alarms, the channels isolated without a fault and the faulty ones not
    isolated, and each fault's size error (effectiveness for an actuator, output units for
    a sensor: the event's size against the truth's value at its detection)."""
    names, kinds = channels(model)
    m = result["metrics"]
    faulty = [n for n, v in m["channels"].items() if v["windows"]]
    t = truth["t"]
    size_error = {}
    for e in result["events"]:
        if e["channel"] not in faulty:
            continue
        j = names.index(e["channel"])
        k = min(int(np.searchsorted(t, e["detected_at"])), len(t) - 1)
        if kinds[j] == "actuator":
            size_error[e["channel"]] = abs(e["size"] - float(truth["eta"][k, j]))
        else:
            jj = j - model.n_actuator_faults
            size_error[e["channel"]] = abs(e["size"] - float(truth["fs"][k, jj]))
    delays = [d for v in m["channels"].values() for d in v["delays_s"]]
    return {
        "windows": m["faults"],
        "detected": m["detected"],
        "missed": m["missed"],
        "max_delay_s": max(delays) if delays else None,
        "false_alarms": m["false_alarms"],
        "wrongly_isolated": [n for n in result["isolated"] if n not in faulty],
        "not_isolated": [n for n in faulty if n not in result["isolated"]],
        "size_error": size_error,
    }


def method_label(method: str) -> str:
    """How a table names ``method``: ``md`` as MD, ``md:thresholds`` as MD (thresholds)."""
    name, _, isolation = method.partition(":")
    return name.upper() + (f" ({isolation})" if isolation else "")


def method_folder(method: str) -> str:
    """The folder `compare_methods` writes ``method``'s diagnosis into: ``md``, or
    ``md-thresholds`` for ``md:thresholds``."""
    return method.replace(":", "-")


def compare_methods(
    case: Case,
    records: Sequence[tuple[str, Path, Path]],
    methods: Sequence[str],
    out: Path,
    *,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict:
    """Diagnose every ``(label, telemetry, truth.npz)`` record with every method into
    ``out/label/method``; a method is an estimator (md, gd, ekf, ukf) with the case's
    isolation, or ``estimator:isolation`` (``md:thresholds``) with the one it names (its
    folder then ``md-thresholds``, `method_folder`). Returns ``{"runs": [...],
    "by_method": {...}}`` and writes it as comparison.json."""
    runs = []
    total = len(records) * len(methods)
    for i, (label, telemetry, truth_path) in enumerate(records):
        with np.load(truth_path) as data:
            truth = {k: np.asarray(data[k]) for k in ("t", "eta", "fa", "fs")}
        for j, method in enumerate(methods):
            if progress is not None:
                progress(i * len(methods) + j, total, f"{label} {method_label(method)}")
            estimator, _, isolation = method.partition(":")
            result = diagnose(
                case,
                telemetry,
                out / label / method_folder(method),
                method=estimator,
                isolation=isolation or None,
                truth=truth_path,
            )
            runs.append({"record": label, "method": method, **score(result, truth, case.model)})
    if progress is not None:
        progress(total, total, "done")
    by_method = {}
    for method in methods:
        mine = [r for r in runs if r["method"] == method]
        sizes = [(c, v) for r in mine for c, v in r["size_error"].items()]
        delays = [r["max_delay_s"] for r in mine if r["max_delay_s"] is not None]
        by_method[method] = {
            "records": len(mine),
            "windows": sum(r["windows"] for r in mine),
            "detected": sum(r["detected"] for r in mine),
            "false_alarms": sum(r["false_alarms"] for r in mine),
            "records_with_wrong_isolation": sum(bool(r["wrongly_isolated"]) for r in mine),
            "max_delay_s": max(delays) if delays else None,
            "median_eta_error": _median([v for c, v in sizes if _is_actuator(case, c)]),
            "median_sensor_error": _median([v for c, v in sizes if not _is_actuator(case, c)]),
        }
    data = {"runs": runs, "by_method": by_method}
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.json").write_text(json.dumps(data, indent=2) + "\n")
    return data


def _is_actuator(case, name) -> bool:
    return name in case.model.actuator_fault_names


def _median(values):
    return float(np.median(values)) if values else None


def comparison_table(data: dict, sensor_scale: float = 1.0, sensor_unit: str = "") -> str:
    """The by-method table of `compare_methods` as markdown."""
    unit = f" ({sensor_unit})" if sensor_unit else ""
    rows = []
    for method, b in data["by_method"].items():
        sensor = b["median_sensor_error"]
        rows.append(
            [
                method_label(method),
                f"{b['detected']}/{b['windows']}",
                b["max_delay_s"],
                b["false_alarms"],
                f"{b['records_with_wrong_isolation']}/{b['records']}",
                b["median_eta_error"],
                None if sensor is None else sensor * sensor_scale,
            ]
        )
    return markdown_table(
        [
            "method",
            "faults detected",
            "largest delay (s)",
            "false alarms",
            "records with a wrong isolation",
            "median eta error at detection",
            f"median sensor-size error{unit}",
        ],
        rows,
    )


def runs_table(data: dict) -> str:
    """Every record and method: what was missed, isolated wrongly, and the delay."""
    rows = [
        [
            r["record"],
            method_label(r["method"]),
            f"{r['detected']}/{r['windows']}",
            r["max_delay_s"],
            r["false_alarms"],
            ", ".join(r["wrongly_isolated"]) or "none",
        ]
        for r in data["runs"]
    ]
    return markdown_table(
        ["record", "method", "detected", "largest delay (s)", "false alarms", "wrongly isolated"],
        rows,
    )
