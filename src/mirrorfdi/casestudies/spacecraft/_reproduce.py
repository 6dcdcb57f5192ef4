r"""The paper's numerical case study, reproduced end to end (docs/decisions.md).

Scenarios A and B, each with every method (MD and GD with the learned features, and the
augmented-state EKF and UKF), without noise and with attitude / rate noise of std
`NOISE_STD` for several seeds. Decision thresholds are calibrated per method on fault-free
runs with the same noise (`DECISIONS`), and the same settings serve every scenario: nothing
is tuned per scenario. What comes out: per run the raw estimates and the truth, metrics,
alarms and events; across runs the tables, our Scenario-B targets and the paper's claims, each
checked from the numbers computed here.
"""

import dataclasses
import functools
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ...diagnosis import DecisionSettings
from ...diagnosis import channels as channels
from ._reproduce_report import SCENARIO_B_EVENTS as SCENARIO_B_EVENTS
from ._reproduce_report import _claim_notes as _claim_notes
from ._reproduce_figures import _figures
from ._reproduce_report import _report
from ._reproduce_report import _target_notes as _target_notes
from ._targets import (
    ETA_BAND,
    HEALTHY_SENSOR_BAND,
    RATIO_TARGETS,
    _flat_summary,
    _median,
    check_targets,
    claims,
    targets_of_run,
)
from ._targets import SUMMARY_COLUMNS as SUMMARY_COLUMNS
from ._targets import TARGET_RULES as TARGET_RULES
from ._targets import WORST_INTERVAL_S as WORST_INTERVAL_S
from ._targets import _met as _met

NOISE_STD = 1e-4  # rad on attitude, rad/s on rates
METHODS = ("md", "gd", "ekf", "ukf")
#: Record every 10th 1 ms sample (100 Hz): what the decisions, metrics and figures use.
SAVE_EVERY = 10
#: One set of decision settings for every method and scenario.
DECISIONS = {
    "eta_window_s": 4.0,  # sliding window of the effectiveness estimate
    # s: u and fa_hat averaged over the observer's time constant (1 / 5 1/s) before the
    # ratio, so that the noise in u does not pull eta_hat towards 1 (docs/decisions.md)
    "eta_smooth_s": 0.2,
    # N m: eta_hat is held where a wheel's torque RMS over the window (after the 0.2 s mean)
    # is below this. Another fault's leak into a wheel's estimate, 0.08 mN m (median on the
    # tuning scenarios), would read as a 0.05 change of effectiveness at 1.5 mN m; 2 mN m is
    # the largest gate of the grid 1.5 / 2 / 2.5 / 3 that kept every method's longest
    # detection delay on those scenarios within 0.4 s of the ungated one (docs/decisions.md)
    "eta_min_excitation_N_m": 2e-3,
    "dwell_s": 0.25,  # above the threshold this long to raise an alarm
    "clear_after_s": 1.0,  # below it this long to clear one (sinusoidal faults cross zero)
    "arm_after_s": 5.0,  # the observer's start transient (5 mrad initial error) is not a fault
    "false_alarm_rate_per_run": 0.01,
    "margin": 1.2,  # thresholds = margin x the calibrated quantile of fault-free peaks
    "actuator_floor": 0.05,  # an effectiveness change inside the 0.05 band is not reported
    # rad: nor a sensor estimate within 2 mrad, the band a healthy sensor's estimate is held
    # to. Fault-free runs cannot size this part: the wheel faults leak into the sensor
    # estimates at the mrad level, and without any fault those stay within microradians.
    "sensor_floor": HEALTHY_SENSOR_BAND,
    "grace_s": 4.0,  # a detection up to one eta window after a fault ends still counts
}
#: `DECISIONS` as every case's decision settings: the spacecraft decides through the same
#: stages as a case file's diagnosis (`mirrorfdi.diagnosis.decide`, `thresholds_of`).
SETTINGS = DecisionSettings(
    eta_window_s=DECISIONS["eta_window_s"],
    eta_smooth_s=DECISIONS["eta_smooth_s"],
    dwell_s=DECISIONS["dwell_s"],
    clear_after_s=DECISIONS["clear_after_s"],
    arm_after_s=DECISIONS["arm_after_s"],
    grace_s=DECISIONS["grace_s"],
    false_alarm_rate_per_run=DECISIONS["false_alarm_rate_per_run"],
    margin=DECISIONS["margin"],
    actuator_floor=DECISIONS["actuator_floor"],
    sensor_floor=np.full(3, DECISIONS["sensor_floor"]),
    min_excitation=np.full(4, DECISIONS["eta_min_excitation_N_m"]),
)
#: `effectiveness` keywords from `DECISIONS`.
ETA_SETTINGS = {
    "window": DECISIONS["eta_window_s"],
    "smooth": DECISIONS["eta_smooth_s"],
    "min_excitation": DECISIONS["eta_min_excitation_N_m"],
}
#: `excitation` keywords: the same window and mean.
EXCITATION_SETTINGS = {k: ETA_SETTINGS[k] for k in ("window", "smooth")}
#: Augmented-state filters: z = (x, eta, fs) diagonals. P0: the observer's initial
#: attitude error (5 mrad), exact rates, and sensors that start healthy (1e-8 rad^2: with
#: 1e-4, as much as the attitude, the filters split the 5 mrad start error between attitude
#: and sensor states, which the outputs cannot tell apart, and kept 2.5 mrad in both); R: the
#: noise variance; the random-walk rates of eta (1e-2 per s) and fs (1e-6 rad^2 per s), the
#: rates' process noise and P0 of fs are the best of the grid of
#: benchmarks/kalman_tuning.py on random training scenarios (docs/observers.md).
KALMAN = {
    "P0": (1e-4,) * 3 + (1e-6,) * 3 + (1e-2,) * 4 + (1e-8,) * 3,
    "q": (1e-8,) * 6 + (1e-2,) * 4 + (1e-6,) * 3,
    "R": (NOISE_STD**2,) * 6,
}
HEALTHY_WHEELS = (0, 3)
FAULTY_WHEELS = {1: (20.0, 50.0), 2: (10.0, 35.0)}  # wheel index: fault window (s)
FAULTY_SENSORS = {0: (15.0, 50.0), 1: (20.0, 55.0)}  # roll, pitch
FIRST_FAULT_S = 10.0
SETTLE_S = 5.0  # targets are checked from 5 s after an onset (and after the first 5 s)
#: What a run's estimates.npz holds (reproduce and diagnose; `mirrorfdi observe` writes the
#: same): the observer's arrays, eta_hat, and the excitation it divides by.
SAVED_ESTIMATES = ("t", "x_hat", "fa_hat", "fs_hat", "eta_hat", "excitation", "r", "missing")
#: The wheels' null direction n of the default pyramid (A n = 0): torques along it move
#: nothing, so the outputs cannot see that part of an actuator-fault estimate.
NULL_DIRECTION = np.array([1.0, -1.0, 1.0, -1.0]) / 2.0


