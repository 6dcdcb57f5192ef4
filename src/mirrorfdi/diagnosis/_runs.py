"""A case study's run plan, run (`run_plan`): each run of the plan simulated, in this
process or in worker processes (`mirrorfdi.campaign.LocalExecutor`), its arrays saved under
``out/runs/<label>/`` as they come, and every result handed back in the plan's order however
the runs finished, so that what follows does not depend on how many processes ran them.
`load_runs` reads the same folders back, to redo an analysis without simulating again.

A plan is a sequence of specs, each with a ``label`` that names its folder (unique in the
plan); a task is a picklable ``task(spec) -> dict`` of arrays (a module-level function, or
a `functools.partial` of one, since worker processes are spawned). Nothing here knows
what a run simulates."""

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from .._core.errors import ConfigurationError


def _labels(specs: Sequence) -> list[str]:
    labels = [spec.label for spec in specs]
    repeated = sorted({label for label in labels if labels.count(label) > 1})
    if repeated:
        raise ConfigurationError(f"the run plan names several runs {repeated}: labels must differ.")
    return labels


def run_plan(
    specs: Sequence,
    task: Callable[[object], dict],
    out: Path,
    *,
    saved: Mapping[str, Sequence[str]],
    jobs: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict:
    """``{spec: task(spec)}`` in the order of ``specs``, ``jobs`` runs at a time; each
    result's arrays written as they finish into ``out/runs/<spec.label>/``, one compressed
    file per entry of ``saved`` (file name: the result's keys it holds). ``progress(done,
    total, label)`` after each run. A run that fails stops the plan (the runs in flight
    finish, their files are kept) and its error is raised, with a note naming the run."""
    from ..campaign import LocalExecutor

    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}.")
    specs = list(specs)
    _labels(specs)
    executor = LocalExecutor(jobs)
    results, failed = {}, None
    try:
        for spec, outcome in executor.map_unordered(task, specs):
            if isinstance(outcome, BaseException):
                failed = failed or (spec, outcome)
                executor.stop()
                continue
            folder = Path(out) / "runs" / spec.label
            folder.mkdir(parents=True, exist_ok=True)
            for name, keys in saved.items():
                np.savez_compressed(folder / name, **{k: outcome[k] for k in keys})
            results[spec] = outcome
            if progress:
                progress(len(results), len(specs), spec.label)
    finally:
        executor.close()
    if failed is not None:
        spec, err = failed
        err.add_note(f"in run {spec.label} of the plan")
        raise err
    return {spec: results[spec] for spec in specs}


def load_runs(out: Path, specs: Sequence, files: Sequence[str]) -> dict:
    """The results of `run_plan` read back from ``out/runs``: ``{spec: arrays}``, every
    array of each of ``files`` of the run's folder, in the order of ``specs``."""
    _labels(specs)
    results = {}
    for spec in specs:
        folder = Path(out) / "runs" / spec.label
        arrays = {}
        for name in files:
            path = folder / name
            if not path.is_file():
                raise FileNotFoundError(
                    f"{path} is missing: {out} does not hold run {spec.label} of this plan "
                    "(were its runs made with other settings?)."
                )
            with np.load(path) as data:
                arrays |= {k: data[k] for k in data.files}
        results[spec] = arrays
    return results
