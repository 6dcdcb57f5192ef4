"""Commands of a case study's results: `reproduce`, `diagnose`, `campaign`, `bench`."""

import contextlib
import enum
import sys
from pathlib import Path

import typer

from .._core.cores import usable_cores
from .._core.errors import ConfigurationError
from ._app import (
    SystemName,
    _only_spacecraft,
    _output_folder,
    _positive,
    app,
    console,
)


@app.command()
def reproduce(
    system: SystemName = typer.Argument(SystemName.spacecraft, help="Case study to reproduce."),
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Output folder: report.md, metrics.json, figures, runs/."
    ),
    methods: str = typer.Option(
        "md,gd,ekf,ukf", help="Comma-separated methods among md, gd, ekf, ukf (md and gd needed)."
    ),
    seeds: int | None = typer.Option(
        None, help="Spacecraft: noise seeds per scenario, and fault-free calibration runs (3)."
    ),
    horizon: float | None = typer.Option(
        None, callback=_positive, help="Spacecraft: simulated time per run (s) (60)."
    ),
    trained: Path | None = typer.Option(
        None, help="Spacecraft: learned features from a `mirrorfdi train` folder."
    ),
    jobs: int | None = typer.Option(
        None, help="Spacecraft: simulations in parallel processes (default: 2 cores)."
    ),
    draws: int = typer.Option(
        0, min=0, help="Three-tank: held-out random draws of a pump and a sensor fault, too."
    ),
) -> None:
    """Reproduce a case study. Spacecraft: scenarios A and B, every method, with and without
    noise; calibrated decisions, metrics, the paper's claims checked. Three-tank: isolability,
    the demo scenario with every method (and random draws); report.md."""
    chosen = tuple(m.strip() for m in methods.split(",") if m.strip())
    if system is not SystemName.spacecraft:
        given = {"seeds": seeds, "horizon": horizon, "trained": trained, "jobs": jobs}
        _only_spacecraft(system, given)
        _reproduce_threetank(out, chosen, draws)
        return
    if draws:
        raise typer.BadParameter("--draws: an option of the three-tank reproduction.")
    seeds = 3 if seeds is None else seeds
    horizon = 60.0 if horizon is None else horizon
    jobs = min(2, usable_cores()) if jobs is None else jobs
    from ..casestudies import spacecraft

    with _steps_bar("reproducing", "runs") as progress:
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


class Isolation(enum.StrEnum):
    thresholds = "thresholds"
    hypotheses = "hypotheses"


class Executor(enum.StrEnum):
    local = "local"
    ray = "ray"


@app.command()
def diagnose(
    file: Path = typer.Argument(
        ..., help="Telemetry: .npz (t, y, u_cmd[, wheel_speed]), .csv or .parquet."
    ),
    system: SystemName = typer.Option(
        SystemName.spacecraft, help="Shipped case of the telemetry (or --case)."
    ),
    case: Path | None = typer.Option(
        None, help="Case file (TOML) of your own system (docs/own-system.md)."
    ),
    out: Path = typer.Option(
        ..., callback=_output_folder, help="Output folder: report.md, diagnosis.json, figures."
    ),
    method: Method | None = typer.Option(
        None, help="Estimator: md, gd, ekf or ukf (default: the case's, else md)."
    ),
    isolation: Isolation | None = typer.Option(
        None,
        help="Case: thresholds (each channel's estimate against its threshold) or hypotheses "
        "(the fewest faulty channels whose estimator explains the outputs; docs/decisions.md) "
        "(default: the case file's [decisions] isolation, else thresholds).",
    ),
    thresholds: Path | None = typer.Option(
        None, help="Spacecraft: take the thresholds from a `mirrorfdi reproduce` metrics.json."
    ),
    calibration_runs: int | None = typer.Option(
        None,
        min=1,
        help="Calibrate on this many fault-free simulated runs that match the file (default: "
        "6, or the case file's [calibration] runs).",
    ),
    calibration_segment: float | None = typer.Option(
        None,
        callback=_positive,
        help="Case: calibrate on the file's own first SECONDS, which you declare fault-free.",
    ),
    calibration_file: list[Path] | None = typer.Option(
        None, help="Case: calibrate on this fault-free recording (repeat for several)."
    ),
    noise: float | None = typer.Option(
        None,
        min=0.0,
        help="Spacecraft: measurement-noise std (rad, rad/s) of the calibration runs "
        "(default: estimated from the file).",
    ),
    control_rate: float | None = typer.Option(
        None,
        callback=_positive,
        help="Spacecraft: the control loop's rate (Hz) (default: read off the held commands).",
    ),
    truth: Path | None = typer.Option(
        None, help="A truth.npz of `mirrorfdi simulate` on the file's samples, to score against."
    ),
    calibration_cache: Path | None = typer.Option(
        None,
        callback=_output_folder,
        help="Spacecraft: folder where calibrations are kept and reused by matching files.",
    ),
    wheel_decisions: WheelDecisions = typer.Option(
        WheelDecisions.auto,
        help="Spacecraft. auto: the wheel decisions rest on the tachometers' torque balance "
        "when the file has wheel speeds; observer: always on the estimator.",
    ),
    trained: Path | None = typer.Option(
        None,
        help="Learned features from a `mirrorfdi train` folder (a case: `train --case`; "
        "default: the fixed ones, or the case file's [estimator] trained).",
    ),
) -> None:
    """Diagnose recorded telemetry: estimator, calibrated decisions, events and a report."""
    if case is not None or system is not SystemName.spacecraft:
        given = {
            "thresholds": thresholds,
            "noise": noise,
            "control_rate": control_rate,
            "calibration_cache": calibration_cache,
            "wheel_decisions": wheel_decisions is not WheelDecisions.auto,
        }
        _only_spacecraft(SystemName.threetank if case is None else str(case), given)

        _diagnose_case(
            file,
            out,
            system,
            case,
            method,
            isolation,
            trained,
            calibration_runs,
            calibration_segment,
            calibration_file,
            truth,
        )
        return
    if isolation is not None:
        raise typer.BadParameter(
            "--isolation is for a case file (--case, or --system threetank); the spacecraft's "
            "wheel decisions are chosen with --wheel-decisions."
        )
    if calibration_segment is not None or calibration_file:
        raise typer.BadParameter(
            "--calibration-segment and --calibration-file are for a case file (--case); the "
            "spacecraft calibrates on simulated runs that match the file."
        )
    from .. import casestudies

    study = casestudies.get(system.value)
    with console.status("Reading the telemetry") as status:
        result = study.diagnose(
            file,
            out,
            method=(method or Method.md).value,
            thresholds=thresholds,
            calibration_runs=6 if calibration_runs is None else calibration_runs,
            noise_std=noise,
            control_rate=control_rate,
            truth=truth,
            calibration_cache=calibration_cache,
            wheel_decisions=wheel_decisions.value,
            trained=trained,
            progress=lambda msg: status.update(msg[:1].upper() + msg[1:]),
        )
    _print_events(result)
    if not result["model"]["wheel_speeds"]:
        console.print(
            "[yellow]no wheel speeds in the file:[/] the wheels' momentum is not modelled "
            "(see report.md)"
        )
    _print_isolated(result, out)


