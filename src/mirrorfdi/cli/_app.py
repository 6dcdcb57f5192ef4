"""Subcommands. Each turns options into library calls and writes files; no maths here."""

import enum
import json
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


class SystemName(enum.StrEnum):
    spacecraft = "spacecraft"


class ScenarioName(enum.StrEnum):
    nominal = "nominal"
    A = "A"
    B = "B"


@app.command()
def simulate(
    system: SystemName = typer.Argument(..., help="Case study to simulate."),
    scenario: ScenarioName = typer.Option(ScenarioName.B, help="Fault scenario."),
    out: Path = typer.Option(..., help="Output folder (created if missing)."),
    horizon: float = typer.Option(60.0, help="Simulated time (s)."),
    dt: float = typer.Option(1e-3, help="Integration and sample step (s)."),
    noise: float = typer.Option(
        0.0, help="White measurement-noise std on attitude (rad) and rates (rad/s)."
    ),
    seed: int = typer.Option(0, help="Seed of the measurement noise."),
    elevation_deg: float = typer.Option(35.26439, help="Wheel pyramid elevation (deg)."),
    wheel_momentum: bool = typer.Option(False, help="Model the wheels' angular momentum."),
) -> None:
    """Simulate a fault scenario in closed loop; write trajectory.npz and trajectory.png."""
    import math

    from .. import casestudies
    from ..plots import trajectory_plot

    study = casestudies.get(system.value)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with console.status(
        f"Simulating {system.value} scenario {scenario.value}: {horizon:g} s at dt = {dt:g} s "
        "(the first run includes compilation)"
    ):
        run = study.run_scenario(
            scenario.value,
            horizon=horizon,
            dt=dt,
            noise_std=noise,
            seed=seed,
            elevation=math.radians(elevation_deg),
            wheel_momentum=wheel_momentum,
        )
    wall = time.perf_counter() - start
    traj = run.trajectory
    arrays = traj.arrays()
    np.savez_compressed(out / "trajectory.npz", **arrays, reference=run.reference)
    with console.status("Drawing trajectory.png"):
        fig = trajectory_plot(
            traj,
            run.system,
            reference=run.reference,
            tracked=run.tracked,
            scale=run.scale,
            unit=run.unit,
            input_unit=run.input_unit,
            title=f"{system.value}, scenario {scenario.value}",
        )
        fig.savefig(out / "trajectory.png", dpi=110)
    error = arrays["x"][:, list(run.tracked)] - run.reference
    summary = {
        "system": system.value,
        "scenario": scenario.value,
        "horizon_s": horizon,
        "dt_s": dt,
        "n_samples": int(arrays["t"].size),
        "noise_std": noise,
        "seed": seed,
        "elevation_deg": elevation_deg,
        "wheel_momentum": wheel_momentum,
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
        f"[green]wrote[/] {out / 'trajectory.npz'}, trajectory.png, trajectory.json "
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
    system: SystemName = typer.Argument(..., help="Case study to analyse."),
    order: int | None = typer.Option(
        None, help="Order R of the output differential map (default: max relative degree)."
    ),
    outputs: int = typer.Option(6, help="Measured outputs: 6 (attitude and rates) or 3."),
    variant: Variant = typer.Option(Variant.paper, help="Residue subspaces: paper or decoupled."),
    out: Path = typer.Option(..., help="Output folder (created if missing)."),
    tol: float = typer.Option(1e-6, help="Angle (rad) below which a channel is not isolable."),
    window: float | None = typer.Option(
        None, help="Run the windowed test over a window of this length (s) instead."
    ),
    t0: float = typer.Option(20.0, help="Start of the window (s)."),
    loop: Loop = typer.Option(Loop.open, help="Window: inputs replayed (open) or fed back."),
    noise: float = typer.Option(
        1e-4, help="Window: white-noise std per sample on every output, for the Cramér–Rao bounds."
    ),
) -> None:
    """Principal-angle isolability along the nominal trajectory (every 0.1 s over 60 s), or
    over a window of output samples (every 0.01 s) with --window."""
    from .. import geometry
    from ..casestudies import spacecraft
    from ..plots import isolability_angles_plot, pairwise_angles_plot

    if system is not SystemName.spacecraft:  # pragma: no cover - one case study so far
        raise ValueError(f"no isolability set-up for {system.value!r}.")
    analysed = spacecraft.Spacecraft(outputs=outputs)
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
        traj = spacecraft.nominal_samples(sample_step=0.1)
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
        system=system.value,
        outputs=outputs,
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


def run() -> None:
    """Run the app; report the library's own errors as one clear line, exit status 1."""
    try:
        app()
    except (ShapeError, ConfigurationError, DivergenceError, ValueError) as err:
        console.print(f"[red]error:[/] {err}")
        sys.exit(1)