@dataclasses.dataclass(frozen=True)
class RunSpec:
    scenario: str
    method: str
    noise: bool
    seed: int = 0
    #: the actuator features shared by every wheel, without the own-torque prior (the
    #: paper's observer; Scenario B's comparison of the two in the report)
    shared: bool = False

    @property
    def label(self) -> str:
        return (
            f"{self.scenario}-{self.method}"
            + ("-shared" if self.shared else "")
            + (f"-noise-{self.seed}" if self.noise else "")
        )


def plan(methods=METHODS, seeds=3, scenarios=("A", "B")) -> list[RunSpec]:
    """Calibration runs (fault-free, with noise, seeds 1000 + i), the scenario runs, then
    MD and GD on Scenario B without noise and without the own-torque prior."""
    calib = [RunSpec("nominal", m, True, 1000 + i) for m in methods for i in range(seeds)]
    runs = [
        RunSpec(s, m, noise, seed)
        for m in methods
        for s in scenarios
        for noise, seed in [(False, 0)] + [(True, i) for i in range(seeds)]
    ]
    shared = [RunSpec("B", m, False, shared=True) for m in ("md", "gd") if "B" in scenarios]
    return calib + runs + shared


def method_observer(
    system, method: str, trained: Path | None = None, shared: bool = False, **settings
):
    """The observer of each method, with the case-study settings of every scenario
    (``shared``: MD or GD without the own-torque prior; ``settings`` override MD's and GD's
    `OBSERVER_DEFAULTS`)."""
    from . import observer, observer_initial_state

    if method in ("md", "gd"):
        return observer(
            system, method, "learned", trained=trained, own_torque_only=not shared, **settings
        )
    from ...observers import AugmentedEKF, AugmentedUKF

    cls = {"ekf": AugmentedEKF, "ukf": AugmentedUKF}.get(method)
    if cls is None:
        raise ValueError(f"unknown method {method!r}: expected one of {', '.join(METHODS)}.")
    return cls(
        x_hat0=observer_initial_state(system), **{k: jnp.asarray(v) for k, v in KALMAN.items()}
    )


