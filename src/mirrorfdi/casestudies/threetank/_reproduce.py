"""The three-tank benchmark's reproduction (`mirrorfdi reproduce threetank`,
docs/threetank.md): its isolability along the nominal loop, then MD, GD, the EKF and the UKF
diagnosing the demo scenario (pump 1's loss and level 3's bias at once) and, with
``draws``, random draws of a pump's loss and a sensor's bias held out from the tuning
(`HELD_OUT_SEED` on; the estimator's settings were chosen on seeds 100 to 105), through the
generic diagnosis of the shipped case file (`mirrorfdi.diagnosis`). This module only makes
the records and writes the report; everything it runs is generic."""

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

METHODS = ("md", "gd", "ekf", "ukf")
#: Beside the case's isolation by hypotheses, MD isolating by its per-channel thresholds:
#: what the hypotheses change.
REFERENCE = "md:thresholds"
#: The first seed of the held-out draws (`random_scenario`); the tuning used 100 to 105.
HELD_OUT_SEED = 200


def write_record(folder: Path, faults, seed: int) -> tuple[Path, Path]:
    """The closed loop under ``faults`` with the sensors' noise (``seed``), written as the
    plant's logger would (telemetry.csv) with its truth (truth.npz)."""
    import pyarrow as pa
    import pyarrow.csv

    from . import NOISE_STD, operator_telemetry, run_scenario

    run = run_scenario("demo", faults=faults, noise_std=NOISE_STD, seed=seed)
    columns, truth = operator_telemetry(run.system, run.trajectory)
    folder.mkdir(parents=True, exist_ok=True)
    pyarrow.csv.write_csv(pa.table(columns), folder / "telemetry.csv")
    np.savez_compressed(folder / "truth.npz", **truth)
    return folder / "telemetry.csv", folder / "truth.npz"


def _isolability(case, out: Path) -> dict:
    from ...diagnosis import nominal_run
    from ...geometry import default_order, isolability_along, relative_degree
    from ...plots import isolability_angles_plot, pairwise_angles_plot

    traj = nominal_run(case)
    order = default_order(relative_degree(case.model, traj.x[0]))
    report = isolability_along(case.model, traj.t, traj.x, traj.u_cmd, order=order)
    out.mkdir(parents=True, exist_ok=True)
    (out / "isolability.md").write_text(report.markdown())
    (out / "isolability.json").write_text(json.dumps(report.to_json(), indent=2) + "\n")
    isolability_angles_plot(report).savefig(out / "angles.png", dpi=110)
    pairwise_angles_plot(report).savefig(out / "pairwise.png", dpi=110)
    return {"order": order, "markdown": report.markdown()}


def reproduce(
    out: Path,
    *,
    methods=METHODS,
    draws: int = 0,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict:
    """Write the reproduction into ``out``: isolability/, demo/ (telemetry, truth and one
    diagnosis per method), draws/ when ``draws`` > 0, comparison.json, events.png and
    report.md. Returns the comparison. With MD among ``methods``, `REFERENCE` runs too."""
    from ...diagnosis import (
        alarms_from_events,
        compare_methods,
        load_case,
        method_folder,
        method_label,
    )
    from ...plots import event_timeline_plot
    from . import CASE_FILE, random_scenario, scenario

    start = time.perf_counter()
    methods = tuple(methods) + ((REFERENCE,) if "md" in methods else ())
    out.mkdir(parents=True, exist_ok=True)
    case = load_case(CASE_FILE)
    geometry = _isolability(case, out / "isolability")
    records = [("demo", *write_record(out / "demo", scenario("demo"), seed=0))]
    drawn = {}
    for k in range(draws):
        seed = HELD_OUT_SEED + k
        faults, drawn[f"draw-{seed}"] = random_scenario(seed)
        label = f"draw-{seed}"
        records.append((label, *write_record(out / "draws" / label, faults, seed)))
    demo = compare_methods(case, records[:1], methods, out, progress=progress)
    held_out = (
        compare_methods(case, records[1:], methods, out / "draws", progress=progress)
        if draws
        else None
    )
    with np.load(out / "demo" / "truth.npz") as truth:
        t = truth["t"]
        active = np.concatenate([truth["eta"] != 1.0, truth["fs"] != 0.0], axis=1)
    names = tuple(case.model.actuator_fault_names) + tuple(case.model.sensor_fault_names)
    alarms = {
        method_label(m): alarms_from_events(
            t,
            json.loads((out / "demo" / method_folder(m) / "diagnosis.json").read_text())["events"],
            names,
        )
        for m in methods
    }
    event_timeline_plot(
        t, alarms, active, names, title="three-tank demo: pump 1 at 60 % and level 3 +2 cm"
    ).savefig(out / "events.png", dpi=100)
    data = {
        "demo": demo,
        "held_out": held_out,
        "draws": drawn,
        "isolability_order": geometry["order"],
        "wall_s": time.perf_counter() - start,
    }
    (out / "comparison.json").write_text(json.dumps(data, indent=2) + "\n")
    from ._report import reproduction_report

    (out / "report.md").write_text(reproduction_report(data, geometry, methods))
    return data
