r"""The diagnosis of a recorded file for any case (`diagnose`): read it by the case's column
names and units, observe it, calibrate thresholds on fault-free data, decide, and write
``diagnosis.json``, ``estimates.npz``, ``report.md``, ``estimates.png`` and ``events.png``.

The statistics are those of the spacecraft's diagnosis (`mirrorfdi.decisions`):
$|1 - \hat\eta_j|$ for an actuator channel, $|\hat f_{s,j}|$ for a sensor channel; a
threshold is the margin times the $(1 - \alpha)$ quantile of the fault-free records'
dwell-held peaks, never below the channel's floor. Fault-free data come from one of three
sources (`CalibrationSettings`), in this order of preference when several are given: the
file's own first seconds (``segment_s``, the user's word that they are fault-free), recorded
fault-free files, simulated runs of the case's closed loop.
"""

import dataclasses
import functools
from collections.abc import Callable
from concurrent.futures import Executor, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ._case import Case, nominal_run
from ._estimator import CaseEstimator, build_estimator
from ._settings import (
    CalibrationSettings,
    calibration_settings,
    decision_settings,
    estimator_settings,
)
from ._stages import (
    decide,
    fault_activity,
    fault_free_peaks,
    figure_png,
    observation_threads,
    thresholds_of,
    write_diagnosis,
)

#: What estimates.npz holds.
SAVED_ESTIMATES = ("t", "x_hat", "fa_hat", "fs_hat", "eta_hat", "excitation", "r", "missing")


def channels(model) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Channel names (actuators, then sensors) and their kinds."""
    names = tuple(model.actuator_fault_names) + tuple(model.sensor_fault_names)
    kinds = ("actuator",) * model.n_actuator_faults + ("sensor",) * model.n_sensor_faults
    return names, kinds


def read_case_telemetry(case: Case, path):
    """The file at ``path`` read with the case's column names (``[telemetry]``), in the
    model's units (each column times its ``scale``), its rate checked against ``rate_hz``."""
    from ..observers import read_telemetry

    tel = read_telemetry(
        path, case.model, columns=(case.time_column, case.output_columns, case.input_columns)
    )
    y, u = tel.y.copy(), tel.u.copy()
    for j, c in enumerate(case.output_columns):
        y[:, j] *= case.column_scale.get(c, 1.0)
    for j, c in enumerate(case.input_columns):
        u[:, j] *= case.column_scale.get(c, 1.0)
    if case.rate_hz is not None and abs(1.0 / tel.sample_step - case.rate_hz) > 1e-6 * case.rate_hz:
        raise ValueError(
            f"telemetry {path} is sampled at {1.0 / tel.sample_step:.9g} Hz; the case file "
            f"{case.path} expects {case.rate_hz:g} Hz ([telemetry] rate_hz)."
        )
    return dataclasses.replace(tel, y=y, u=u)


