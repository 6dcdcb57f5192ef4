"""Commands on a model: `simulate` a scenario, `isolability` of its faults."""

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
    _only_spacecraft,
    _output_folder,
    _positive,
    _scenario_of,
    _steps_of,
    app,
    console,
)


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
    from ._simulate import figure_and_tracking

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
    tracking = figure_and_tracking(run, out, f"{system.value}, scenario {scenario}", console)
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
        "max_abs_tracking_error": tracking,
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
        _only_spacecraft(
            system or str(case), {"outputs": outputs != 6, "window": window is not None}
        )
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