def simulate_run(spec: RunSpec, system, obs, *, horizon: float) -> dict[str, np.ndarray]:
    """Co-simulate one run; the observer's `ESTIMATE_ARRAYS`, ``eta_hat``, and the truth."""
    from ...decisions import effectiveness, excitation
    from ...observers import from_trajectory
    from . import run_scenario, scenario

    case = run_scenario(
        spec.scenario,
        horizon=horizon,
        noise_std=NOISE_STD if spec.noise else 0.0,
        seed=spec.seed,
        observer=obs,
        save_every=SAVE_EVERY,
    )
    traj = case.trajectory
    run = from_trajectory(system, obs, traj).raise_if_diverged()
    out = run.arrays()
    out["eta_hat"] = effectiveness(out["t"], np.asarray(run.u), out["fa_hat"], **ETA_SETTINGS)
    out["excitation"] = excitation(out["t"], np.asarray(run.u), **EXCITATION_SETTINGS)
    chosen = scenario(spec.scenario)
    out.update(
        u=np.asarray(run.u),
        x=np.asarray(traj.x),
        eta=np.asarray(traj.eta),
        fa=np.asarray(traj.fa),
        fs=np.asarray(traj.fs),
        fa_active=np.asarray(jax.vmap(chosen.actuator_active)(traj.t)),
        fs_active=np.asarray(jax.vmap(chosen.sensor_active)(traj.t)),
    )
    return out


_WORKER: dict = {}


def _run_one(spec: RunSpec, horizon: float, trained: Path | None):
    """One run in this process, with the observers built once per process (the task of
    `mirrorfdi.diagnosis.run_plan`)."""
    from ... import enable_x64
    from . import Spacecraft

    enable_x64()  # a spawned worker starts in JAX's default 32-bit mode
    system = _WORKER.setdefault("system", Spacecraft())
    key = (spec.method, trained, spec.shared)
    if key not in _WORKER:
        _WORKER[key] = method_observer(system, spec.method, trained, spec.shared)
    return simulate_run(spec, system, _WORKER[key], horizon=horizon)


#: What `run_plan` saves of each run: the estimates, and the truth they are scored against.
RUN_FILES = {
    "estimates.npz": SAVED_ESTIMATES,
    "truth.npz": ("t", "x", "eta", "fa", "fs", "u", "fa_active", "fs_active"),
}


def _statistics(r):
    from ...decisions import fdi_statistics

    return fdi_statistics(r["eta_hat"], r["fs_hat"])


def threshold_floor(system) -> np.ndarray:
    """The least threshold of each channel (wheels, then sensors)."""
    return SETTINGS.floor(system.n_actuator_faults, None)


def calibrate(runs: list[dict], system):
    """Thresholds of one method from its fault-free runs (`mirrorfdi.diagnosis`'s stages)."""
    from ...diagnosis import peaks_of, thresholds_of

    peaks = np.stack([peaks_of(r["t"], _statistics(r), SETTINGS) for r in runs])
    return thresholds_of(peaks, SETTINGS, threshold_floor(system))


def decide(r: dict, threshold, system):
    """Alarms and events of one run (armed ``arm_after_s`` after its first sample)."""
    from ...diagnosis import decide

    names, kinds = channels(system)
    estimate = np.concatenate([r["eta_hat"], r["fs_hat"]], axis=1)
    return decide(r["t"], _statistics(r), threshold, SETTINGS, names, kinds, estimate)


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a)))) if np.size(a) else None


def _norm_rms(a):
    """RMS over the samples (first axis) of each sample's length (a vector per row)."""
    a = np.asarray(a, dtype=float)
    if not a.size:
        return None
    return float(np.sqrt(np.mean(np.sum(a.reshape(len(a), -1) ** 2, axis=1))))


def _ratio(a, b):
    """a / b, or None where either is missing or b is 0 (nothing to compare with)."""
    return None if a is None or b is None or b == 0 else a / b


def _share(part_rms, whole_rms):
    """The share of the whole's mean square that the part holds."""
    r = _ratio(part_rms, whole_rms)
    return None if r is None else r**2