@contextlib.contextmanager
def _steps_bar(description: str, unit: str):
    """A progress bar over a reproduction's steps; yields ``progress(done, total, label)``."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} " + unit),
        TextColumn("{task.fields[note]}"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        task = bar.add_task(description, total=None, note="")

        def progress(done, total, label):
            bar.update(task, completed=done, total=total, note=label)

        yield progress


def _reproduce_threetank(out: Path, methods: tuple[str, ...], draws: int) -> None:
    from ..casestudies import threetank

    unknown = sorted(set(methods) - set(threetank.METHODS))
    if unknown or not methods:
        raise typer.BadParameter(
            f"--methods: {unknown or 'none'}; expected some of {', '.join(threetank.METHODS)}."
        )
    with _steps_bar("three-tank", "diagnoses") as progress:
        data = threetank.reproduce(out, methods=methods, draws=draws, progress=progress)
    from ..diagnosis import method_label

    found = {m: f"{b['detected']}/{b['windows']}" for m, b in data["demo"]["by_method"].items()}
    console.print(
        f"[green]wrote[/] {out}/report.md, comparison.json, events.png, isolability/, demo/"
        f"{', draws/' if draws else ''} ({data['wall_s']:.0f} s); demo faults detected: "
        + ", ".join(f"{method_label(m)} {v}" for m, v in found.items())
    )


def _print_events(result: dict) -> None:
    for e in result["events"]:
        cleared = "still on" if e["cleared_at"] is None else f"cleared {e['cleared_at']:.2f} s"
        console.print(
            f"{e['channel']:>8}: detected {e['detected_at']:.2f} s, {cleared}, size {e['size']:.3g}"
        )


def _print_isolated(result: dict, out: Path) -> None:
    isolated = ", ".join(result["isolated"]) or "none"
    figures = "estimates.png, events.png"
    if result.get("isolation", {}).get("mode") == "hypotheses":
        figures += ", hypotheses.png"
    console.print(
        f"isolated: {isolated}; [green]wrote[/] {out}/report.md, diagnosis.json, estimates.npz, "
        f"{figures}"
    )


def _diagnose_case(
    file, out, system, case, method, isolation, trained, runs, segment, files, truth
):
    """`diagnose` of a case file (``case``, or the shipped case study ``system``'s)."""
    import dataclasses

    from .. import casestudies
    from ..diagnosis import calibration_settings, diagnose, load_case

    path = casestudies.get(system.value).CASE_FILE if case is None else case
    loaded = load_case(path)
    cal = calibration_settings(loaded)
    if runs is not None:
        cal = dataclasses.replace(cal, runs=runs, files=(), segment_s=None)
    if files:
        cal = dataclasses.replace(cal, files=tuple(files), segment_s=None)
        for f in files:
            if not f.is_file():
                raise typer.BadParameter(f"--calibration-file {f}: no such file.")
    if segment is not None:
        cal = dataclasses.replace(cal, segment_s=segment)
    with console.status("Reading the telemetry") as status:
        result = diagnose(
            loaded,
            file,
            out,
            method=None if method is None else method.value,
            isolation=None if isolation is None else isolation.value,
            trained=trained,
            truth=truth,
            calibration=cal,
            progress=lambda msg: status.update(msg[:1].upper() + msg[1:]),
        )
    _print_events(result)
    _print_isolated(result, out)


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
