"""Subcommands. Each turns options into library calls and writes files; no maths here."""

import enum
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import typer
from rich.console import Console

from .. import __version__
from .._core.errors import ConfigurationError, DivergenceError, ShapeError

console = Console(stderr=True)
app = typer.Typer(
    name="mirrorfdi",
    help="Fault detection, isolation and identification for control-affine systems.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        print(f"mirrorfdi {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Fault detection, isolation and identification for control-affine systems."""


def _positive(value: float | None) -> float | None:
    if value is not None and not value > 0:  # also refuses NaN
        raise typer.BadParameter(f"must be positive, got {value!r}.")
    return value


def _output_folder(out: Path | None) -> Path | None:
    """Refuse an --out that exists and is not a folder, before any work is done."""
    if out is not None and out.exists() and not out.is_dir():
        raise typer.BadParameter(f"{out} exists and is not a folder.")
    return out


class SystemName(enum.StrEnum):
    spacecraft = "spacecraft"
    threetank = "threetank"


class ScenarioName(enum.StrEnum):
    nominal = "nominal"
    A = "A"
    B = "B"
    demo = "demo"


#: The scenario a command runs when none is named.
DEFAULT_SCENARIO = {"spacecraft": "B", "threetank": "demo"}


def _scenario_of(system: "SystemName", scenario: "ScenarioName | None") -> str:
    """The scenario name, refused unless the case study has it."""
    from .. import casestudies

    study = casestudies.get(system.value)
    name = DEFAULT_SCENARIO[system.value] if scenario is None else scenario.value
    if name not in study.SCENARIOS:
        raise typer.BadParameter(
            f"--scenario {name}: the {system.value} case study has {', '.join(study.SCENARIOS)}."
        )
    return name


def _estimators_of(system: "SystemName", command: str) -> None:
    """The case studies with observers and trained estimators: the spacecraft so far."""
    if system is not SystemName.spacecraft:
        raise ConfigurationError(
            f"mirrorfdi {command} runs the spacecraft's estimators; the {system.value} case "
            "study ships no observer set-up yet (its model, scenarios, simulation and "
            "isolability are in mirrorfdi.casestudies.threetank)."
        )


def _only_spacecraft(system: "SystemName", given: dict) -> None:
    """Refuse options of the spacecraft's model for another case study, by name."""
    named = [f"--{k.replace('_', '-')}" for k, v in given.items() if v]
    if system is not SystemName.spacecraft and named:
        raise typer.BadParameter(
            f"{', '.join(named)}: options of the spacecraft's model, not of {system.value}."
        )


def _steps_of(rate: float | None, dt: float, what: str) -> int | None:
    """The period of ``rate`` (Hz) in steps of ``dt``, refused unless a whole number."""
    if rate is None:
        return None
    steps = round(1.0 / (rate * dt))
    if steps < 1 or abs(steps * dt * rate - 1.0) > 1e-9:
        raise typer.BadParameter(
            f"{what} {rate:g} Hz is not a whole number of steps dt = {dt:g} s (its period is "
            f"{1 / rate:g} s)."
        )
    return steps


@app.command()
def simulate(
    system: SystemName = typer.Argument(..., help="Case study to simulate."),
    scenario: ScenarioName = typer.Option(
        None, help="Fault scenario (default: spacecraft B, threetank demo)."
    ),
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Output folder (created if missing)."
    ),
    horizon: float = typer.Option(
        None, callback=_positive, help="Simulated time (s; default: spacecraft 60, threetank 1800)."
    ),
    dt: float = typer.Option(
        None,
        callback=_positive,
        help="Integration and sample step (s; default: spacecraft 0.001, threetank 0.1).",
    ),
    noise: float = typer.Option(
        0.0,
        min=0.0,
        help="White measurement-noise std on every output (spacecraft: rad and rad/s; "
        "threetank: m).",
    ),
    attitude_noise: float | None = typer.Option(
        None, min=0.0, help="Noise std on the attitude (rad), instead of --noise."
    ),
    rate_noise: float | None = typer.Option(
        None, min=0.0, help="Noise std on the rates (rad/s), instead of --noise."
    ),
    seed: int = typer.Option(0, help="Seed of the measurement noise."),
    elevation_deg: float = typer.Option(35.26439, help="Wheel pyramid elevation (deg)."),
    wheel_momentum: bool = typer.Option(False, help="Model the wheels' angular momentum."),
    wheel_speed0: tuple[float, float, float, float] | None = typer.Option(
        None,
        help="Initial wheel speeds W1 W2 W3 W4 (rpm, relative to the body; needs "
        "--wheel-momentum; default at rest).",
    ),
    control_rate: float | None = typer.Option(
        None,
        callback=_positive,
        help="Rate of the control loop (Hz), zero-order hold between updates (default: every "
        "step dt).",
    ),
    attitude_offset: tuple[float, float, float] | None = typer.Option(
        None, help="Initial attitude offset R P Y from the reference (rad)."
    ),
    telemetry_rate: float | None = typer.Option(
        None,
        callback=_positive,
        help="Also write telemetry.csv (the diagnose columns) and truth.npz at this rate (Hz).",
    ),
    wheel_speed_noise: float = typer.Option(
        0.0,
        min=0.0,
        help="White noise std (rad/s) on the wheel speeds of telemetry.csv (the tachometers).",
    ),
) -> None:
    """Simulate a fault scenario in closed loop; write trajectory.npz and trajectory.png (and,
    with --telemetry-rate, telemetry.csv and truth.npz; threetank writes them always)."""
    import math

    import jax.numpy as jnp

    from .. import casestudies
    from ..plots import trajectory_plot

    study = casestudies.get(system.value)
    scenario = _scenario_of(system, scenario)
    horizon = study.HORIZON if horizon is None else horizon
    dt = study.DT if dt is None else dt
    if system is not SystemName.spacecraft:
        from ._simulate import simulate_case

        _only_spacecraft(
            system,
            {
                "attitude_noise": attitude_noise is not None,
                "rate_noise": rate_noise is not None,
                "elevation_deg": elevation_deg != 35.26439,
                "wheel_momentum": wheel_momentum,
                "wheel_speed0": wheel_speed0 is not None,
                "control_rate": control_rate is not None,
                "attitude_offset": attitude_offset is not None,
                "wheel_speed_noise": wheel_speed_noise > 0,
            },
        )
        every = _steps_of(telemetry_rate, dt, "--telemetry-rate") or 1
        simulate_case(
            system.value,
            study,
            scenario=scenario,
            out=out,
            horizon=horizon,
            dt=dt,
            noise=noise,
            seed=seed,
            telemetry_every=every,
            console=console,
        )
        return
    if wheel_speed_noise and not (wheel_momentum and telemetry_rate):
        raise typer.BadParameter(
            "--wheel-speed-noise is the noise of the wheel speeds in telemetry.csv: it needs "
            "--wheel-momentum and --telemetry-rate."
        )
    if wheel_speed0 is not None and not wheel_momentum:
        raise typer.BadParameter(
            "--wheel-speed0 needs --wheel-momentum: the plant without wheel momentum has no "
            "wheel speeds."
        )
    telemetry_every = _steps_of(telemetry_rate, dt, "--telemetry-rate")
    _steps_of(control_rate, dt, "--control-rate")
    if telemetry_every is not None and round(horizon / dt) % telemetry_every:
        raise typer.BadParameter(
            f"--telemetry-rate {telemetry_rate:g} Hz does not divide the horizon {horizon:g} s."
        )
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with console.status(
        f"Simulating {system.value} scenario {scenario}: {horizon:g} s at dt = {dt:g} s "
        "(the first run includes compilation)"
    ):
        run = study.run_scenario(
            scenario,
            horizon=horizon,
            dt=dt,
            noise_std=noise,
            seed=seed,
            elevation=math.radians(elevation_deg),
            wheel_momentum=wheel_momentum,
            attitude_noise=attitude_noise,
            rate_noise=rate_noise,
            control_rate=control_rate,
            attitude_offset=None if attitude_offset is None else jnp.asarray(attitude_offset),
            wheel_speed0=None
            if wheel_speed0 is None
            else jnp.asarray(wheel_speed0) * 2 * math.pi / 60,
        )
    wall = time.perf_counter() - start
    traj = run.trajectory
    arrays = traj.arrays()
    extra = {}
    if wheel_momentum:  # the tachometers' readings, as telemetry carries them
        extra["wheel_speed"] = arrays["x"][:, 6:10]
    np.savez_compressed(out / "trajectory.npz", **arrays, **extra, reference=run.reference)
    written = ["trajectory.npz", "trajectory.png", "trajectory.json"]
    if telemetry_every is not None:
        import pyarrow as pa
        import pyarrow.csv

        columns, truth = study.operator_telemetry(
            run.system, traj, telemetry_every, wheel_speed_noise=wheel_speed_noise, seed=seed
        )
        pyarrow.csv.write_csv(pa.table(columns), out / "telemetry.csv")
        np.savez_compressed(out / "truth.npz", **truth)
        written += ["telemetry.csv", "truth.npz"]
    with console.status("Drawing trajectory.png"):
        fig = trajectory_plot(
            traj,
            run.system,
            reference=run.reference,
            tracked=run.tracked,
            scale=run.scale,
            unit=run.unit,
            input_unit=run.input_unit,
            title=f"{system.value}, scenario {scenario}",
        )
        fig.savefig(out / "trajectory.png", dpi=110)
    error = arrays["x"][:, list(run.tracked)] - run.reference
    summary = {
        "system": system.value,
        "scenario": scenario,
        "horizon_s": horizon,
        "dt_s": dt,
        "n_samples": int(arrays["t"].size),
        "noise_std": noise,
        "attitude_noise_std": noise if attitude_noise is None else attitude_noise,
        "rate_noise_std": noise if rate_noise is None else rate_noise,
        "seed": seed,
        "elevation_deg": elevation_deg,
        "wheel_momentum": wheel_momentum,
        "wheel_speed0_rpm": None if wheel_speed0 is None else list(wheel_speed0),
        "control_rate_hz": control_rate if control_rate is not None else 1.0 / dt,
        "attitude_offset_rad": None if attitude_offset is None else list(attitude_offset),
        "telemetry_rate_hz": telemetry_rate,
        "wheel_speed_noise_rad_s": wheel_speed_noise,
        "max_abs_tracking_error": dict(
            zip([run.system.state_names[i] for i in run.tracked], np.abs(error).max(0).tolist())
        ),
        "max_abs_input": float(np.abs(arrays["u_applied"]).max()),
        "wall_s": wall,
        "mirrorfdi_version": __version__,
    }
    (out / "trajectory.json").write_text(json.dumps(summary, indent=2) + "\n")
    worst = max(summary["max_abs_tracking_error"].values())
    console.print(
        f"[green]wrote[/] {out / written[0]}, {', '.join(written[1:])} "
        f"({arrays['t'].size} samples, {wall:.1f} s wall; "
        f"max tracking error {worst * run.scale:.3g} {run.unit})"
    )


class Loop(enum.StrEnum):
    open = "open"
    closed = "closed"


class Variant(enum.StrEnum):
    paper = "paper"
    decoupled = "decoupled"


@app.command()
def isolability(
    system: SystemName = typer.Argument(None, help="Case study to analyse (or --case)."),
    case: Path = typer.Option(
        None, exists=True, dir_okay=False, help="A case file (TOML) of your own system."
    ),
    order: int | None = typer.Option(
        None, help="Order R of the output differential map (default: max relative degree)."
    ),
    outputs: int = typer.Option(6, help="Measured outputs: 6 (attitude and rates) or 3."),
    variant: Variant = typer.Option(Variant.paper, help="Residue subspaces: paper or decoupled."),
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Output folder (created if missing)."
    ),
    tol: float = typer.Option(1e-6, help="Angle (rad) below which a channel is not isolable."),
    window: float | None = typer.Option(
        None,
        callback=_positive,
        help="Run the windowed test over a window of this length (s) instead.",
    ),
    t0: float = typer.Option(20.0, min=0.0, help="Start of the window (s)."),
    loop: Loop = typer.Option(Loop.open, help="Window: inputs replayed (open) or fed back."),
    noise: float = typer.Option(
        1e-4,
        callback=_positive,
        help="Window: white-noise std per sample on every output, for the Cramér–Rao bounds.",
    ),
) -> None:
    """Principal-angle isolability along the nominal trajectory (spacecraft: every 0.1 s over
    60 s; threetank: every 10 s over 1800 s), or over a window of output samples (every
    0.01 s) with --window (spacecraft)."""
    from .. import casestudies, geometry
    from ..casestudies import spacecraft
    from ..plots import isolability_angles_plot, pairwise_angles_plot

    if (system is None) == (case is None):
        raise typer.BadParameter("name a case study (spacecraft, threetank) or give --case FILE.")
    loaded = None
    if system is SystemName.spacecraft:
        analysed = spacecraft.Spacecraft(outputs=outputs)
    else:
        from ..diagnosis import load_case

        if system is not None:
            case = casestudies.get(system.value).CASE_FILE
        given = {"outputs": outputs != 6, "window": window is not None}
        named = [f"--{k}" for k, v in given.items() if v]
        if named:
            raise typer.BadParameter(f"{', '.join(named)}: options of the spacecraft's analysis.")
        loaded = load_case(case)
        analysed = loaded.model
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    if window is not None:
        if loop is Loop.closed and outputs != 6:
            raise ValueError(
                "--loop closed needs --outputs 6: the attitude controller feeds back the "
                "measured rates. Use --loop open to analyse attitude-only outputs."
            )
        with console.status(f"Simulating the nominal trajectory up to {t0 + window:g} s"):
            nominal = spacecraft.nominal_samples(sample_step=spacecraft.DT, horizon=t0 + window + 1)
        with console.status(
            f"Sensitivities over [{t0:g}, {t0 + window:g}] s ({loop.value} loop, "
            f"{variant.value} variant)"
        ):
            result = geometry.windowed_isolability(
                analysed,
                spacecraft.AttitudePD(spacecraft.Spacecraft()),
                nominal,
                t0=t0,
                window=window,
                loop=loop.value,
                variant=variant.value,
                noise_std=noise,
            )
        data = result.to_json()
        data.update(
            system=system.value,
            outputs=outputs,
            wall_s=time.perf_counter() - start,
            mirrorfdi_version=__version__,
        )
        (out / "windowed.json").write_text(json.dumps(data, indent=2) + "\n")

        def fmt(v):
            return "not identifiable" if v is None else f"{v:.3g}"

        for name, p in data["parameters"].items():
            console.print(
                f"{name:>8}: angle {p['angle_deg']:9.4g} deg, CRLB std {fmt(p['crlb_std'])} "
                f"(alone: {fmt(p['crlb_std_single'])})"
            )
        console.print(
            f"rank {data['rank']}, condition number {fmt(data['condition_number'])}; "
            f"[green]wrote[/] {out}/windowed.json"
        )
        return
    with console.status("Simulating the nominal trajectory"):
        if loaded is None:
            traj = spacecraft.nominal_samples(sample_step=0.1)
        else:
            from ..diagnosis import nominal_run

            traj = nominal_run(loaded)
    degrees = geometry.relative_degree(analysed, traj.x[0])
    order = geometry.default_order(degrees) if order is None else order
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}.")
    with console.status(
        f"Analysing {traj.t.size} samples at order R = {order} ({variant.value} variant)"
    ):
        report = geometry.isolability_along(
            analysed, traj.t, traj.x, traj.u_cmd, order=order, variant=variant.value, tol=tol
        )
    data = report.to_json()
    data.update(
        system=system.value if system is not None else loaded.name,
        case=None if loaded is None else str(loaded.path),
        outputs=analysed.n_outputs,
        relative_degree=dict(zip(analysed.output_names, degrees)),
        wall_s=time.perf_counter() - start,
        mirrorfdi_version=__version__,
    )
    (out / "isolability.json").write_text(json.dumps(data, indent=2) + "\n")
    (out / "isolability.md").write_text(report.markdown())
    isolability_angles_plot(report).savefig(out / "angles.png", dpi=110)
    pairwise_angles_plot(report).savefig(out / "pairwise.png", dpi=110)
    console.print(report.markdown())
    console.print(
        f"[green]wrote[/] {out}/isolability.json, isolability.md, angles.png, pairwise.png"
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
    system: SystemName = typer.Argument(..., help="Case study whose estimators to train."),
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

    _estimators_of(system, "train")

    study = casestudies.get(system.value)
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

        meta = study.train(
            out, quick=quick, mode=None if mode is None else mode.value, progress=progress
        )
    wall = time.perf_counter() - start
    losses = ", ".join(f"{k} {v:.4g}" for k, v in meta["validation_loss"].items())
    console.print(
        f"[green]wrote[/] {out}/actuator.eqx, sensor.eqx, metadata.json ({meta['mode']} mode; "
        f"validation loss as a fraction of the target variance: {losses}; {wall:.0f} s)"
    )


@app.command()
def observe(
    system: SystemName = typer.Argument(..., help="Case study to observe."),
    scenario: ScenarioName = typer.Option(ScenarioName.B, help="Fault scenario."),
    law: Law = typer.Option(Law.md, help="Adaptation: mirror descent (md) or gradient (gd)."),
    features: Features = typer.Option(Features.learned, help="Fault-estimator features."),
    trained: Path | None = typer.Option(
        None, help="Learned features: a folder written by `mirrorfdi train` (default: shipped)."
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

    _estimators_of(system, "observe")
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
        observer = study.observer(model, law.value, features.value, trained=trained)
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


@app.command()
def reproduce(
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Output folder: report.md, metrics.json, figures, runs/."
    ),
    methods: str = typer.Option(
        "md,gd,ekf,ukf", help="Comma-separated methods among md, gd, ekf, ukf (md and gd needed)."
    ),
    seeds: int = typer.Option(3, help="Noise seeds per scenario, and fault-free calibration runs."),
    horizon: float = typer.Option(60.0, callback=_positive, help="Simulated time per run (s)."),
    trained: Path | None = typer.Option(
        None, help="Learned features from a `mirrorfdi train` folder (default: shipped)."
    ),
    jobs: int = typer.Option(
        min(2, os.cpu_count() or 1), help="Simulations in parallel processes (default: 2 cores)."
    ),
) -> None:
    """Reproduce the spacecraft case study: scenarios A and B, every method, with and without
    noise; calibrated decisions, metrics, the paper's claims checked, report.md."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ..casestudies import spacecraft

    chosen = tuple(m.strip() for m in methods.split(",") if m.strip())
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} runs"),
        TextColumn("{task.fields[note]}"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        task = bar.add_task("reproducing", total=None, note="")

        def progress(done, total, label):
            bar.update(task, completed=done, total=total, note=label)

        metrics = spacecraft.reproduce(
            out,
            methods=chosen,
            seeds=seeds,
            horizon=horizon,
            trained=trained,
            jobs=jobs,
            progress=progress,
        )
    met = sum(r["clean_met"] for r in metrics["targets"])
    holds = sum(c["holds"] for c in metrics["claims"])
    console.print(
        f"[green]wrote[/] {out}/report.md, metrics.json, {len(metrics['figures'])} figures and "
        f"{len(metrics['runs'])} runs in {out}/runs ({metrics['wall_s']:.0f} s); targets met "
        f"without noise: {met}/{len(metrics['targets'])}; claims holding: "
        f"{holds}/{len(metrics['claims'])}"
    )


class Method(enum.StrEnum):
    md = "md"
    gd = "gd"
    ekf = "ekf"
    ukf = "ukf"


class WheelDecisions(enum.StrEnum):
    auto = "auto"
    observer = "observer"


class Executor(enum.StrEnum):
    local = "local"
    ray = "ray"


@app.command()
def diagnose(
    file: Path = typer.Argument(
        ..., help="Telemetry: .npz (t, y, u_cmd[, wheel_speed]), .csv or .parquet."
    ),
    system: SystemName = typer.Option(SystemName.spacecraft, help="Model of the telemetry."),
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Output folder: report.md, diagnosis.json, figures."
    ),
    method: Method = typer.Option(Method.md, help="Estimator: md, gd, ekf or ukf."),
    thresholds: Path | None = typer.Option(
        None, help="Take the thresholds from a `mirrorfdi reproduce` metrics.json."
    ),
    calibration_runs: int = typer.Option(
        6,
        min=1,
        help="Otherwise calibrate on this many fault-free simulated runs that match the file.",
    ),
    noise: float | None = typer.Option(
        None,
        min=0.0,
        help="Measurement-noise std (rad, rad/s) of the calibration runs (default: estimated "
        "from the file).",
    ),
    control_rate: float | None = typer.Option(
        None,
        callback=_positive,
        help="The control loop's rate (Hz) (default: read off the file's held commands).",
    ),
    truth: Path | None = typer.Option(
        None, help="A truth.npz of `mirrorfdi simulate` on the file's samples, to score against."
    ),
    calibration_cache: Path | None = typer.Option(
        None,
        callback=_output_folder,
        help="Folder where calibrations are kept and reused by files that match the same way.",
    ),
    wheel_decisions: WheelDecisions = typer.Option(
        WheelDecisions.auto,
        help="auto: the wheel decisions rest on the tachometers' torque balance when the "
        "file has wheel speeds; observer: always on the estimator.",
    ),
    trained: Path | None = typer.Option(
        None, help="Learned features from a `mirrorfdi train` folder (default: shipped)."
    ),
) -> None:
    """Diagnose recorded telemetry: estimator, calibrated decisions, events and a report."""
    from .. import casestudies

    study = casestudies.get(system.value)
    with console.status("Reading the telemetry") as status:
        result = study.diagnose(
            file,
            out,
            method=method.value,
            thresholds=thresholds,
            calibration_runs=calibration_runs,
            noise_std=noise,
            control_rate=control_rate,
            truth=truth,
            calibration_cache=calibration_cache,
            wheel_decisions=wheel_decisions.value,
            trained=trained,
            progress=lambda msg: status.update(msg[:1].upper() + msg[1:]),
        )
    for e in result["events"]:
        cleared = "still on" if e["cleared_at"] is None else f"cleared {e['cleared_at']:.2f} s"
        console.print(
            f"{e['channel']:>8}: detected {e['detected_at']:.2f} s, {cleared}, size {e['size']:.3g}"
        )
    if not result["model"]["wheel_speeds"]:
        console.print(
            "[yellow]no wheel speeds in the file:[/] the wheels' momentum is not modelled "
            "(see report.md)"
        )
    isolated = ", ".join(result["isolated"]) or "none"
    console.print(
        f"isolated: {isolated}; [green]wrote[/] {out}/report.md, diagnosis.json, estimates.npz, "
        "estimates.png, events.png"
    )


@app.command()
def campaign(
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Campaign folder (resumed when it holds one)."
    ),
    runs: int = typer.Option(..., help="Random fault runs."),
    methods: str = typer.Option(
        "md,gd,ukf", help="Comma-separated methods among md, gd, ekf, ukf."
    ),
    calibration_runs: int = typer.Option(
        8, min=1, help="Fault-free runs that calibrate the thresholds."
    ),
    chunk: int = typer.Option(4, help="Runs per chunk file (the unit that a stop can lose)."),
    horizon: float = typer.Option(60.0, callback=_positive, help="Simulated time per run (s)."),
    seed: int = typer.Option(0, help="Campaign seed: scenarios, noise and mismatch per run."),
    noise: float = typer.Option(1e-4, min=0.0, help="Measurement-noise std (rad, rad/s)."),
    mismatch: bool = typer.Option(
        True, help="Plant differs from the models: inertia, axes, wheel momentum."
    ),
    trained: Path | None = typer.Option(
        None, help="Learned features from a `mirrorfdi train` folder (default: shipped)."
    ),
    executor: Executor = typer.Option(
        Executor.local, help="local: processes on this machine; ray: Ray tasks."
    ),
    workers: int = typer.Option(
        None,
        min=1,
        help="Chunks at once (default: local 1, in this process; ray: every CPU it has).",
    ),
    address: str = typer.Option(
        None, help="A Ray cluster to join (host:port or auto; default: a local instance)."
    ),
) -> None:
    """Monte-Carlo campaign on the spacecraft, in resumable chunks (Parquet), with a summary."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.text import Text

    from ..casestudies import spacecraft

    class RunsPerMinute(ProgressColumn):
        def render(self, task):
            speed = task.finished_speed or task.speed
            return Text("" if speed is None else f"{60 * speed:.1f} runs/min")

    chosen = tuple(m.strip() for m in methods.split(",") if m.strip())
    # the speed over the last ten minutes: a chunk takes tens of seconds
    with Progress(
        TextColumn("runs"),
        BarColumn(),
        MofNCompleteColumn(),
        RunsPerMinute(),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=console,
        speed_estimate_period=600.0,
    ) as bar:
        tasks = {}

        def progress(done, total):
            if not tasks:  # what was stored before does not count in the speed
                tasks["all"] = bar.add_task("runs", total=total, completed=done)
            bar.update(tasks["all"], completed=done)

        summary = spacecraft.campaign(
            out,
            runs=runs,
            methods=chosen,
            calibration_runs=calibration_runs,
            chunk=chunk,
            horizon=horizon,
            seed=seed,
            noise_std=noise,
            mismatch=mismatch,
            trained=trained,
            executor=executor.value,
            workers=workers,
            address=address,
            progress=progress,
        )
    console.print((out / "summary.md").read_text())
    console.print(
        f"[green]wrote[/] {out}/summary.md, summary.json, distributions.png, operating.png, "
        f"chunks/ ({summary['runs_this_session']} runs in "
        f"{summary['wall_s_this_session']:.0f} s this session)"
    )


def _benchmark_script(source: Path | None) -> Path:
    """``benchmarks/run.py`` of the source checkout: ``source``, else the working directory,
    else the checkout this package is installed from (an editable install)."""
    roots = [source] if source is not None else [Path.cwd(), Path(__file__).resolve().parents[3]]
    for root in roots:
        script = Path(root) / "benchmarks" / "run.py"
        if script.is_file():
            return script
    raise ConfigurationError(
        "mirrorfdi bench runs the benchmarks of a source checkout (benchmarks/run.py); none in "
        + ", ".join(str(r) for r in roots)
        + ". Run it from a clone of the repository or pass --source DIR."
    )


@app.command()
def bench(
    out: Path = typer.Option(
        Path("benchmarks/latest.json"), help="JSON file the results are merged into."
    ),
    only: list[str] = typer.Option(
        None, help="Run only this section (repeatable): simulate, observer, ekf, ... ."
    ),
    quick: bool = typer.Option(False, help="Short horizons: a smoke run, not a measurement."),
    repeats: int = typer.Option(3, min=1, help="Timings are the best of this many runs."),
    source: Path = typer.Option(None, help="The source checkout (default: found)."),
) -> None:
    """Run the benchmarks (what `make bench` runs) and write them to OUT: throughput of the
    simulator and the estimators against NumPy twins, filterpy and the matmul roofline."""
    import subprocess

    script = _benchmark_script(source)
    args = [sys.executable, str(script), "--out", str(out.resolve()), "--repeats", str(repeats)]
    args += ["--quick"] if quick else []
    for section in only or []:
        args += ["--only", section]
    code = subprocess.call(args, cwd=script.parent.parent)
    if code:
        raise typer.Exit(code)


def run() -> None:
    """Run the app; report the library's own errors as one clear line, exit status 1."""
    try:
        app()
    except (ShapeError, ConfigurationError, DivergenceError, ValueError) as err:
        console.print(f"[red]error:[/] {err}")
        sys.exit(1)
    except RuntimeError as err:
        from ..campaign import CampaignFailed

        if not isinstance(err, CampaignFailed):
            raise
        console.print(f"[red]error:[/] {err}")
        sys.exit(1)