def _peak(a):
    return float(np.abs(a).max()) if np.size(a) else None


def evaluate(r: dict, detection, system) -> dict:
    """Estimation and detection metrics of one run, and the figures the targets need."""
    from ...metrics import detection_metrics, estimation_metrics

    names, _ = channels(system)
    t = r["t"]
    est = estimation_metrics(
        t,
        fa=r["fa"],
        fa_hat=r["fa_hat"],
        fa_active=r["fa_active"],
        fs=r["fs"],
        fs_hat=r["fs_hat"],
        fs_active=r["fs_active"],
        x=r["x"],
        x_hat=r["x_hat"],
        actuator_names=system.actuator_fault_names,
        sensor_names=system.sensor_fault_names,
        state_names=system.state_names,
        eta=r["eta"],
        eta_hat=r["eta_hat"],
        eta_band=ETA_BAND,
        eta_lag=DECISIONS["eta_window_s"] + DECISIONS["eta_smooth_s"],
    )
    active = np.concatenate([r["fa_active"], r["fs_active"]], axis=1)
    det = detection_metrics(
        t,
        alarm=detection.alarm,
        active=active,
        channels=names,
        events=detection.events,
        grace=DECISIONS["grace_s"],
    )
    after = t >= SETTLE_S
    healthy_a = ~r["fa_active"]
    null = NULL_DIRECTION
    fa_error = (r["fa_hat"] - r["fa"])[after]
    summary = {
        "actuator_fault_rmse": _rms(r["fa_hat"] - r["fa"]),
        "healthy_wheel_leakage_rms": _rms(r["fa_hat"][healthy_a]),
        "healthy_wheel_leakage_peak": _peak(r["fa_hat"][healthy_a & after[:, None]]),
        "eta_mean_abs_error_faulty": float(
            np.mean(
                [
                    np.abs(r["eta_hat"] - r["eta"])[r["fa_active"][:, i], i].mean()
                    for i in range(r["eta"].shape[1])
                    if r["fa_active"][:, i].any()
                ]
            )
        )
        if r["fa_active"].any()
        else None,
        "attitude_rmse": _rms((r["x_hat"] - r["x"])[after, :3]),
        "rate_rmse": _rms((r["x_hat"] - r["x"])[after, 3:]),
        # what the state sees of the actuator-fault error e: the body torque A e, and what it
        # does not: n^T e along the null direction, which moves nothing (N m, RMS of the
        # vectors' lengths after 5 s, like the state errors; the report's figure plots them)
        "body_torque_error_rms": _norm_rms(fa_error @ np.asarray(system.axes).T),
        "null_direction_error_rms": _norm_rms(fa_error @ null),
        "null_direction_error_share": _share(_norm_rms(fa_error @ null), _norm_rms(fa_error)),
        "yaw_sensor_peak_after_5s": _peak(r["fs_hat"][after, 2]),
        "yaw_sensor_peak_at_s": float(t[after][np.argmax(np.abs(r["fs_hat"][after, 2]))]),
        "yaw_sensor_peak_after_20s": _peak(r["fs_hat"][t >= 20.0, 2]),
        "null_direction_rms": _rms(r["fa_hat"] @ null),
        "true_null_direction_rms": _rms(r["fa"] @ null),
        "first_alarm_s": detection.first_alarm_s(),
    }
    return {
        "estimation": est,
        "detection": det,
        "events": [e.to_json() for e in detection.events],
        "summary": summary,
    }


def reproduce(
    out: Path,
    *,
    methods=METHODS,
    seeds: int = 3,
    horizon: float = 60.0,
    trained: Path | None = None,
    jobs: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict:
    """Run the whole case study into ``out``; return the metrics written to metrics.json.

    ``jobs`` > 1 runs the simulations in that many processes (each run is one sequential
    scan, so a process keeps one core busy); the results do not depend on it."""

    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown methods {unknown}: expected some of {', '.join(METHODS)}.")
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1 (calibration needs fault-free runs), got {seeds}.")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}.")
    for needed in ("md", "gd"):
        if needed not in methods:
            raise ValueError("the paper's comparison needs both md and gd among the methods.")
    from ...diagnosis import run_plan

    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    task = functools.partial(_run_one, horizon=horizon, trained=trained)
    specs = plan(methods, seeds)
    results = run_plan(specs, task, out, saved=RUN_FILES, jobs=jobs, progress=progress)
    if progress:
        progress(len(specs), len(specs), "decisions and metrics")
    return analyse(
        out, results, methods=methods, seeds=seeds, horizon=horizon, trained=trained, start=start
    )


