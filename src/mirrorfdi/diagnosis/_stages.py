r"""The stages of every diagnosis, however its file is read and its estimator built.

1. `fault_free_peaks`: each calibration record observed, and the dwell-held peak of each
   statistic once the alarms are armed (`peaks_of`, `mirrorfdi.decisions.dwell_peaks`);
2. `thresholds_of`: the margin times the $(1 - \alpha)$ quantile of those peaks, never below
   the channels' floors (`mirrorfdi.decisions.thresholds_from_peaks`);
3. `decide`: alarms and events by threshold and dwell (`mirrorfdi.decisions.detect`);
4. `fault_activity` and `write_diagnosis`: the truth's active channels, when there is a
   truth to score against, and the files a diagnosis leaves behind.

`diagnose` composes them for a case file; a case study that reads its telemetry its own way
(the spacecraft's wheel tachometers, its calibration runs matched to the file) composes the
same stages with the same `DecisionSettings`, so that both decide alike.
"""

import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor
from pathlib import Path

import numpy as np

from .._core.cores import usable_cores
from ._settings import DecisionSettings


def peaks_of(t: np.ndarray, statistic: np.ndarray, decisions: DecisionSettings) -> np.ndarray:
    """The largest value each channel of ``statistic`` (N, c) holds for
    ``decisions.dwell_s``, from ``decisions.arm_after_s`` after the first sample on: (c,),
    the least threshold this record would not have crossed."""
    from ..decisions import dwell_peaks

    arm = float(t[0]) + decisions.arm_after_s
    return dwell_peaks(t, statistic, dwell=decisions.dwell_s, arm_after=arm)


def observation_threads() -> int:
    """How many records `fault_free_peaks` observes at once by default: the cores this
    process may use. JAX releases the interpreter lock while a compiled program runs, so
    records observed in threads of one process share no Python time: on the 2-core machine
    of docs/benchmarks.md two threads observed four 60 s, 100 Hz records 2.5x as fast as
    one."""
    return usable_cores()


def fault_free_peaks(
    records: Iterable[tuple | Callable[[], tuple]],
    observe: Callable[..., dict],
    statistics: Callable[[tuple, dict], Mapping[str, np.ndarray]],
    decisions: DecisionSettings,
    say: Callable[[str], None] = lambda _msg: None,
    count: int | None = None,
    pool: Executor | None = None,
) -> dict[str, np.ndarray]:
    """The fault-free peaks of each statistic: for every record ``(t, y, u, ...)``, its
    estimates ``r = observe(*record)`` and ``statistics(record, r)`` (a name for each
    statistic, (N, c) on the record's samples), each reduced to its largest value held for
    ``decisions.dwell_s`` once armed (``decisions.arm_after_s`` after the record's first
    sample). Returns each name's peaks, (records, c), in the order of ``records``.

    A record may be given as a function that makes it (a simulation, say), called where the
    record is observed. ``pool``: an executor (threads; `observation_threads`) that observes
    several records at once, so that a caller may share it with other work; one record after
    the other without it. ``count``: how many records there are, for the progress messages.
    """

    def one(i, item):
        of = f" of {count}" if count is not None else ""
        say(f"calibrating: observing fault-free record {i + 1}{of}")
        record = item() if callable(item) else item
        r = observe(*record)
        stats = statistics(record, r)
        return {name: peaks_of(record[0], stat, decisions) for name, stat in stats.items()}

    if pool is None:
        found = [one(i, item) for i, item in enumerate(records)]
    else:
        futures = [pool.submit(one, i, item) for i, item in enumerate(records)]
        try:
            found = [f.result() for f in futures]
        except BaseException:
            for f in futures:  # the first failure stops what has not started
                f.cancel()
            raise
    if not found:
        raise ValueError("no fault-free record to calibrate the thresholds on.")
    return {name: np.asarray([p[name] for p in found], dtype=float) for name in found[0]}


def thresholds_of(peaks: np.ndarray, decisions: DecisionSettings, floor: np.ndarray | float):
    """The `mirrorfdi.decisions.Calibration` of fault-free ``peaks`` (records, c): margin
    times the quantile of the target false-alarm rate per run, at least ``floor``."""
    from ..decisions import thresholds_from_peaks

    return thresholds_from_peaks(
        peaks,
        false_alarm_rate=decisions.false_alarm_rate_per_run,
        margin=decisions.margin,
        floor=floor,
        dwell=decisions.dwell_s,
        arm_after=decisions.arm_after_s,
    )


def decide(
    t: np.ndarray,
    statistic: np.ndarray,
    threshold: np.ndarray,
    decisions: DecisionSettings,
    names: Sequence[str],
    kinds: Sequence[str],
    estimate: np.ndarray | None = None,
):
    """Alarms and events (`mirrorfdi.decisions.Detection`) of ``statistic`` (N, c) against
    ``threshold`` (c,), armed ``decisions.arm_after_s`` after the first sample; an
    event's size from ``estimate`` (N, c; default the statistic)."""
    from ..decisions import detect

    return detect(
        t,
        statistic,
        threshold,
        dwell=decisions.dwell_s,
        clear_after=decisions.clear_after_s,
        arm_after=float(t[0]) + decisions.arm_after_s,
        channels=tuple(names),
        kinds=tuple(kinds),
        estimate=estimate,
    )


def fault_activity(truth: Mapping[str, np.ndarray] | None, shape: tuple[int, int]) -> np.ndarray:
    """Where a fault acts in ``truth`` (eta, fa, fs on the samples): (N, actuators + sensors),
    an actuator channel while its effectiveness is not 1 or its additive fault not 0; all
    False of ``shape`` without a truth."""
    if truth is None:
        return np.zeros(shape, dtype=bool)
    return np.concatenate(
        [(truth["eta"] != 1.0) | (truth["fa"] != 0.0), truth["fs"] != 0.0], axis=1
    )


def import_figures_and_decisions() -> None:
    """Import what a diagnosis's figures and decisions need (matplotlib, scipy.ndimage;
    about 0.9 s in a fresh process), for a thread that would otherwise wait while the
    observers compute: the interpreter is free while a compiled program runs."""
    import scipy.ndimage  # noqa: F401

    from .. import plots  # noqa: F401


#: The resolution of a diagnosis's figures (dots per inch).
FIGURE_DPI = 100


def figure_png(fig) -> bytes:
    """The matplotlib figure ``fig`` as PNG at `FIGURE_DPI`, then closed: a figure drawn
    while other work runs (rendering is most of a figure's cost), for `write_diagnosis`."""
    import io

    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=FIGURE_DPI)
    plt.close(fig)
    return buffer.getvalue()


def write_diagnosis(
    out: Path,
    result: dict,
    arrays: Mapping[str, np.ndarray],
    figures: Mapping[str, object],
    report: str,
) -> None:
    """Write a diagnosis into ``out``: estimates.npz (``arrays``), each figure (a
    matplotlib figure, or its `figure_png`, by its file name), diagnosis.json (``result``)
    and report.md (``report``)."""
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "estimates.npz", **arrays)
    for name, fig in figures.items():
        (out / name).write_bytes(fig if isinstance(fig, bytes) else figure_png(fig))
    (out / "diagnosis.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "report.md").write_text(report)
