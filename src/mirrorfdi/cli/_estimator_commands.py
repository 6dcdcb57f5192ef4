"""Commands on the estimators: `train` the learned features, `observe` a run or a file."""

import enum
import json
import time
from pathlib import Path

import numpy as np
import typer

from .. import __version__
from ._app import (
    ScenarioName,
    SystemName,
    _output_folder,
    _positive,
    app,
    console,
)


class Law(enum.StrEnum):
    md = "md"
    gd = "gd"


class Features(enum.StrEnum):
    learned = "learned"
    fixed = "fixed"


class TrainingMode(enum.StrEnum):
    basis = "basis"
    regression = "regression"


@app.command()
def train(
    system: SystemName = typer.Argument(
        None, help="Case study whose estimators to train (or --case)."
    ),
    case: Path | None = typer.Option(
        None, help="Case file (TOML) of your own system: learn its features (docs/own-system.md)."
    ),
    quick: bool = typer.Option(False, help="A small data set and few steps (under 2 minutes)."),
    mode: TrainingMode | None = typer.Option(
        None, help="Training mode (default: the case study's, per-segment basis)."
    ),
    out: Path = typer.Option(
        ...,
        callback=_output_folder,
        help="Output folder: data.npz, actuator/sensor.eqx, metadata.json.",
    ),
) -> None:
    """Train the neural fault estimators offline on simulated random fault scenarios."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from .. import casestudies

    if system is None and case is None:
        raise typer.BadParameter("name a case study (spacecraft, threetank) or give --case.")
    start = time.perf_counter()
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TextColumn("{task.fields[note]}"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        tasks = {}
        labels = {
            "data": "simulating scenarios",
            "fa": "training actuator net",
            "fs": "training sensor net",
        }

        def progress(stage, done, total, loss=None):
            if stage not in tasks:
                tasks[stage] = bar.add_task(labels[stage], total=total, note="")
            note = "" if loss is None else f"validation loss {loss:.4g}"
            bar.update(tasks[stage], completed=done, note=note)

        chosen = None if mode is None else mode.value
        if case is not None or system is not SystemName.spacecraft:
            from ..diagnosis import load_case, train_case

            path = casestudies.get(system.value).CASE_FILE if case is None else case
            meta = train_case(load_case(path), out, quick=quick, mode=chosen, progress=progress)
        else:
            study = casestudies.get(system.value)
            meta = study.train(out, quick=quick, mode=chosen, progress=progress)
    wall = time.perf_counter() - start
    losses = ", ".join(f"{k} {v:.4g}" for k, v in meta["validation_loss"].items())
    console.print(
        f"[green]wrote[/] {out}/actuator.eqx, sensor.eqx, metadata.json ({meta['mode']} mode; "
        f"validation loss as a fraction of the target variance: {losses}; {wall:.0f} s)"
    )


@app.command()
def observe(
    system: SystemName = typer.Argument(None, help="Case study to observe (or --case)."),
    case: Path | None = typer.Option(
        None, help="Case file (TOML) of your own system: observe --telemetry with its estimator."
    ),
    method: str = typer.Option("md", help="Case: estimator md, gd, ekf or ukf."),
    scenario: ScenarioName = typer.Option(ScenarioName.B, help="Fault scenario."),
    law: Law = typer.Option(Law.md, help="Adaptation: mirror descent (md) or gradient (gd)."),
    features: Features = typer.Option(Features.learned, help="Fault-estimator features."),
    trained: Path | None = typer.Option(
        None,
        help="Learned features: a folder written by `mirrorfdi train` (default: the shipped "
        "ones for the spacecraft; a case's fixed features, or its [estimator] trained).",
    ),
    noise: float = typer.Option(
        0.0, min=0.0, help="White measurement-noise std on attitude (rad) and rates (rad/s)."
    ),
    seed: int = typer.Option(0, help="Seed of the measurement noise."),
    horizon: float = typer.Option(60.0, callback=_positive, help="Simulated time (s)."),
    telemetry: Path | None = typer.Option(
        None,
        help="Run offline on this telemetry (.npz with t, y, u_cmd; or .csv / .parquet, "
        "docs/decisions.md) instead of simulating.",
    ),
    substeps: int = typer.Option(1, min=1, help="Telemetry: observer steps per telemetry sample."),
    step_share: float | None = typer.Option(
        None,
        callback=_positive,
        help="RK4 steps per sample as the sensor law's stiffness asks: step length times its "
        "rate at most this (`mirrorfdi diagnose` uses 1; docs/adaptation.md). Default: the "
        "observer's fixed count.",
    ),
    window: float | None = typer.Option(
        None,
        callback=_positive,
        help="Sliding window of the effectiveness estimate (s; default: the case study's "
        "decision setting, docs/decisions.md).",
    ),
    smooth: float | None = typer.Option(
        None,
        min=0.0,
        help="Trailing mean of u and fa_hat before the effectiveness ratio (s; 0: none; "
        "default: the case study's, at most --window).",
    ),
    min_excitation: float | None = typer.Option(
        None,
        min=0.0,
        help="Hold eta_hat where the input's RMS over the window is below this (units of u, "
        "N m for the spacecraft; 0: never; default: the case study's).",
    ),
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Output folder (created if missing)."
    ),
) -> None:
    """Estimate faults with the adaptive observer, co-simulated in closed loop or offline on
    telemetry; write estimates.npz, estimates.png, metrics.json (and lyapunov.png)."""
    import jax

    from .. import casestudies
    from ..decisions import effectiveness, excitation
    from ..metrics import estimation_metrics
    from ..observers import from_trajectory, lyapunov_monitor, observe_telemetry, read_telemetry
    from ..plots import estimates_plot, lyapunov_plot

    if (system is None) == (case is None):
        raise typer.BadParameter("name a case study (spacecraft, threetank) or give --case FILE.")
    if case is not None or system is not SystemName.spacecraft:
        if telemetry is None:
            raise typer.BadParameter(
                "--telemetry FILE: a case's estimator runs offline on a recorded file "
                "(simulate one with mirrorfdi simulate)."
            )
        _observe_case(system, case, method, telemetry, trained, out)
        return
    study = casestudies.get(system.value)
    model = study.Spacecraft()
    window = study.ETA_SETTINGS["window"] if window is None else window
    # a shorter --window alone shortens the default mean with it
    smooth = min(study.ETA_SETTINGS["smooth"], window) if smooth is None else smooth
    if smooth > window:
        raise typer.BadParameter(f"--smooth {smooth:g} s must not exceed --window {window:g} s.")
    if min_excitation is None:
        min_excitation = study.ETA_SETTINGS.get("min_excitation", 0.0)
    # the file is read and checked before the seconds of gain design
    tel = None if telemetry is None else read_telemetry(telemetry, model)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with console.status("Designing the observer gain (contraction LMI)"):
        observer = study.observer(
            model, law.value, features.value, trained=trained, step_share=step_share
        )
        design = study.observer_design()
    truth, fault_masks, input_key = None, None, "u_cmd"
    if telemetry is None:
        with console.status(
            f"Co-simulating {system.value} scenario {scenario.value} with the {law.value} "
            f"observer: {horizon:g} s (the first run includes compilation)"
        ):
            case = study.run_scenario(
                scenario.value, horizon=horizon, noise_std=noise, seed=seed, observer=observer
            )
            traj = case.trajectory
            run = from_trajectory(model, observer, traj).raise_if_diverged()
        truth = {k: np.asarray(getattr(traj, k)) for k in ("x", "eta", "fa", "fs")}
        chosen = study.scenario(scenario.value)
        fault_masks = (
            np.asarray(jax.vmap(chosen.actuator_active)(traj.t)),
            np.asarray(jax.vmap(chosen.sensor_active)(traj.t)),
        )
    else:
        t, y, u, input_key, truth = tel.t, tel.y, tel.u, tel.input_kind, tel.truth
        with console.status(f"Observing {telemetry} offline ({t.size} samples, {law.value})"):
            run = observe_telemetry(model, observer, t, y, u, substeps=substeps)
            run.raise_if_diverged()
        if truth is not None:
            fault_masks = (
                (truth["eta"] != 1.0) | (truth["fa"] != 0.0),
                truth["fs"] != 0.0,
            )
    estimates = run.arrays()
    eta_hat = effectiveness(
        estimates["t"],
        np.asarray(run.u),
        estimates["fa_hat"],
        window=window,
        smooth=smooth,
        min_excitation=min_excitation,
    )
    # what each eta_hat had to go on (the input RMS its ratio divides by)
    torque_rms = excitation(estimates["t"], np.asarray(run.u), window=window, smooth=smooth)
    np.savez_compressed(out / "estimates.npz", **estimates, eta_hat=eta_hat, excitation=torque_rms)
    label = f"{system.value}, {law.value} law, {features.value} features, " + (
        f"scenario {scenario.value}" if telemetry is None else f"telemetry {telemetry.name}"
    )
    with console.status("Drawing estimates.png"):
        estimates_plot(
            model,
            estimates,
            truth,
            eta_hat=eta_hat,
            scale=180 / np.pi,
            unit="deg",
            input_unit="N m",
            title=label,
        ).savefig(out / "estimates.png", dpi=110)
    summary = {
        "system": system.value,
        "mode": "co-simulated" if telemetry is None else "telemetry",
        "scenario": scenario.value if telemetry is None else None,
        "telemetry": None if telemetry is None else str(telemetry),
        "input": input_key,
        "law": law.value,
        "features": features.value,
        "step_share": step_share,
        "noise_std": noise if telemetry is None else None,
        "seed": seed if telemetry is None else None,
        "n_samples": int(estimates["t"].size),
        "missing_samples": int(estimates["missing"].sum()),
        "eta_window_s": window,
        "eta_smooth_s": smooth,
        "eta_min_excitation": min_excitation,
        "observer": {
            **study.OBSERVER_DEFAULTS,
            **(study.LEARNED_OVERRIDES if features is Features.learned else {}),
            "input_scale": study.INPUT_SCALE if features is Features.fixed else None,
            "trained": None if features is Features.fixed else str(trained or study.TRAINED_DIR),
            "contraction_rate_per_s": design.rate,
            "achieved_rate_per_s": design.achieved_rate,
        },
        "final_weights": dict(
            zip(("wa", "ws"), (np.asarray(w[-1]).tolist() for w in observer.weights(run.state)))
        ),
        "metrics": None,
        "lyapunov": None,
    }
    if truth is not None:
        summary["metrics"] = estimation_metrics(
            estimates["t"],
            fa=truth["fa"],
            fa_hat=estimates["fa_hat"],
            fa_active=fault_masks[0],
            fs=truth["fs"],
            fs_hat=estimates["fs_hat"],
            fs_active=fault_masks[1],
            x=truth["x"],
            x_hat=estimates["x_hat"],
            actuator_names=model.actuator_fault_names,
            sensor_names=model.sensor_fault_names,
            state_names=model.state_names,
            eta=truth["eta"],
            eta_hat=eta_hat,
            eta_lag=window + smooth,
        )
        with console.status("Lyapunov monitor"):
            monitor = lyapunov_monitor(
                model, observer, run, x=truth["x"], fa=truth["fa"], fs=truth["fs"]
            )
        summary["lyapunov"] = monitor.summary()
        lyapunov_plot(monitor, title=f"Lyapunov monitor: {label}").savefig(
            out / "lyapunov.png", dpi=110
        )
    summary.update(wall_s=time.perf_counter() - start, mirrorfdi_version=__version__)
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    console.print(
        f"[green]wrote[/] {out}/estimates.npz, estimates.png, metrics.json"
        + (", lyapunov.png" if truth is not None else "")
        + f" ({estimates['t'].size} samples, {summary['wall_s']:.1f} s wall)"
    )
    if summary["metrics"] is not None:
        for name, m in summary["metrics"]["actuators"].items():
            e = m["eta_mean_abs_error_fault"]
            console.print(
                f"{name:>8}: |eta_hat - eta| while faulty "
                + ("-" if e is None else f"{e:.3f}")
                + f", peak healthy leakage {m['peak_healthy_leakage']:.3g} N m"
            )


def _observe_case(system, case, method, telemetry, trained, out) -> None:
    """`observe` with a case file's estimator (docs/own-system.md) on a recorded file."""
    import json

    from .. import casestudies
    from ..diagnosis import (
        build_estimator,
        decision_settings,
        estimates_figure,
        estimator_settings,
        load_case,
        nominal_run,
        read_case_telemetry,
    )

    path = casestudies.get(system.value).CASE_FILE if case is None else case
    loaded = load_case(path)
    settings = estimator_settings(loaded, method)
    if trained is not None:
        import dataclasses

        settings = dataclasses.replace(settings, trained=trained)
    tel = read_case_telemetry(loaded, telemetry)
    out.mkdir(parents=True, exist_ok=True)
    with console.status("Designing the observer along a nominal run"):
        est = build_estimator(
            loaded,
            settings,
            decision_settings(loaded, settings.rate),
            nominal_run(loaded),
            tel.sample_step,
        )
    with console.status(f"Observing {telemetry} ({tel.t.size} samples, {settings.method})"):
        r = est.observe(tel.t, tel.y, tel.u)
    np.savez_compressed(out / "estimates.npz", **r)
    title = f"{loaded.name}: {settings.method.upper()} on {telemetry.name}"
    estimates_figure(loaded, r, tel.truth, title).savefig(out / "estimates.png", dpi=110)
    summary = {"case": loaded.name, "telemetry": str(telemetry), "method": settings.method}
    summary |= {"estimator": est.info, "samples": int(tel.t.size)}
    (out / "observe.json").write_text(json.dumps(summary, indent=2) + "\n")
    console.print(f"[green]wrote[/] {out}/estimates.npz, estimates.png, observe.json")