def load_runs(out: Path, methods=METHODS, seeds: int = 3) -> dict:
    """The results of `reproduce` read back from ``out/runs`` (to redo the analysis)."""
    from ...diagnosis import load_runs

    return load_runs(out, plan(methods, seeds), tuple(RUN_FILES))


def analyse(out: Path, results: dict, *, methods, seeds, horizon, trained=None, start=None) -> dict:
    """Decisions, metrics, figures and report from the runs of `plan` (``results[spec]``)."""
    from ...metrics import markdown_table
    from . import Spacecraft

    start = time.perf_counter() if start is None else start
    system = Spacecraft()
    specs = list(results)
    names, _ = channels(system)
    calibration = {
        m: calibrate(
            [r for s, r in results.items() if s.scenario == "nominal" and s.method == m], system
        )
        for m in methods
    }
    evaluations, detections = {}, {}
    for spec, r in results.items():
        det = decide(r, calibration[spec.method].threshold, system)
        ev = evaluate(r, det, system)
        evaluations[spec] = ev
        detections[spec] = det
        (out / "runs" / spec.label / "metrics.json").write_text(json.dumps(ev, indent=2) + "\n")
    # one summary per scenario, method and condition (noise: the median over seeds)
    table = {}
    for s in ("A", "B"):
        for m in methods:
            clean = _flat_summary(evaluations[RunSpec(s, m, False)])
            noisy = [_flat_summary(evaluations[RunSpec(s, m, True, i)]) for i in range(seeds)]
            table[(s, m, "clean")] = clean
            table[(s, m, "noise")] = {k: _median([n[k] for n in noisy]) for k in clean}
    md_b = [RunSpec("B", "md", False)] + [RunSpec("B", "md", True, i) for i in range(seeds)]
    target_values = [
        targets_of_run(
            results[s],
            evaluations[s],
            evaluations[dataclasses.replace(s, method="gd")],
            results[dataclasses.replace(s, method="gd")],
        )
        for s in md_b
    ]
    targets = check_targets(target_values[0], target_values[1:])
    # the same targets for every other method: how hard each one is, not a ranking (the
    # MD / GD ratios have no counterpart and are left out)
    others, others_clean = {}, {}
    for m in methods:
        if m != "md":
            runs_m = [dataclasses.replace(s, method=m) for s in md_b]
            values = [targets_of_run(results[s], evaluations[s], None) for s in runs_m]
            others_clean[m] = values[0]
            others[m] = [
                row
                for row in check_targets(values[0], values[1:])
                if row["target"] not in RATIO_TARGETS
            ]
    claim_rows = claims(table)
    metrics = {
        "settings": {
            "horizon_s": horizon,
            "noise_std": NOISE_STD,
            "seeds": seeds,
            "methods": list(methods),
            "features": "learned",
            "trained": str(trained) if trained else "shipped",
            "decisions": DECISIONS,
            "kalman": {k: list(v) for k, v in KALMAN.items()},
            "record_rate_hz": 1.0 / (SAVE_EVERY * 1e-3),
        },
        "thresholds": {m: c.to_json(names) for m, c in calibration.items()},
        "summary": {f"{s}-{m}-{c}": v for (s, m, c), v in table.items()},
        "targets": targets,
        "target_values_per_run": {s.label: v for s, v in zip(md_b, target_values)},
        "targets_other_methods": others,
        "target_values_other_methods_B_clean": others_clean,
        "claims": claim_rows,
        "runs": {s.label: evaluations[s] for s in specs},
    }
    shared = {m: RunSpec("B", m, False, shared=True) for m in ("md", "gd")}
    if all(spec in evaluations for spec in shared.values()):
        metrics["shared_features_B_clean"] = {
            m: _flat_summary(evaluations[spec]) for m, spec in shared.items()
        }
    figures = _figures(out, results, detections, system, methods, seeds)
    metrics["figures"] = figures
    metrics["wall_s"] = time.perf_counter() - start
    from ... import __version__

    metrics["mirrorfdi_version"] = __version__
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    (out / "report.md").write_text(_report(metrics, table, methods, seeds, markdown_table))
    return metrics