def perturbed(model, tolerance: float, rng: np.random.Generator):
    """``model`` with every floating-point parameter (array or float field) times
    $1 + \\epsilon$, $\\epsilon$ uniform in [-``tolerance``, ``tolerance``] per entry: a
    plant that differs from the model (its structure, integer and static fields kept)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    if tolerance == 0.0:
        return model
    params, static = eqx.partition(model, lambda a: eqx.is_inexact_array(a) or isinstance(a, float))
    leaves, tree = jax.tree.flatten(params)
    spread = [a * (1.0 + tolerance * rng.uniform(-1, 1, np.shape(a))) for a in leaves]
    spread = [float(v) if isinstance(a, float) else jnp.asarray(v) for a, v in zip(leaves, spread)]
    return eqx.combine(jax.tree.unflatten(tree, spread), static)


#: Fault-free runs already simulated in this process, by case (the object itself, so that
#: a case file loaded again simulates again) and run: methods compared on one record share
#: their calibration runs (`compare_methods`).
_SIMULATED: dict = {}


def simulated_record(case: Case, n_samples: int, every: int, seed: int, tolerance: float):
    """One fault-free closed-loop run of the case (noise ``[noise]``, plant parameters
    spread by ``tolerance``), sampled every ``every`` steps: (t, y, u). A run asked for
    again in the same process is the same arrays (it is deterministic in its seed)."""
    key = (id(case), n_samples, every, seed, tolerance)
    cached = _SIMULATED.get(key)
    if cached is not None and cached[0] is case:
        return cached[1]
    record = _simulate_record(case, n_samples, every, seed, tolerance)
    _SIMULATED[key] = (case, record)
    return record


def _simulate_record(case: Case, n_samples: int, every: int, seed: int, tolerance: float):
    import jax
    import jax.numpy as jnp

    from ..simulation import Noise, simulate
    from ..systems import FaultScenario

    model = case.model
    plant = perturbed(model, tolerance, np.random.default_rng(seed))
    traj = simulate(
        plant,
        case.controller,
        FaultScenario.healthy(model.n_actuator_faults, model.n_sensor_faults),
        jnp.asarray(case.initial_state),
        dt=case.dt,
        n_steps=(n_samples - 1) * every,
        save_every=every,
        noise=Noise(
            measurement_std=jnp.asarray(case.noise_std), process_std=jnp.zeros(model.n_states)
        ),
        key=jax.random.key(seed),
    ).raise_if_diverged()
    return np.asarray(traj.t), np.asarray(traj.y), np.asarray(traj.u_cmd)


def statistics(r: dict) -> np.ndarray:
    from ..decisions import fdi_statistics

    return fdi_statistics(r["eta_hat"], r["fs_hat"])


def _check_segment(cal: CalibrationSettings, d) -> None:
    if cal.segment_s is not None and cal.segment_s <= d.arm_after_s + d.dwell_s:
        raise ValueError(
            f"the calibration segment, the file's first {cal.segment_s:g} s "
            "(--calibration-segment or [calibration] segment_s), ends before the alarms "
            f"are armed ({d.arm_after_s:g} s) and a dwell ({d.dwell_s:g} s) has passed."
        )


def calibrate(
    est: CaseEstimator,
    tel,
    cal: CalibrationSettings,
    say: Callable[[str], None],
    pool: Executor | None = None,
) -> tuple[object, str, object]:
    """Thresholds (`mirrorfdi.decisions.Calibration`) from the fault-free data of ``cal``
    for a record like ``tel``, a sentence saying what they came from, and with isolation by
    hypotheses the fit threshold $\\tau$ (a one-channel `Calibration` of the fault-free
    peaks of $J_\\emptyset$, never below the number of outputs; else None). ``pool``:
    threads that observe several records at once (`fault_free_peaks`)."""
    records, what = calibration_records(est, tel, cal)
    calibration, fit = thresholds_on(est, records, say, pool)
    return calibration, what, fit


def calibration_records(est: CaseEstimator, tel, cal: CalibrationSettings) -> tuple[list, str]:
    """The fault-free records of ``cal`` for a record like ``tel`` (each ``(t, y, u)``, or a
    function that simulates one), and a sentence saying what they are; refuses a record that
    cannot serve (another sample rate) before any is observed."""
    case, d = est.case, est.decisions
    step = tel.sample_step
    records = []
    if cal.segment_s is not None:
        _check_segment(cal, d)
        keep = tel.t <= tel.t[0] + cal.segment_s
        records.append((tel.t[keep], tel.y[keep], tel.u[keep]))
        what = f"the file's first {cal.segment_s:g} s, declared fault-free"
    elif cal.files:
        for f in cal.files:
            other = read_case_telemetry(case, f)
            if abs(other.sample_step - step) > 1e-6 * step:
                raise ValueError(
                    f"calibration file {f} is sampled every {other.sample_step:.9g} s, the "
                    f"diagnosed file every {step:.9g} s: thresholds hold at one rate."
                )
            records.append((other.t, other.y, other.u))
        what = f"{len(cal.files)} fault-free recorded file" + ("s" if len(cal.files) > 1 else "")
    else:
        every = round(step / case.dt)
        if every < 1 or abs(every * case.dt - step) > 1e-6 * step:
            raise ValueError(
                f"telemetry {tel.path} is sampled every {step:.9g} s, not a whole number of "
                f"the case's steps dt_s = {case.dt:g} s: the calibration runs could not be "
                "sampled like it."
            )
        for i in range(cal.runs):
            # simulated where it is observed, in the pool's threads
            records.append(
                functools.partial(
                    simulated_record, case, len(tel.t), every, cal.seed + i, cal.plant_tolerance
                )
            )
        spread = f", parameters spread by {cal.plant_tolerance:g}" if cal.plant_tolerance else ""
        runs = f"{cal.runs} fault-free simulated run" + ("s" if cal.runs > 1 else "")
        what = f"{runs} of the case's closed loop{spread}"
    return records, what


def thresholds_on(
    est: CaseEstimator, records: list, say: Callable[[str], None], pool: Executor | None = None
) -> tuple[object, object]:
    """The thresholds and the fit threshold of `calibrate` from its ``records``
    (`calibration_records`)."""
    case, d = est.case, est.decisions
    hypotheses = d.isolation == "hypotheses"

    def of_record(record, r):
        stats = {"channels": statistics(r)}
        if hypotheses:
            stats["fit"] = _fault_free_fit(est, *record).T
        return stats

    peaks = fault_free_peaks(records, est.observe, of_record, d, say, len(records), pool)
    floor = d.floor(case.model.n_actuator_faults, est.sensor_scale)
    calibration = thresholds_of(peaks["channels"], d, floor)
    fit = thresholds_of(peaks["fit"], d, float(case.model.n_outputs)) if hypotheses else None
    return calibration, fit


def _fault_free_fit(est: CaseEstimator, t, y, u) -> np.ndarray:
    """$J_\\emptyset$ (`mirrorfdi.diagnosis._hypotheses`) on one fault-free record, (1, N):
    its estimator with no channel free."""
    from ._hypotheses import fit_statistic, observe_hypotheses

    r = observe_hypotheses(est, t, y, u, ((),))["r"]
    return fit_statistic(t, r, est.output_noise, est.decisions.fit_window_s)


def load_truth(path: Path, t: np.ndarray, *, states: bool = False) -> dict:
    """A truth.npz of `mirrorfdi simulate` (t, eta, fa, fs, and x when there or ``states``
    asks for it), checked to be on the telemetry's samples ``t``."""
    keys = ("t", "x", "eta", "fa", "fs") if states else ("t", "eta", "fa", "fs")
    try:
        with np.load(path) as data:
            truth = {k: np.asarray(data[k], dtype=float) for k in keys}
            if "x" in data:
                truth["x"] = np.asarray(data["x"], dtype=float)
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(
            f"{path} is not a truth file (arrays {', '.join(keys)} as `mirrorfdi simulate` "
            f"writes in truth.npz): {err}"
        ) from err
    if truth["t"].shape != t.shape or not np.allclose(truth["t"], t, atol=1e-9):
        raise ValueError(
            f"the truth {path} is not on the telemetry's samples: {truth['t'].size} samples "
            f"from {truth['t'][0]:.6g} s against {t.size} from {t[0]:.6g} s."
        )
    return truth


