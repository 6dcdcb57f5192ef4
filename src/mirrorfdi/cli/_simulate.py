"""`mirrorfdi simulate` for a case study that needs no options of its own (the three
tanks): run its scenario, write the trajectory, its figure and the telemetry a data logger
would record."""

import json
import time
from pathlib import Path

import numpy as np


def simulate_case(
    name: str,
    study,
    *,
    scenario: str,
    out: Path,
    horizon: float,
    dt: float,
    noise: float,
    seed: int,
    telemetry_every: int,
    console,
) -> None:
    """Write ``trajectory.npz``, ``trajectory.png``, ``trajectory.json``,
    ``telemetry.csv`` (``t``, then the outputs and the inputs by the model's names, every
    ``telemetry_every``-th sample) and ``truth.npz`` into ``out``."""
    import pyarrow as pa
    import pyarrow.csv

    from .. import __version__

    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with console.status(f"Simulating {name} scenario {scenario}: {horizon:g} s at dt = {dt:g} s"):
        run = study.run_scenario(scenario, horizon=horizon, dt=dt, noise_std=noise, seed=seed)
    wall = time.perf_counter() - start
    traj = run.trajectory
    arrays = traj.arrays()
    np.savez_compressed(out / "trajectory.npz", **arrays, reference=run.reference)
    columns, truth = study.operator_telemetry(run.system, traj, telemetry_every)
    pyarrow.csv.write_csv(pa.table(columns), out / "telemetry.csv")
    np.savez_compressed(out / "truth.npz", **truth)
    tracking = figure_and_tracking(run, out, f"{name}, scenario {scenario}", console)
    summary = {
        "system": name,
        "scenario": scenario,
        "horizon_s": horizon,
        "dt_s": dt,
        "n_samples": int(arrays["t"].size),
        "noise_std": noise,
        "seed": seed,
        "telemetry_rate_hz": 1.0 / (telemetry_every * dt),
        "max_abs_tracking_error": tracking,
        "wall_s": wall,
        "mirrorfdi_version": __version__,
    }
    (out / "trajectory.json").write_text(json.dumps(summary, indent=2) + "\n")
    worst = max(tracking.values())
    console.print(
        f"[green]wrote[/] {out}/trajectory.npz, trajectory.png, trajectory.json, "
        f"telemetry.csv, truth.npz ({arrays['t'].size} samples, {wall:.1f} s wall; max "
        f"tracking error {worst * run.scale:.3g} {run.unit})"
    )


def figure_and_tracking(run, out: Path, title: str, console) -> dict:
    """Draw ``out/trajectory.png`` of a `CaseStudyRun`; return the largest tracking error of
    each tracked state (its units)."""
    from ..plots import trajectory_plot

    traj = run.trajectory
    with console.status("Drawing trajectory.png"):
        trajectory_plot(
            traj,
            run.system,
            reference=run.reference,
            tracked=run.tracked,
            scale=run.scale,
            unit=run.unit,
            input_unit=run.input_unit,
            title=title,
        ).savefig(out / "trajectory.png", dpi=110)
    error = np.asarray(traj.x)[:, list(run.tracked)] - run.reference
    names = [run.system.state_names[i] for i in run.tracked]
    return dict(zip(names, np.abs(error).max(0).tolist()))
