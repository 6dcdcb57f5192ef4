"""The command-line application: the options and checks the subcommands share, and the
one-line report of the library's errors. The subcommands are in `_model_commands`
(simulate, isolability), `_estimator_commands` (train, observe) and `_study_commands`
(reproduce, diagnose, campaign, bench); each turns options into library calls and writes
files, no maths."""

import enum
import sys
from pathlib import Path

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


def _only_spacecraft(system: "SystemName | str", given: dict) -> None:
    """Refuse options of the spacecraft's model for another case study (``system``, or the
    name of a case file's system), by name."""
    named = [f"--{k.replace('_', '-')}" for k, v in given.items() if v]
    if system is not SystemName.spacecraft and named:
        name = system.value if isinstance(system, SystemName) else system
        raise typer.BadParameter(
            f"{', '.join(named)}: options of the spacecraft's model, not of {name}."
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


# the commands register themselves on `app` when their modules are imported, in the order
# `mirrorfdi --help` lists them: model, estimators, results
# isort: off
from . import _model_commands  # noqa: E402, F401
from . import _estimator_commands  # noqa: E402, F401
from . import _study_commands  # noqa: E402, F401
# isort: on