def estimates_figure(case: Case, r: dict, truth: dict | None, title: str):
    """`mirrorfdi.plots.estimates_plot` of a case's estimates, in the units its ``[case]``
    table names (``display_scale``, ``output_unit``, ``input_unit``)."""
    from ..plots import estimates_plot

    shown = case.raw.get("case", {})
    return estimates_plot(
        case.model,
        r,
        truth,
        eta_hat=r["eta_hat"],
        scale=float(shown.get("display_scale", 1.0)),
        unit=str(shown.get("output_unit", "")),
        input_unit=str(shown.get("input_unit", "")),
        title=title,
    )


def _shown(path) -> str:
    """``path`` relative to the working folder when inside it (what the user typed, and no
    machine's folders in a committed report), else as given."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _hypothesis_names(hypotheses, names) -> list[str]:
    return [" + ".join(names[c] for c in h) or "no fault" for h in hypotheses]


def _isolation_json(decisions, hypotheses, fit_calibration, names) -> dict:
    """diagnosis.json's ``isolation``: how channels were isolated, and with hypotheses
    the fit threshold and how often each hypothesis was the diagnosis."""
    if hypotheses is None:
        return {"mode": "thresholds"}
    best = hypotheses["best"]
    labels = _hypothesis_names(hypotheses["hypotheses"], names)
    chosen = {labels[i]: int(np.sum(best == i)) for i in np.unique(best[best >= 0])}
    chosen["none fits"] = int(np.sum(best < 0))
    return {
        "mode": "hypotheses",
        "max_faults": decisions.max_faults,
        "fit_window_s": decisions.fit_window_s,
        "fit_share": decisions.fit_share,
        "hypotheses": len(labels),
        "fit_threshold": float(fit_calibration.threshold[0]),
        "fit_threshold_calibration": fit_calibration.to_json(("no fault",)),
        "samples_diagnosed_as": chosen,
    }


def diagnose(
    case: Case,
    path: Path,
    out: Path,
    *,
    method: str | None = None,
    isolation: str | None = None,
    trained: Path | None = None,
    truth: Path | None = None,
    calibration: CalibrationSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Diagnose the telemetry at ``path`` for ``case`` (module docstring); write the
    results into ``out`` and return diagnosis.json's content. ``isolation`` replaces the
    case file's ``[decisions] isolation``, ``trained`` its ``[estimator] trained``;
    ``calibration`` replaces the
    case file's ``[calibration]``; ``truth`` is a truth.npz on the file's samples to score
    against."""
    from ..metrics import detection_metrics
    from ..plots import event_timeline_plot

    say = progress or (lambda _msg: None)
    settings = estimator_settings(case, method)
    if trained is not None:
        settings = dataclasses.replace(settings, trained=Path(trained))
    decisions = decision_settings(case, settings.rate, isolation)
    cal = calibration_settings(case) if calibration is None else calibration
    tel = read_case_telemetry(case, path)
    span = float(tel.t[-1] - tel.t[0])
    if span <= decisions.arm_after_s + decisions.dwell_s:
        raise ValueError(
            f"telemetry {path} spans {span:.6g} s; the alarms are armed after "
            f"{decisions.arm_after_s:g} s (the estimator's start transient, [decisions] "
            "arm_after_s): a diagnosis needs a longer file."
        )
    _check_segment(cal, decisions)  # before the seconds of design and calibration
    if decisions.isolation == "hypotheses":
        from ._hypotheses import fault_hypotheses

        fault_hypotheses(len(channels(case.model)[0]), decisions.max_faults)  # refuses too many
    say("designing the observer along a nominal run")
    est = build_estimator(case, settings, decisions, nominal_run(case), tel.sample_step)
    model = case.model
    names, kinds = channels(model)
    records, source = calibration_records(est, tel, cal)  # a wrong one refused first
    true = tel.truth if truth is None else load_truth(truth, tel.t)
    label = f"{Path(path).name} ({est.method.upper()})"
    # The file is observed in this thread while the pool observes the calibration records
    # (a thread that only waits hands them out), and its estimates are drawn while they go
    # on: rendering a figure is interpreter work that the compiled runs leave room for.
    with ThreadPoolExecutor(observation_threads()) as pool, ThreadPoolExecutor(1) as waiting:
        calibrating = waiting.submit(thresholds_on, est, records, say, pool)
        say(f"observing {len(tel.t)} samples every {tel.sample_step:g} s ({est.method})")
        r = est.observe(tel.t, tel.y, tel.u)
        figures = {
            "estimates.png": figure_png(estimates_figure(case, r, true, f"diagnosis of {label}"))
        }
        calib, fit_calibration = calibrating.result()
    estimate = np.concatenate([r["eta_hat"], r["fs_hat"]], axis=1)
    statistic, threshold, hypotheses = statistics(r), calib.threshold, None
    if decisions.isolation == "hypotheses":
        from ._hypotheses import isolate

        n = len(names)
        say(f"isolating: every hypothesis of at most {decisions.max_faults} faulty channels")
        hypotheses = isolate(
            est, tel.t, tel.y, tel.u, float(fit_calibration.threshold[0]), estimate
        )
        statistic, threshold = hypotheses["isolated"].astype(float), np.full(n, 0.5)
        estimate = hypotheses["estimate"]
    det = decide(r["t"], statistic, threshold, decisions, names, kinds, estimate)
    saved = {k: r[k] for k in SAVED_ESTIMATES}
    if hypotheses is not None:
        saved |= {
            "hypothesis_fit": hypotheses["fit"],
            "hypothesis_best": hypotheses["best"],
            "hypothesis_names": np.asarray(_hypothesis_names(hypotheses["hypotheses"], names)),
        }
    active = fault_activity(true, det.alarm.shape)
    metrics = None
    if true is not None:
        metrics = detection_metrics(
            r["t"],
            alarm=det.alarm,
            active=active,
            channels=names,
            events=det.events,
            grace=decisions.grace_s,
        )
    result = {
        "case": case.name,
        "case_file": _shown(case.path),
        "telemetry": _shown(path),
        "samples": len(tel.t),
        "sample_step_s": tel.sample_step,
        "missing_samples": int(r["missing"].sum()),
        "method": est.method,
        "estimator": settings.to_json() | {"built": est.info},
        "decisions": decisions.to_json(),
        "thresholds": dict(zip(names, calib.threshold.tolist())),
        "threshold_source": source,
        "calibration": calib.to_json(names),
        "events": [e.to_json() for e in det.events],
        "isolated": [n for n, on in zip(names, det.alarm.any(axis=0)) if on],
        "first_alarm_s": det.first_alarm_s(),
        "metrics": metrics,
        "isolation": _isolation_json(decisions, hypotheses, fit_calibration, names),
    }
    if hypotheses is not None:
        from ..plots import hypothesis_fit_plot

        figures["hypotheses.png"] = hypothesis_fit_plot(
            r["t"],
            hypotheses["fit"],
            _hypothesis_names(hypotheses["hypotheses"], names),
            float(fit_calibration.threshold[0]),
            best=hypotheses["best"],
            title=f"hypotheses: {label}",
        )
    figures["events.png"] = event_timeline_plot(
        r["t"], {est.method.upper(): det.alarm}, active, names, title=f"alarms: {Path(path).name}"
    )
    from ._report import diagnosis_report

    write_diagnosis(out, result, saved, figures, diagnosis_report(result))
    return result
